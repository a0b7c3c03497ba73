//! The analysis node `heapflow_analysis`: subscribes to `/profile` and `/vibration` from
//! whatever publishes them (the simulation, a replayed bag, a real profiler driver
//! republishing as ProfileScan) and publishes `/flow` (`heapflow_msgs/msg/FlowEstimate`)
//! for every profile: the local slope and height at the analysis positions.

use super::{publisher, spawn_spinner, subscription};
use crate::analysis::{DEM_POSITIONS_M, HALF_WINDOW_M, flow_estimate};
use crate::msgs::{FlowEstimate, ProfileScan, VibrationState};
use anyhow::{Context as _, Result, bail};
use ros2_client::{Context, Node, NodeName, NodeOptions, Publisher, Subscription};
use std::thread::JoinHandle;

/// The node's name on the graph.
pub const NODE_NAME: &str = "heapflow_analysis";
/// Its output topic.
pub const FLOW_TOPIC: &str = crate::run::topics::FLOW;

/// The node's parameters (section `heapflow_analysis` of a launch file).
#[derive(Clone, Debug, PartialEq)]
pub struct AnalysisConfig {
    /// Analysis positions [m] (key `positions_mm`, default 10, 20, 30 mm).
    pub positions: Vec<f64>,
    /// Half width of the slope fit [m] (key `half_window_mm`, default 5 mm).
    pub half_window: f64,
}

impl Default for AnalysisConfig {
    fn default() -> Self {
        AnalysisConfig {
            positions: DEM_POSITIONS_M.to_vec(),
            half_window: HALF_WINDOW_M,
        }
    }
}

impl AnalysisConfig {
    /// Reads the `heapflow_analysis` section of a launch file; no section gives the
    /// defaults. Unknown keys and bad values are errors naming the key.
    pub fn from_launch_yaml(text: &str, origin: &str) -> Result<AnalysisConfig> {
        let doc: serde_yaml_ng::Value =
            serde_yaml_ng::from_str(text).with_context(|| format!("{origin}: not YAML"))?;
        let mut cfg = AnalysisConfig::default();
        let Some(section) = doc
            .get(NODE_NAME)
            .or_else(|| doc.get(format!("/{NODE_NAME}")))
        else {
            return Ok(cfg);
        };
        let Some(params) = section.get("ros__parameters") else {
            bail!("{origin}: section `{NODE_NAME}` has no `ros__parameters`");
        };
        let map = params
            .as_mapping()
            .with_context(|| format!("{origin}: `{NODE_NAME}.ros__parameters` is not a map"))?;
        for (k, v) in map {
            let key = k.as_str().unwrap_or("?");
            let num = |v: &serde_yaml_ng::Value| {
                v.as_f64().filter(|x| x.is_finite() && *x > 0.0 && *x < 1e4)
            };
            match key {
                "positions_mm" => {
                    let list = v.as_sequence().with_context(|| {
                        format!("{origin}: `{NODE_NAME}.positions_mm` must be a list of mm values")
                    })?;
                    let mut p = Vec::new();
                    for x in list {
                        match num(x) {
                            Some(mm) => p.push(mm * 1e-3),
                            None => bail!(
                                "{origin}: `{NODE_NAME}.positions_mm`: {x:?} is not a position in (0, 1e4) mm"
                            ),
                        }
                    }
                    if p.is_empty() {
                        bail!("{origin}: `{NODE_NAME}.positions_mm` is empty");
                    }
                    cfg.positions = p;
                }
                "half_window_mm" => match num(v) {
                    Some(mm) => cfg.half_window = mm * 1e-3,
                    None => bail!(
                        "{origin}: `{NODE_NAME}.half_window_mm`: {v:?} is not a length in (0, 1e4) mm"
                    ),
                },
                other => bail!(
                    "{origin}: scene key `{NODE_NAME}.{other}`: unknown key (known: positions_mm, half_window_mm)"
                ),
            }
        }
        Ok(cfg)
    }
}

/// The analysis node.
pub struct AnalysisNode {
    node: Node,
    spinner: Option<JoinHandle<()>>,
    profiles: Subscription<ProfileScan>,
    vibration: Subscription<VibrationState>,
    flow: Publisher<FlowEstimate>,
    cfg: AnalysisConfig,
    /// The latest vibration state seen (v_vib for the flux analysis to come).
    pub last_vibration: Option<VibrationState>,
    /// Profiles analysed so far.
    pub analysed: u64,
}

impl AnalysisNode {
    /// Creates the node on `ctx`.
    pub fn new(ctx: &Context, cfg: AnalysisConfig) -> Result<AnalysisNode> {
        let mut node = ctx
            .new_node(
                NodeName::new("/", NODE_NAME).map_err(|e| anyhow::anyhow!("{e:?}"))?,
                NodeOptions::new().enable_rosout(true),
            )
            .context("creating node heapflow_analysis")?;
        let profiles = subscription(&mut node, crate::run::topics::PROFILE)?;
        let vibration = subscription(&mut node, crate::run::topics::VIBRATION)?;
        let flow = publisher(&mut node, FLOW_TOPIC)?;
        let spinner = Some(spawn_spinner(&mut node)?);
        Ok(AnalysisNode {
            node,
            spinner,
            profiles,
            vibration,
            flow,
            cfg,
            last_vibration: None,
            analysed: 0,
        })
    }

    /// Analyses every profile waiting and publishes its `/flow`; returns how many.
    pub fn poll(&mut self) -> Result<u64> {
        while let Some((v, _)) = self
            .vibration
            .take()
            .map_err(|e| anyhow::anyhow!("reading /vibration: {e:?}"))?
        {
            self.last_vibration = Some(v);
        }
        let mut n = 0;
        while let Some((scan, _)) = self
            .profiles
            .take()
            .map_err(|e| anyhow::anyhow!("reading /profile: {e:?}"))?
        {
            let f = flow_estimate(&scan, &self.cfg.positions, self.cfg.half_window);
            self.flow
                .publish(f)
                .map_err(|e| anyhow::anyhow!("publishing /flow: {e:?}"))?;
            n += 1;
        }
        self.analysed += n;
        Ok(n)
    }

    /// Stops the spinner and leaves the graph.
    pub fn shutdown(mut self) {
        self.node.stop_spinner();
        if let Some(h) = self.spinner.take() {
            let _ = h.join();
        }
    }
}
