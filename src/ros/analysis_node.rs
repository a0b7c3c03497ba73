//! The analysis node `heapflow_analysis`: subscribes to `/profile` and `/vibration` from
//! whatever publishes them (the simulation, a replayed bag, a real profiler driver
//! republishing as ProfileScan) and runs the paper's analysis on them with the same
//! streaming estimators as `heapflow analyze` ([`crate::analysis::FlowAnalyzer`]):
//! `/flow` (`heapflow_msgs/msg/FlowEstimate`: slope, height, flux, depth-averaged and
//! surface velocity per analysis position) once per profile, published as soon as the
//! later profiles it needs have arrived, and `/ndt_fit` (`heapflow_msgs/msg/NdtFit`), the
//! NDT model refitted to everything gathered so far every `fit_interval_s` of profile
//! time and once more at the end. For DEM runs it also subscribes to `/velocity_profile`
//! and publishes `/shear_band` (`heapflow_msgs/msg/ShearBand`: Eq. (18) per position,
//! Eq. (19) over all profiles so far), with the slopes taken from the profile scan of
//! the same stamp.

use super::param_services::{ParamCheck, ParamHooks, ParamServices, ParamSpec, ParamThread};
use super::{BoundedQueue, publisher, spawn_spinner, subscription};
use crate::analysis::scene_defaults::scene_flow_config;
use crate::analysis::shear_band::ShearBandAnalysis;
use crate::analysis::{
    FlowAnalyzer, FlowConfig, FluxForm, Geometry, MuMode, NdtAccumulator, local_fit,
};
use crate::io::msgs::{
    FlowEstimate, NdtFit, ProfileScan, ShearBand, VelocityProfile, VibrationState,
};
use crate::scene::{ParamKind, ParamRange};
use anyhow::{Context as _, Result, bail};
use ros2_client::ros2::LogLevel;
use ros2_client::{Context, Node, NodeName, NodeOptions, ParameterValue, Publisher, Subscription};
use std::sync::{Arc, Mutex, mpsc};
use std::thread::JoinHandle;

/// Longest a [`AnalysisNode::poll`] goes on taking profiles before it returns, so that
/// its caller sees Ctrl-C between batches however many are waiting.
pub const POLL_BUDGET: std::time::Duration = std::time::Duration::from_millis(100);

/// Most bytes of heights [`AnalysisNode`] keeps in its recent scans, and of velocity
/// profiles waiting for their scan: 64 MiB each, whatever the scans' pixel count.
pub const QUEUE_BYTES: usize = 64 << 20;

/// Velocity profiles kept waiting for the scan of their stamp: as many as the recent
/// scans, which a velocity profile that waited longer could no longer find.
const PENDING_VELOCITY_PROFILES: usize = RECENT_SCANS;

/// The node's name on the graph.
pub const NODE_NAME: &str = "heapflow_analysis";
/// Its output topics.
pub const FLOW_TOPIC: &str = crate::io::topics::FLOW;
/// The NDT fit topic.
pub const NDT_FIT_TOPIC: &str = crate::io::topics::NDT_FIT;
/// The shear band topic.
pub const SHEAR_BAND_TOPIC: &str = crate::io::topics::SHEAR_BAND;
/// Recent scans kept to give a velocity profile its slopes [1]: 10 s at 50 Hz, so a
/// simulation far faster than real time, whose profiles and velocity profiles arrive in
/// large batches on two readers, still finds each pair.
const RECENT_SCANS: usize = 500;

/// The node's parameters (section `heapflow_analysis` of a launch file).
#[derive(Clone, Debug, PartialEq)]
pub struct AnalysisConfig {
    /// The estimators' settings: positions (key `positions_mm`, default 10, 20, 30 mm,
    /// scaled by R / 40 mm with the launch file's scene, as `heapflow analyze` does),
    /// slope half window (`half_window_mm`, 5 mm; scaled down on a disk under 40 mm),
    /// geometry (`geometry`: `planar` or
    /// `axisymmetric`; default from the launch file's `heapflow_sim.dimension`, else
    /// axisymmetric as for laboratory data), flux integrand (`flux_form`: `signed`, mass
    /// conservation, the default; or `absolute`, Eq. (15)'s |dh| literally, which
    /// overestimates where the surface rises inside r: see docs/analysis.md).
    pub flow: FlowConfig,
    /// mu in the NDT fits (key `mu`: `free`, the DEM convention and the default, or a
    /// number, e.g. tan theta_c as the laboratory convention).
    pub mu: MuMode,
    /// [m/s] v_vib for the fits (key `v_vib_mm_s`); default: the latest `/vibration`.
    pub v_vib: Option<f64>,
    /// [s] profile time between two `/ndt_fit` (key `fit_interval_s`, default 0.5).
    pub fit_interval: f64,
    /// [s] paper time from which estimates enter the fits (key `fit_start_s`, default
    /// 0: the end of the vibration ramp).
    pub fit_start: f64,
    /// [m] grain diameter d for the h > 5 d rule of the shear-band fits (key
    /// `grain_diameter_mm`); default: the launch file's `heapflow_sim` scene. Without
    /// it, `/velocity_profile` is not analysed (and a warning says so).
    pub grain_diameter: Option<f64>,
}

impl Default for AnalysisConfig {
    fn default() -> Self {
        AnalysisConfig {
            flow: FlowConfig {
                flux_form: FluxForm::Signed,
                ..FlowConfig::default()
            },
            mu: MuMode::Free,
            v_vib: None,
            fit_interval: 0.5,
            fit_start: 0.0,
            grain_diameter: None,
        }
    }
}

impl AnalysisConfig {
    /// Reads the `heapflow_analysis` section of a launch file already read as YAML;
    /// no section gives the defaults. The grain size and geometry follow the file's
    /// scene (`scene`, or the raw `heapflow_sim.dimension` when the scene did not
    /// parse). Unknown keys and bad values are errors naming the key.
    pub fn from_launch_doc(
        doc: &serde_yaml_ng::Value,
        origin: &str,
        scene: Option<&crate::scene::Scene>,
    ) -> Result<AnalysisConfig> {
        let mut cfg = AnalysisConfig::default();
        let sim = super::launch_file::node_params(doc, crate::scene::DEFAULT_NODE_NAME, origin)
            .ok()
            .flatten();
        match scene {
            Some(scene) => {
                cfg.grain_diameter = Some(scene.grain.diameter_mm * 1e-3);
                // The positions, windows and geometry `heapflow analyze` gives a bag of
                // this scene, so that the live /flow of any disk is at the same r.
                cfg.flow = scene_flow_config(scene);
            }
            // A heapflow_sim section that did not parse still tells the geometry.
            None => {
                if let Some(g) = sim
                    .and_then(|m| m.get("dimension"))
                    .and_then(|v| v.as_u64())
                    .and_then(|d| u8::try_from(d).ok())
                    .and_then(Geometry::from_dimension)
                {
                    cfg.flow.geometry = g;
                }
            }
        }
        let Some(map) = super::launch_file::node_params(doc, NODE_NAME, origin)? else {
            return Ok(cfg);
        };
        let key = |k: &str| format!("{origin}: `{NODE_NAME}.{k}`");
        let num = |v: &serde_yaml_ng::Value| v.as_f64().filter(|x| x.is_finite());
        let length_mm = |k: &str, v: &serde_yaml_ng::Value| -> Result<f64> {
            match num(v).filter(|x| *x > 0.0 && *x < 1e4) {
                Some(mm) => Ok(mm * 1e-3),
                None => bail!("{}: {v:?} is not a length in (0, 1e4) mm", key(k)),
            }
        };
        for (k, v) in map {
            let name = k.as_str().unwrap_or("?");
            match name {
                "positions_mm" => {
                    let list = v
                        .as_sequence()
                        .with_context(|| format!("{} must be a list of mm values", key(name)))?;
                    let p = list
                        .iter()
                        .map(|x| length_mm(name, x))
                        .collect::<Result<Vec<f64>>>()?;
                    if p.is_empty() {
                        bail!("{} is empty", key(name));
                    }
                    cfg.flow.positions = p;
                }
                "half_window_mm" => cfg.flow.half_window = length_mm(name, v)?,
                "geometry" => {
                    let g = v.as_str().unwrap_or("");
                    cfg.flow.geometry = g.parse().map_err(|_| {
                        anyhow::anyhow!("{}: {v:?} is not `planar` or `axisymmetric`", key(name))
                    })?;
                }
                "flux_form" => {
                    let f = v.as_str().unwrap_or("");
                    cfg.flow.flux_form = f.parse().map_err(|_| {
                        anyhow::anyhow!("{}: {v:?} is not `absolute` or `signed`", key(name))
                    })?;
                }
                "mu" => {
                    cfg.mu = match (v.as_str(), num(v)) {
                        (Some("free"), _) => MuMode::Free,
                        (_, Some(mu)) if mu > 0.0 && mu < 10.0 => MuMode::Fixed(mu),
                        _ => bail!(
                            "{}: {v:?} is neither `free` nor a value in (0, 10)",
                            key(name)
                        ),
                    }
                }
                "v_vib_mm_s" => match num(v).filter(|x| *x > 0.0 && *x < 1e5) {
                    Some(x) => cfg.v_vib = Some(x * 1e-3),
                    None => bail!("{}: {v:?} is not a speed in (0, 1e5) mm/s", key(name)),
                },
                "fit_interval_s" => match num(v).filter(|x| *x > 0.0) {
                    Some(x) => cfg.fit_interval = x,
                    None => bail!("{}: {v:?} is not a positive time in s", key(name)),
                },
                "grain_diameter_mm" => cfg.grain_diameter = Some(length_mm(name, v)?),
                "fit_start_s" => match num(v) {
                    Some(x) => cfg.fit_start = x,
                    None => bail!("{}: {v:?} is not a time in s", key(name)),
                },
                other => bail!(
                    "{origin}: key `{NODE_NAME}.{other}`: unknown key (known: positions_mm, \
                     half_window_mm, geometry, flux_form, mu, v_vib_mm_s, fit_interval_s, \
                     fit_start_s, grain_diameter_mm)"
                ),
            }
        }
        cfg.flow
            .validate()
            .map_err(|e| anyhow::anyhow!("{origin}: `{NODE_NAME}`: {e}"))?;
        Ok(cfg)
    }
}

/// Why the estimator settings are fixed while the node runs.
const FIXED_ESTIMATOR: &str = "fixed while the node runs: the profiles waiting in the \
    estimators and the /flow already published were made with it; restart \
    heapflow_analysis with the new value (launch file key heapflow_analysis.<name>)";

/// The node's ROS 2 parameters: its launch-file keys, with the same names. `mu`,
/// `v_vib_mm_s` and `grain_diameter_mm` take 0 for their launch-file `free` / unset.
pub fn param_spec(name: &str) -> Option<ParamSpec> {
    let spec = |description, unit, default: &str, kind, range, allowed, live| ParamSpec {
        description,
        unit,
        default: default.to_string(),
        kind,
        range,
        allowed,
        live,
        fixed_because: FIXED_ESTIMATOR,
    };
    use ParamKind::{Double, String as Text};
    Some(match name {
        "positions_mm" => spec(
            "analysis positions r, from the disk's centre (a list)",
            "mm",
            "[10, 20, 30] x R / 40 mm with heapflow_sim's base.radius_mm R in a launch \
             file, else [10, 20, 30]",
            Double,
            ParamRange::open(0.0, 1e4),
            &[],
            false,
        ),
        "half_window_mm" => spec(
            "half width of the slope fit about each position",
            "mm",
            "5 x min(1, R / 40 mm) with heapflow_sim's base.radius_mm R in a launch file, \
             else 5",
            Double,
            ParamRange::open(0.0, 1e4),
            &[],
            false,
        ),
        "geometry" => spec(
            "flux geometry: planar (2D) or axisymmetric (3D, laboratory)",
            "",
            "planar for heapflow_sim.dimension 2, else axisymmetric",
            Text,
            ParamRange::ANY,
            &["planar", "axisymmetric"],
            false,
        ),
        "flux_form" => spec(
            "flux integrand: signed (mass conservation) or absolute (Eq. 15's |dh|)",
            "",
            "\"signed\"",
            Text,
            ParamRange::ANY,
            &["signed", "absolute"],
            false,
        ),
        "mu" => spec(
            "mu held fixed in the NDT fits from the next fit on; 0: mu is fitted (free)",
            "",
            "0 (free)",
            Double,
            ParamRange {
                min: std::ops::Bound::Included(0.0),
                max: std::ops::Bound::Excluded(10.0),
            },
            &[],
            true,
        ),
        "v_vib_mm_s" => spec(
            "v_vib of the NDT fits from the next fit on; 0: the latest /vibration's",
            "mm/s",
            "0 (from /vibration)",
            Double,
            ParamRange {
                min: std::ops::Bound::Included(0.0),
                max: std::ops::Bound::Excluded(1e5),
            },
            &[],
            true,
        ),
        "fit_interval_s" => spec(
            "profile time between two /ndt_fit",
            "s",
            "0.5",
            Double,
            ParamRange {
                min: std::ops::Bound::Excluded(0.0),
                max: std::ops::Bound::Included(1e6),
            },
            &[],
            true,
        ),
        "fit_start_s" => spec(
            "paper time from which estimates enter the fits (all gathered are kept, so \
             the next fit applies it to every point)",
            "s",
            "0",
            Double,
            ParamRange::closed(-1e6, 1e6),
            &[],
            true,
        ),
        "grain_diameter_mm" => spec(
            "grain diameter d for the shear band's h > 5 d rule; 0: unknown (no /shear_band)",
            "mm",
            "heapflow_sim's grain.diameter_mm in a launch file, else 0",
            Double,
            ParamRange::closed(0.0, 1e4),
            &[],
            false,
        ),
        _ => return None,
    })
}

impl AnalysisConfig {
    /// The configuration as the node's parameters ([`param_spec`]).
    pub fn params(&self) -> Vec<(&'static str, ParameterValue)> {
        use ParameterValue::{Double, DoubleArray, String as Text};
        let geometry = match self.flow.geometry {
            Geometry::Planar => "planar",
            Geometry::Axisymmetric => "axisymmetric",
        };
        let flux_form = match self.flow.flux_form {
            FluxForm::Signed => "signed",
            FluxForm::Absolute => "absolute",
        };
        vec![
            (
                "positions_mm",
                DoubleArray(self.flow.positions.iter().map(|r| r * 1e3).collect()),
            ),
            ("half_window_mm", Double(self.flow.half_window * 1e3)),
            ("geometry", Text(geometry.into())),
            ("flux_form", Text(flux_form.into())),
            (
                "mu",
                Double(match self.mu {
                    MuMode::Free => 0.0,
                    MuMode::Fixed(m) => m,
                }),
            ),
            ("v_vib_mm_s", Double(self.v_vib.map_or(0.0, |v| v * 1e3))),
            ("fit_interval_s", Double(self.fit_interval)),
            ("fit_start_s", Double(self.fit_start)),
            (
                "grain_diameter_mm",
                Double(self.grain_diameter.map_or(0.0, |d| d * 1e3)),
            ),
        ]
    }

    /// Applies a live parameter already checked by [`check_param`].
    fn apply(&mut self, name: &str, v: f64) {
        match name {
            "mu" => {
                self.mu = if v == 0.0 {
                    MuMode::Free
                } else {
                    MuMode::Fixed(v)
                }
            }
            "v_vib_mm_s" => self.v_vib = (v > 0.0).then_some(v * 1e-3),
            "fit_interval_s" => self.fit_interval = v,
            "fit_start_s" => self.fit_start = v,
            _ => {}
        }
    }
}

/// Checks a parameter set: a live key's value against its type and range; any other
/// key is refused unless the value is the one it has (`initial`).
fn check_param(
    initial: &[(&'static str, ParameterValue)],
    name: &str,
    value: &ParameterValue,
) -> Result<(), String> {
    if name == "use_sim_time" {
        return Ok(());
    }
    let spec = param_spec(name).ok_or_else(|| format!("{name}: no such parameter"))?;
    if !spec.live {
        if initial.iter().any(|(n, v)| *n == name && v == value) {
            return Ok(());
        }
        return Err(format!("{name} is {}", spec.fixed_because));
    }
    let x = match value {
        ParameterValue::Double(x) => *x,
        ParameterValue::Integer(i) => *i as f64,
        other => return Err(format!("{name}: expected a double, got {other:?}")),
    };
    if !x.is_finite() || !spec.range.contains(x) {
        return Err(format!("{name}: must be in {}, got {x}", spec.range));
    }
    Ok(())
}

/// The analysis node.
pub struct AnalysisNode {
    node: Arc<Node>,
    spinner: Option<JoinHandle<()>>,
    /// Answers the parameter services while the node lives.
    params: Option<ParamThread>,
    /// Accepted live parameter changes, applied at the next poll.
    changes: Mutex<mpsc::Receiver<(String, f64)>>,
    profiles: Subscription<ProfileScan>,
    vibration: Subscription<VibrationState>,
    flow: Publisher<FlowEstimate>,
    ndt_fit: Publisher<NdtFit>,
    velocity_profiles: Subscription<VelocityProfile>,
    shear_band: Publisher<ShearBand>,
    shear: Option<ShearBandAnalysis>,
    /// The latest scans, for the slopes of a velocity profile of the same stamp.
    recent: BoundedQueue<ProfileScan>,
    /// Velocity profiles whose scan has not arrived yet.
    pending_vp: BoundedQueue<VelocityProfile>,
    /// `/shear_band` messages published.
    pub shear_bands: u64,
    /// `/velocity_profile` messages received.
    pub velocity_profiles_received: u64,
    warned_no_d: bool,
    cfg: AnalysisConfig,
    analyzer: FlowAnalyzer,
    fits: NdtAccumulator,
    /// The latest vibration state seen (v_vib, and the paper time of a stamp).
    pub last_vibration: Option<VibrationState>,
    /// Profiles received.
    pub received: u64,
    /// Profiles refused by the estimators (a malformed scan), each logged.
    pub rejected: u64,
    /// `/flow` messages published (one per profile received and not refused).
    pub analysed: u64,
    /// `/ndt_fit` messages published.
    pub fits_published: u64,
    /// Profile stamp [s] of the last fit.
    last_fit_stamp: Option<f64>,
    warned_no_vvib: bool,
    /// Readers matched to `/flow` at the last look, and when that was: each change is
    /// logged, so that a user (or a test) sees when a recorder will get every /flow.
    flow_readers: usize,
    readers_checked: Option<std::time::Instant>,
    /// Input samples that did not decode (dropped, the node goes on).
    pub undecodable: super::Undecodable,
}

impl AnalysisNode {
    /// Creates the node on `ctx`.
    pub fn new(ctx: &Context, cfg: AnalysisConfig) -> Result<AnalysisNode> {
        let analyzer = FlowAnalyzer::new(cfg.flow.clone())
            .map_err(|e| anyhow::anyhow!("heapflow_analysis: {e}"))?;
        // The settings are the node's parameters (heapflow's own services, with
        // descriptors); the live ones reach the node through `changes`.
        let initial = cfg.params();
        let mut opts = NodeOptions::new()
            .enable_rosout(true)
            .start_parameter_services(false);
        for (name, value) in &initial {
            opts = opts.declare_parameter(name, value.clone());
        }
        let (tx, rx) = mpsc::channel();
        let tx = Mutex::new(tx);
        let check: ParamCheck = Arc::new(move |name, value| check_param(&initial, name, value));
        let validator = check.clone();
        opts = opts
            .parameter_validator(Box::new(move |name, value| validator(name, value)))
            .parameter_set_action(Box::new(move |name, value| {
                let x = match value {
                    ParameterValue::Double(x) => *x,
                    ParameterValue::Integer(i) => *i as f64,
                    _ => return Ok(()),
                };
                if param_spec(name).is_some_and(|s| s.live) {
                    let _ = tx.lock().unwrap().send((name.to_string(), x));
                }
                Ok(())
            }));
        let mut node = ctx
            .new_node(
                NodeName::new("/", NODE_NAME).map_err(|e| anyhow::anyhow!("{e:?}"))?,
                opts,
            )
            .context("creating node heapflow_analysis")?;
        let profiles = subscription(&mut node, crate::io::topics::PROFILE)?;
        let vibration = subscription(&mut node, crate::io::topics::VIBRATION)?;
        let flow = publisher(&mut node, FLOW_TOPIC)?;
        let ndt_fit = publisher(&mut node, NDT_FIT_TOPIC)?;
        // At READER_DEPTH: a shallower reader loses velocity profiles in DDS when the
        // analysis lags a fast simulation (`launch_loses_nothing_in_a_60_s_run`). RustDDS
        // keeps them in its cache even once taken, up to 64 MiB (3700 of 18 kB).
        let velocity_profiles = subscription(&mut node, crate::io::topics::VELOCITY_PROFILE)?;
        let shear_band = publisher(&mut node, SHEAR_BAND_TOPIC)?;
        let shear = match cfg.grain_diameter {
            Some(d) => Some(ShearBandAnalysis::new(d).map_err(anyhow::Error::msg)?),
            None => None,
        };
        let services = ParamServices::new(
            ctx,
            &mut node,
            NODE_NAME,
            ParamHooks {
                spec: param_spec,
                check,
            },
        )?;
        let spinner = Some(spawn_spinner(&mut node)?);
        let node = Arc::new(node);
        let params = Some(services.spawn(node.clone())?);
        let fits = NdtAccumulator::new().with_time_window(cfg.fit_start, f64::INFINITY);
        Ok(AnalysisNode {
            node,
            spinner,
            params,
            changes: Mutex::new(rx),
            profiles,
            vibration,
            flow,
            ndt_fit,
            velocity_profiles,
            shear_band,
            shear,
            recent: BoundedQueue::new(RECENT_SCANS, QUEUE_BYTES, |s| {
                4 * (s.heights.len() + s.intensities.len())
            }),
            pending_vp: BoundedQueue::new(PENDING_VELOCITY_PROFILES, QUEUE_BYTES, |v| {
                4 * (v.r.len() + v.height.len() + v.depth.len() + v.v_t.len() + v.occupancy.len())
            }),
            shear_bands: 0,
            velocity_profiles_received: 0,
            warned_no_d: false,
            cfg,
            analyzer,
            fits,
            last_vibration: None,
            received: 0,
            rejected: 0,
            analysed: 0,
            fits_published: 0,
            last_fit_stamp: None,
            warned_no_vvib: false,
            flow_readers: 0,
            readers_checked: None,
            undecodable: super::Undecodable::default(),
        })
    }

    #[track_caller]
    fn log(&self, level: LogLevel, msg: &str) {
        super::log(&self.node, NODE_NAME, level, false, msg);
    }

    /// v_vib for the fits: the configured one, else the latest `/vibration`'s.
    fn v_vib(&self) -> Option<f64> {
        self.cfg
            .v_vib
            .or_else(|| self.last_vibration.as_ref().map(|v| v.v_vib))
            .filter(|v| *v > 0.0)
    }

    /// The paper time of a profile stamp: its offset from the stamp is taken from
    /// `/vibration` (0 at the end of the ramp); without `/vibration`, the stamp itself.
    fn paper_time(&self, stamp: f64) -> f64 {
        match &self.last_vibration {
            Some(v) => stamp - (v.header.stamp.as_secs_f64() - v.t),
            None => stamp,
        }
    }

    fn publish_flows(&mut self, flows: Vec<FlowEstimate>) -> Result<()> {
        for f in flows {
            let t = self.paper_time(f.header.stamp.as_secs_f64());
            self.fits.add(&f, t);
            let stamp = f.header.stamp.as_secs_f64();
            self.flow
                .publish(f)
                .map_err(|e| anyhow::anyhow!("publishing /flow: {e:?}"))?;
            self.analysed += 1;
            if self
                .last_fit_stamp
                .is_none_or(|s| stamp - s >= self.cfg.fit_interval - 1e-9)
            {
                self.publish_fit(stamp)?;
            }
        }
        Ok(())
    }

    fn publish_fit(&mut self, stamp: f64) -> Result<()> {
        self.last_fit_stamp = Some(stamp);
        let Some(v_vib) = self.v_vib() else {
            if !self.warned_no_vvib {
                self.warned_no_vvib = true;
                self.log(
                    LogLevel::Warn,
                    "no /vibration and no v_vib_mm_s parameter: /ndt_fit waits for v_vib",
                );
            }
            return Ok(());
        };
        let fit = self.fits.fit(v_vib, self.cfg.mu);
        self.ndt_fit
            .publish(fit)
            .map_err(|e| anyhow::anyhow!("publishing /ndt_fit: {e:?}"))?;
        self.fits_published += 1;
        Ok(())
    }

    /// Logs the number of `/flow` readers when it changed (looked at every 0.1 s).
    fn log_flow_readers(&mut self) {
        if self
            .readers_checked
            .is_some_and(|t| t.elapsed() < std::time::Duration::from_millis(100))
        {
            return;
        }
        self.readers_checked = Some(std::time::Instant::now());
        let n = self.flow.get_subscription_count(&self.node);
        if n != self.flow_readers {
            self.flow_readers = n;
            self.log(
                LogLevel::Info,
                &format!("{FLOW_TOPIC}: {n} subscriber(s) matched"),
            );
        }
    }

    /// Takes the profiles waiting, for up to [`POLL_BUDGET`] (and the one under way),
    /// and publishes the `/flow` that became complete; returns how many profiles were
    /// taken.
    pub fn poll(&mut self) -> Result<u64> {
        let started = std::time::Instant::now();
        self.apply_changes();
        self.log_flow_readers();
        while let Some(v) = super::take_decodable(
            &self.vibration,
            crate::io::topics::VIBRATION,
            &mut self.undecodable,
            (&self.node, NODE_NAME),
        )? {
            self.last_vibration = Some(v);
        }
        let mut n = 0;
        // One profile at a time, taking the velocity profiles in between: the two
        // topics arrive on separate readers, and a long batch of one would push the
        // other's partners out of `recent`.
        while started.elapsed() < POLL_BUDGET {
            // While profiles come, velocity profiles are taken only as far as the queue
            // has room (the rest wait in the reader), so none is dropped that a later
            // profile would have matched.
            while self.pending_vp.len() < PENDING_VELOCITY_PROFILES {
                if !self.take_velocity_profile()? {
                    break;
                }
            }
            let Some(scan) = super::take_decodable(
                &self.profiles,
                crate::io::topics::PROFILE,
                &mut self.undecodable,
                (&self.node, NODE_NAME),
            )?
            else {
                // No profile waiting: the velocity profiles waiting beyond the queue
                // push its oldest out.
                while started.elapsed() < POLL_BUDGET && self.take_velocity_profile()? {}
                break;
            };
            n += 1;
            self.received += 1;
            // Old scans go as a matter of course: only what velocity profiles would
            // still want is kept, so their going is not logged.
            self.recent.push(scan.clone());
            self.analyse_velocity_profiles(false)?;
            let pushed = self.analyzer.push(&scan);
            if let Some(n) = self.analyzer.take_notice() {
                self.log(LogLevel::Info, &format!("/profile: {n}"));
            }
            match pushed {
                Ok(flows) => self.publish_flows(flows)?,
                Err(e) => {
                    self.rejected += 1;
                    let stamp = scan.header.stamp.as_secs_f64();
                    self.log(
                        LogLevel::Warn,
                        &format!("profile stamped {stamp} s refused: {e}"),
                    );
                }
            }
        }
        self.analyse_velocity_profiles(false)?;
        Ok(n)
    }

    /// Takes one velocity profile into the queue (its oldest dropped, and logged once
    /// per burst, when full); false when none was waiting.
    fn take_velocity_profile(&mut self) -> Result<bool> {
        let Some(vp) = super::take_decodable(
            &self.velocity_profiles,
            crate::io::topics::VELOCITY_PROFILE,
            &mut self.undecodable,
            (&self.node, NODE_NAME),
        )?
        else {
            return Ok(false);
        };
        self.velocity_profiles_received += 1;
        if let Some(line) = self.pending_vp.push(vp) {
            self.log(
                LogLevel::Warn,
                &format!(
                    "{}: waiting for their /profile, {line}",
                    crate::io::topics::VELOCITY_PROFILE
                ),
            );
        }
        Ok(true)
    }

    /// Fits the velocity profiles whose scan (same stamp) has arrived; with `end`, the
    /// rest are dropped with a warning (their scan never came).
    fn analyse_velocity_profiles(&mut self, end: bool) -> Result<()> {
        while let Some(vp) = self.pending_vp.front() {
            let t = vp.header.stamp.as_secs_f64();
            let scan = self.recent.iter().rev().find(|s| {
                (s.header.stamp.as_secs_f64() - t).abs() <= self.cfg.flow.stamp_tolerance
            });
            let oldest = self.recent.front().map(|s| s.header.stamp.as_secs_f64());
            let Some(scan) = scan else {
                // Wait for the scan, unless it is older than every scan kept (it came
                // and went, or never came) or the stream ended.
                if end || oldest.is_some_and(|o| t < o) {
                    let vp = self.pending_vp.pop_front().expect("front exists");
                    self.log(
                        LogLevel::Warn,
                        &format!(
                            "no /profile stamped {} s for the velocity profile of that stamp; \
                             not analysed",
                            vp.header.stamp.as_secs_f64()
                        ),
                    );
                    continue;
                }
                return Ok(());
            };
            let slopes: Vec<f64> =
                vp.r.iter()
                    .map(|&r| {
                        let f = local_fit(scan, r as f64, self.cfg.flow.half_window);
                        if f.valid { f.slope } else { f64::NAN }
                    })
                    .collect();
            let vp = self.pending_vp.pop_front().expect("front exists");
            let Some(shear) = self.shear.as_mut() else {
                if !self.warned_no_d {
                    self.warned_no_d = true;
                    self.log(
                        LogLevel::Warn,
                        "velocity profiles arrive but the grain diameter is unknown (set \
                         grain_diameter_mm): /shear_band is not published",
                    );
                }
                continue;
            };
            match shear.add(&vp, &slopes) {
                Ok(msg) => {
                    self.shear_band
                        .publish(msg)
                        .map_err(|e| anyhow::anyhow!("publishing /shear_band: {e:?}"))?;
                    self.shear_bands += 1;
                }
                Err(e) => self.log(LogLevel::Warn, &format!("velocity profile refused: {e}")),
            }
        }
        Ok(())
    }

    /// End of the stream: publishes the estimates still waiting for later profiles
    /// (their flux or surface velocity invalid where those never came) and a last fit.
    pub fn flush(&mut self) -> Result<()> {
        self.analyse_velocity_profiles(true)?;
        let rest = self.analyzer.finish();
        // A burst of a dozen messages could overrun a shallow reader (`ros2 topic echo`
        // keeps 5); spaced out, a consumer that keeps up with 50 Hz keeps up with them.
        for f in rest {
            self.publish_flows(vec![f])?;
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        let stamp = self.last_fit_stamp.unwrap_or(0.0);
        self.publish_fit(stamp)?;
        // Nothing published may leave with the node: its readers acknowledge first.
        if let Some(w) = super::await_acks(&[
            (FLOW_TOPIC, &self.flow),
            (NDT_FIT_TOPIC, &self.ndt_fit),
            (SHEAR_BAND_TOPIC, &self.shear_band),
        ]) {
            self.log(LogLevel::Warn, &w);
        }
        Ok(())
    }

    /// Applies the parameters set since the last poll: the next fit uses them.
    fn apply_changes(&mut self) {
        let changes: Vec<(String, f64)> = self.changes.lock().unwrap().try_iter().collect();
        for (name, v) in changes {
            let before = self.cfg.clone();
            self.cfg.apply(&name, v);
            if self.cfg == before {
                continue;
            }
            if name == "fit_start_s" {
                self.fits = std::mem::take(&mut self.fits).with_time_window(v, f64::INFINITY);
            }
            self.log(
                LogLevel::Info,
                &format!("parameter {name} = {v}: used from the next /ndt_fit on"),
            );
        }
    }

    /// Velocity profiles dropped unanalysed because too many waited for their scan.
    pub fn velocity_profiles_dropped(&self) -> u64 {
        self.pending_vp.dropped
    }

    /// Stops the spinner and leaves the graph.
    pub fn shutdown(mut self) {
        self.params.take();
        self.node.stop_spinner();
        if let Some(h) = self.spinner.take() {
            let _ = h.join();
        }
    }
}
