//! `heapflow launch`: the simulation, analysis and recorder nodes in one process, each a
//! node of its own on the graph (and a DDS participant of its own, as if they ran on
//! different machines). The recorder and the analysis subscribe before the simulation
//! publishes anything; when the scene is over (or on Ctrl-C) the analysis finishes the
//! profiles in flight, the recorder drains what is left, checks that it holds every
//! message published, and finalizes the bag. With `--foxglove` the live view's bridge
//! ([`super::foxglove`]) is a node of the launch too.

use super::analysis_node::{AnalysisConfig, AnalysisNode};
use super::context::RosEnv;
use super::foreign::{MsgResolver, TopicRequest};
use super::foxglove::{LiveServer, RunningBridge};
use super::recorder::Recorder;
use super::sim_node::{Published, SimNode, SimNodeOptions};
use crate::io::bag::BagSummary;
use crate::scene::Scene;
use anyhow::{Context as _, Result, anyhow, bail};
use serde_yaml_ng::{Mapping, Value};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A launch file, read once: which nodes to start, the scene (when the file starts the
/// simulation node, or has its section) and the analysis node's parameters.
#[derive(Clone, Debug)]
pub struct LaunchFile {
    /// The nodes and the recorder's extra topics.
    pub plan: LaunchPlan,
    /// The `heapflow_sim` section as a scene: required when the plan starts the
    /// simulation node; otherwise read when present, for the analysis's grain size.
    pub scene: Option<Scene>,
    /// The `heapflow_analysis` section.
    pub analysis: AnalysisConfig,
}

impl LaunchFile {
    /// Parses `text` (from `origin`; `dir` is the file's directory, for relative
    /// `msg_path` entries). Unknown keys and bad values are errors naming the key.
    pub fn parse(text: &str, origin: &str, dir: &Path) -> Result<LaunchFile> {
        let doc = crate::scene::read_document(text, origin)?;
        let plan = LaunchPlan::from_launch_doc(&doc, origin, dir)?;
        let has_sim = node_params(&doc, crate::scene::DEFAULT_NODE_NAME, origin)
            .ok()
            .flatten()
            .is_some();
        let scene = if plan.sim {
            Some(Scene::from_yaml_value(doc.clone(), origin)?)
        } else if has_sim {
            Scene::from_yaml_value(doc.clone(), origin).ok()
        } else {
            None
        };
        let analysis = AnalysisConfig::from_launch_doc(&doc, origin, scene.as_ref())?;
        Ok(LaunchFile {
            plan,
            scene,
            analysis,
        })
    }
    /// Only the analysis node's parameters (`heapflow analysis-node`): the file's
    /// other sections are read only for the grain size, and their errors ignored.
    pub fn analysis_only(text: &str, origin: &str) -> Result<AnalysisConfig> {
        let doc = crate::scene::read_document(text, origin)?;
        check_sections(&doc, origin)?;
        let scene = Scene::from_yaml_value(doc.clone(), origin).ok();
        AnalysisConfig::from_launch_doc(&doc, origin, scene.as_ref())
    }
}

/// The section of a launch file that says which nodes to start.
pub const LAUNCH_SECTION: &str = "heapflow_launch";
/// The nodes a launch can start.
pub const NODES: [&str; 3] = [
    crate::scene::DEFAULT_NODE_NAME,
    super::analysis_node::NODE_NAME,
    super::recorder::NODE_NAME,
];

/// The node sections a launch file may hold for heapflow.
pub const SECTIONS: [&str; 4] = [LAUNCH_SECTION, NODES[0], NODES[1], NODES[2]];

/// Refuses a top-level section whose name is a near miss of one in [`SECTIONS`]
/// (`heapflow_analysiss`), which would otherwise be ignored as another node's section,
/// suggesting the name meant. Other nodes' sections and ROS 2 wildcards (`/**`) pass.
fn check_sections(doc: &Value, origin: &str) -> Result<()> {
    let Value::Mapping(top) = doc else {
        return Ok(());
    };
    for k in top.keys().filter_map(Value::as_str) {
        let name = k.strip_prefix('/').unwrap_or(k);
        if SECTIONS.contains(&name) || name.contains('*') {
            continue;
        }
        if let Some(best) = crate::scene::closest(name, &SECTIONS) {
            bail!(
                "{origin}: section `{k}` is not one heapflow reads: did you mean `{best}`? \
                 (heapflow reads {}; other nodes' sections are ignored)",
                SECTIONS.join(", ")
            );
        }
    }
    Ok(())
}

/// The `ros__parameters` map of node section `node` in a launch file, if there is one:
/// [`crate::scene::node_params`], its error shown without the word "scene key" (the
/// message names the file and the node).
pub fn node_params<'a>(doc: &'a Value, node: &str, origin: &str) -> Result<Option<&'a Mapping>> {
    crate::scene::node_params(doc, node, origin).map_err(|e| match e.key {
        Some(k) if k != "ros__parameters" => anyhow!("{}: key `{k}`: {}", e.origin, e.message),
        _ => anyhow!("{}: {}", e.origin, e.message),
    })
}

fn string_list(v: &Value, key: &str, origin: &str) -> Result<Vec<String>> {
    let list = v
        .as_sequence()
        .with_context(|| format!("{origin}: `{key}` must be a list of strings"))?;
    list.iter()
        .map(|x| {
            x.as_str()
                .map(str::to_string)
                .with_context(|| format!("{origin}: `{key}`: {x:?} is not a string"))
        })
        .collect()
}

/// What the recorder records besides heapflow's own topics (section
/// `heapflow_recorder` of a launch file, or `heapflow record --topic/--msg-path`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RecorderConfig {
    /// Extra topics, `/name` or `/name:pkg/msg/Type` (key `topics`).
    pub topics: Vec<TopicRequest>,
    /// Directories holding `<pkg>/msg/<Type>.msg` for their definitions (key
    /// `msg_path`; relative paths are relative to the launch file).
    pub msg_path: Vec<PathBuf>,
}

impl RecorderConfig {
    /// The resolver for the extra topics' definitions (`msg_path`, then
    /// `$AMENT_PREFIX_PATH`).
    pub fn resolver(&self) -> Result<MsgResolver> {
        for d in &self.msg_path {
            super::foreign::check_msg_dir(d)?;
        }
        Ok(MsgResolver::new(&self.msg_path))
    }
}

/// Which nodes a launch starts, and the recorder's configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct LaunchPlan {
    /// Start `heapflow_sim`.
    pub sim: bool,
    /// Start `heapflow_analysis`.
    pub analysis: bool,
    /// Start `heapflow_recorder`.
    pub recorder: bool,
    /// The recorder's extra topics.
    pub record: RecorderConfig,
}

impl Default for LaunchPlan {
    fn default() -> Self {
        LaunchPlan {
            sim: true,
            analysis: true,
            recorder: true,
            record: RecorderConfig::default(),
        }
    }
}

impl LaunchPlan {
    /// Reads sections `heapflow_launch` (key `nodes`: the nodes to start, default all
    /// three) and `heapflow_recorder` (keys `topics`, `msg_path`) of a launch file.
    /// `dir` is the file's directory, for relative `msg_path` entries.
    pub fn from_launch_doc(doc: &Value, origin: &str, dir: &Path) -> Result<LaunchPlan> {
        check_sections(doc, origin)?;
        let mut plan = LaunchPlan::default();
        if let Some(m) = node_params(doc, LAUNCH_SECTION, origin)? {
            for (k, v) in m {
                match k.as_str().unwrap_or("?") {
                    "nodes" => {
                        let key = format!("{LAUNCH_SECTION}.nodes");
                        let names = string_list(v, &key, origin)?;
                        if names.is_empty() {
                            bail!("{origin}: `{key}` is empty: name at least one of {NODES:?}");
                        }
                        for n in &names {
                            if !NODES.contains(&n.as_str()) {
                                bail!("{origin}: `{key}`: unknown node {n:?} (known: {NODES:?})");
                            }
                        }
                        let has = |n: &str| names.iter().any(|x| x == n);
                        plan.sim = has(NODES[0]);
                        plan.analysis = has(NODES[1]);
                        plan.recorder = has(NODES[2]);
                    }
                    other => bail!(
                        "{origin}: key `{LAUNCH_SECTION}.{other}`: unknown key (known: nodes)"
                    ),
                }
            }
        }
        let rec = super::recorder::NODE_NAME;
        if let Some(m) = node_params(doc, rec, origin)? {
            for (k, v) in m {
                match k.as_str().unwrap_or("?") {
                    "topics" => {
                        let key = format!("{rec}.topics");
                        for t in string_list(v, &key, origin)? {
                            plan.record
                                .topics
                                .push(t.parse().with_context(|| format!("{origin}: `{key}`"))?);
                        }
                    }
                    "msg_path" => {
                        let key = format!("{rec}.msg_path");
                        plan.record.msg_path = string_list(v, &key, origin)?
                            .into_iter()
                            .map(|p| dir.join(p))
                            .collect();
                    }
                    other => bail!(
                        "{origin}: key `{rec}.{other}`: unknown key (known: topics, msg_path)"
                    ),
                }
            }
        }
        Ok(plan)
    }
}

/// What a launch did.
#[derive(Debug)]
pub struct LaunchReport {
    /// Published by the simulation node (if it ran).
    pub published: Option<Published>,
    /// Recorded by the recorder from the simulation's topics (if it ran).
    pub recorded: Option<Published>,
    /// `/flow` messages published by the analysis node (if it ran).
    pub flows: Option<u64>,
    /// The bag (if the recorder ran).
    pub bag: Option<BagSummary>,
}

/// How long the analysis and the recorder may go, after the simulation ends, without
/// taking a message before what is still in flight counts as lost. A backlog that is
/// being worked through is waited for however long it takes: on a loaded machine the
/// analysis of a fast continuum run can end many seconds behind it.
const DRAIN_TIMEOUT: Duration = Duration::from_secs(10);

/// Runs the nodes of `plan`: `scene` as the simulation node, the analysis node with
/// `analysis`, the recorder into `bag_dir`, and with `live` the Foxglove bridge feeding
/// that server. With the simulation, the run ends when the scene is over and every
/// message published is recorded (a loss is an error naming what is missing); without
/// it, on `stop`. `stop` (Ctrl-C) ends the run early with a complete bag.
pub fn launch(
    plan: &LaunchPlan,
    scene: Option<&Scene>,
    analysis: &AnalysisConfig,
    bag_dir: &Path,
    opts: &SimNodeOptions,
    stop: Arc<AtomicBool>,
    live: Option<Arc<LiveServer>>,
) -> Result<LaunchReport> {
    if !(plan.sim || plan.analysis || plan.recorder) {
        bail!("the launch starts no node");
    }
    if plan.recorder {
        crate::run::check_output_dir(bag_dir)?;
    }
    let scene = match (plan.sim, scene) {
        (true, Some(s)) => Some(s),
        (true, None) => bail!("the launch starts heapflow_sim but has no scene"),
        (false, _) => None,
    };
    // Refuse an unusable scene before anything appears on the graph.
    if let Some(scene) = scene {
        crate::tier::time_step::time_step(scene)?;
    }
    let env = RosEnv::from_env()?;
    // One DDS participant per node, as if they ran in separate processes: they find
    // each other by ordinary discovery, which is also what makes the match observable.
    let recorder = match plan.recorder {
        true => Some(Arc::new(Mutex::new(Recorder::with_extra_topics(
            &env.context()?,
            bag_dir,
            &plan.record.topics,
            plan.record.resolver()?,
        )?))),
        false => None,
    };
    let analysis = match plan.analysis {
        true => Some(Arc::new(Mutex::new(AnalysisNode::new(
            &env.context()?,
            analysis.clone(),
        )?))),
        false => None,
    };
    let bridge = match live {
        Some(server) => Some(RunningBridge::start(&env.context()?, server)?),
        None => None,
    };
    let sim = match scene {
        Some(scene) => Some((SimNode::new(&env.context()?, scene)?, scene)),
        None => None,
    };
    let nodes = Nodes { recorder, analysis };
    // Nothing published may be lost to discovery: every reader matched first.
    if let Some((sim, _)) = &sim {
        let profile_readers =
            plan.recorder as usize + plan.analysis as usize + bridge.is_some() as usize;
        if profile_readers > 0 {
            sim.wait_for_subscribers(profile_readers, plan.recorder, Duration::from_secs(10))?;
        }
    }
    if let (Some(r), true) = (&nodes.recorder, plan.analysis) {
        let t0 = Instant::now();
        while r.lock().unwrap().analysis_publishers() < 1 {
            if t0.elapsed() > Duration::from_secs(10) {
                bail!("the recorder did not discover the analysis node's /flow within 10 s");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    let sim_done = Arc::new(AtomicBool::new(false));
    // The analysis and the recorder each poll on a thread of their own, so neither
    // waits for the other while the simulation publishes.
    let poller = |name: &str, poll: Box<dyn FnMut() -> Result<u64> + Send>| {
        let sim_done = sim_done.clone();
        let mut poll = poll;
        std::thread::Builder::new()
            .name(name.into())
            .spawn(move || -> Result<()> {
                while !sim_done.load(Ordering::Acquire) {
                    if poll()? == 0 {
                        std::thread::sleep(Duration::from_millis(1));
                    }
                }
                Ok(())
            })
    };
    let mut threads = Vec::new();
    if let Some(a) = nodes.analysis.clone() {
        threads.push((
            "analysis",
            poller("analysis", Box::new(move || a.lock().unwrap().poll()))?,
        ));
    }
    if let Some(r) = nodes.recorder.clone() {
        threads.push((
            "recorder",
            poller("recorder", Box::new(move || r.lock().unwrap().poll()))?,
        ));
    }
    let run = match &sim {
        Some((sim, scene)) => sim.run(scene, opts, &stop).map(Some),
        None => {
            while !stop.load(Ordering::SeqCst) {
                std::thread::sleep(Duration::from_millis(20));
            }
            Ok(None)
        }
    };
    sim_done.store(true, Ordering::Release);
    let mut thread_result = Ok(());
    for (name, t) in threads {
        let r = t
            .join()
            .map_err(|_| anyhow::anyhow!("the {name} thread panicked"))
            .and_then(|r| r);
        if thread_result.is_ok() {
            thread_result = r;
        }
    }
    let published = match run {
        Ok(p) => p,
        Err(e) => {
            // Keep what was recorded: finalize the bag before reporting.
            nodes.poll_all()?;
            let (bag, _) = nodes.finish(sim.map(|s| s.0))?;
            match bag {
                Some(b) => bail!(
                    "{e:#}\nthe bag {} was finalized with the {} messages received",
                    b.dir.display(),
                    b.message_count
                ),
                None => return Err(e),
            }
        }
    };
    thread_result?;
    if let Some(published) = published {
        nodes.drain(&published)?;
    } else {
        nodes.flush()?;
    }
    let recorded = match (&nodes.recorder, &published) {
        (Some(r), Some(_)) => Some(r.lock().unwrap().received()),
        _ => None,
    };
    let (bag, flows) = nodes.finish(sim.map(|s| s.0))?;
    // After the simulation node has left: its last messages reached the bridge.
    if let Some(b) = bridge {
        b.finish()?;
    }
    Ok(LaunchReport {
        published,
        recorded,
        flows,
        bag,
    })
}

/// The analysis and recorder nodes of a launch, shared with their polling threads.
struct Nodes {
    recorder: Option<Arc<Mutex<Recorder>>>,
    analysis: Option<Arc<Mutex<AnalysisNode>>>,
}

impl Nodes {
    /// End without a simulation (Ctrl-C): the analysis flushes, the recorder takes
    /// what is in flight.
    fn flush(&self) -> Result<()> {
        if let Some(a) = &self.analysis {
            let mut a = a.lock().unwrap();
            a.poll()?;
            a.flush()?;
        }
        // flush() waited for the recorder's acknowledgements: it holds everything.
        self.poll_all()
    }

    fn poll_all(&self) -> Result<()> {
        if let Some(a) = &self.analysis {
            a.lock().unwrap().poll()?;
        }
        if let Some(r) = &self.recorder {
            r.lock().unwrap().poll()?;
        }
        Ok(())
    }

    /// Waits until the analysis has received every profile published (then flushes the
    /// estimates still waiting for later profiles) and the recorder holds every message
    /// published, /flow and /ndt_fit included.
    fn drain(&self, published: &Published) -> Result<()> {
        let mut t0 = Instant::now();
        let mut flushed = false;
        let mut last_counts = None;
        loop {
            self.poll_all()?;
            let mut analysis = None;
            if let Some(a) = &self.analysis {
                let mut a = a.lock().unwrap();
                if !flushed
                    && a.received == published.profile
                    && a.velocity_profiles_received == published.velocity_profile
                {
                    a.flush()?;
                    flushed = true;
                }
                analysis = Some((
                    a.analysed + a.rejected,
                    a.analysed,
                    a.fits_published,
                    a.shear_bands,
                    (a.received, a.velocity_profiles_received, a.rejected),
                ));
            }
            let analysed = analysis.is_none_or(|(n, ..)| flushed && n == published.profile);
            let (recorded, missing) = match &self.recorder {
                Some(r) => {
                    let r = r.lock().unwrap();
                    let got = r.received();
                    let (flow, fit, sb) = (
                        r.received_flow(),
                        r.received_ndt_fit(),
                        r.received_shear_band(),
                    );
                    let done = got == *published
                        && analysis.is_none_or(|(_, f, n, b, _)| {
                            flushed && flow == f && fit == n && sb == b
                        });
                    (
                        done,
                        format!("recorded {got:?}, {flow} /flow, {fit} /ndt_fit, {sb} /shear_band"),
                    )
                }
                None => (true, String::new()),
            };
            if analysed && recorded {
                return Ok(());
            }
            // Progress is anything taken since the last look.
            let counts = (analysis.map(|a| (a.0, a.4)), missing.clone());
            if last_counts.as_ref() != Some(&counts) {
                last_counts = Some(counts);
                t0 = Instant::now();
            }
            if t0.elapsed() > DRAIN_TIMEOUT {
                let held = match &self.recorder {
                    Some(r) => format!(
                        "; the bag {} holds what arrived",
                        r.lock().unwrap().bag_dir().display()
                    ),
                    None => String::new(),
                };
                let sent = match analysis {
                    Some((_, f, n, b, (p, v, r))) => format!(
                        "{f} /flow, {n} /ndt_fit, {b} /shear_band (the analysis took {p} \
                         /profile, refused {r}, took {v} /velocity_profile{})",
                        if flushed {
                            ""
                        } else {
                            ", and waits for the rest"
                        }
                    ),
                    None => "no analysis".to_string(),
                };
                bail!(
                    "messages were lost (nothing more arrived in {} s): published \
                     {published:?}, {sent}; {missing}{held}",
                    DRAIN_TIMEOUT.as_secs()
                );
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Finalizes the bag and leaves the graph: (the bag, /flow messages published).
    fn finish(self, sim: Option<SimNode>) -> Result<(Option<BagSummary>, Option<u64>)> {
        let bag = match self.recorder {
            Some(r) => Some(
                Arc::try_unwrap(r)
                    .map_err(|_| anyhow::anyhow!("recorder still in use"))?
                    .into_inner()
                    .unwrap()
                    .finish()?,
            ),
            None => None,
        };
        let mut flows = None;
        if let Some(a) = self.analysis
            && let Ok(a) = Arc::try_unwrap(a)
        {
            let a = a.into_inner().unwrap();
            flows = Some(a.analysed);
            a.shutdown();
        }
        if let Some(sim) = sim {
            sim.shutdown();
        }
        Ok((bag, flows))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(text: &str) -> Result<LaunchPlan> {
        LaunchPlan::from_launch_doc(
            &serde_yaml_ng::from_str(text).unwrap(),
            "t.yaml",
            Path::new("/cfg"),
        )
    }

    /// What was missing (issue 14): the live node kept r = 10, 20, 30 mm whatever the
    /// disk, while `heapflow analyze` of the same scene's bag scales them with R. Both
    /// now take the scene's positions and windows; a file without a scene keeps the
    /// paper's.
    #[test]
    fn the_live_analysis_positions_scale_with_the_launch_files_disk() {
        let sim = |r: f64| {
            format!(
                "heapflow_sim:\n  ros__parameters:\n    dimension: 2\n    base.radius_mm: {r}\n"
            )
        };
        for (r_mm, want_mm, window_mm) in [
            (80.0, [20.0, 40.0, 60.0], 5.0),
            (40.0, [10.0, 20.0, 30.0], 5.0),
            (20.0, [5.0, 10.0, 15.0], 2.5),
        ] {
            for cfg in [
                LaunchFile::parse(&sim(r_mm), "t.yaml", Path::new("/cfg"))
                    .unwrap()
                    .analysis,
                LaunchFile::analysis_only(&sim(r_mm), "t.yaml").unwrap(),
            ] {
                let got: Vec<f64> = cfg.flow.positions.iter().map(|r| r * 1e3).collect();
                assert_eq!(got.len(), 3, "R = {r_mm} mm: {got:?}");
                for (g, w) in got.iter().zip(want_mm) {
                    assert!((g - w).abs() < 1e-9, "R = {r_mm} mm: {got:?}");
                }
                assert!(
                    (cfg.flow.half_window * 1e3 - window_mm).abs() < 1e-9,
                    "R = {r_mm} mm: {}",
                    cfg.flow.half_window
                );
                assert_eq!(cfg.flow.geometry, crate::analysis::Geometry::Planar);
            }
        }
        // A key given wins over the scene's default.
        let text = format!(
            "{}heapflow_analysis:\n  ros__parameters:\n    positions_mm: [12.0]\n",
            sim(80.0)
        );
        let cfg = LaunchFile::analysis_only(&text, "t.yaml").unwrap();
        assert_eq!(cfg.flow.positions, vec![0.012]);
        // No scene: the paper's positions, axisymmetric as for laboratory data.
        let lab = LaunchFile::analysis_only(
            "heapflow_analysis:\n  ros__parameters:\n    mu: free\n",
            "t.yaml",
        )
        .unwrap();
        assert_eq!(
            lab.flow.positions,
            crate::analysis::DEM_POSITIONS_M.to_vec()
        );
        assert_eq!(lab.flow.geometry, crate::analysis::Geometry::Axisymmetric);
    }

    #[test]
    fn without_a_launch_section_all_three_nodes_start() {
        let p = plan("heapflow_sim:\n  ros__parameters: {dimension: 2}\n").unwrap();
        assert_eq!(p, LaunchPlan::default());
    }

    #[test]
    fn other_nodes_sections_and_wildcards_are_ignored() {
        let p = plan(
            "heapflow_sim:\n  ros__parameters: {}\ntalker:\n  ros__parameters: {}\n\
             /**:\n  ros__parameters: {use_sim_time: true}\n",
        )
        .unwrap();
        assert_eq!(p, LaunchPlan::default());
    }

    #[test]
    fn an_empty_ros_parameters_map_gives_the_defaults() {
        let p = plan("heapflow_launch:\n  ros__parameters:\n").unwrap();
        assert_eq!(p, LaunchPlan::default());
    }

    #[test]
    fn the_launch_section_names_the_nodes_and_the_recorder_its_topics() {
        let p = plan(
            "heapflow_launch:\n  ros__parameters:\n    nodes: [heapflow_analysis, heapflow_recorder]\n\
             heapflow_recorder:\n  ros__parameters:\n    topics: [/lab/t, '/x:a/msg/B']\n    msg_path: [msgs]\n",
        )
        .unwrap();
        assert!(!p.sim && p.analysis && p.recorder);
        assert_eq!(p.record.topics.len(), 2);
        assert_eq!(p.record.topics[1].type_name.as_deref(), Some("a/msg/B"));
        assert_eq!(p.record.msg_path, vec![PathBuf::from("/cfg/msgs")]);
    }

    #[test]
    fn bad_launch_sections_are_errors_naming_the_key() {
        for (text, want) in [
            (
                "heapflow_launch:\n  ros__parameters: {nodes: [heapflow_sim, talker]}\n",
                "unknown node \"talker\"",
            ),
            (
                "heapflow_launch:\n  ros__parameters: {nodes: []}\n",
                "`heapflow_launch.nodes` is empty",
            ),
            (
                "heapflow_launch:\n  ros__parameters: {node: [heapflow_sim]}\n",
                "`heapflow_launch.node`: unknown key",
            ),
            (
                "heapflow_recorder:\n  ros__parameters: {topics: [chatter]}\n",
                "heapflow_recorder.topics",
            ),
            (
                "heapflow_launch: {nodes: [heapflow_sim]}\n",
                "t.yaml: node section `heapflow_launch` has no `ros__parameters` map",
            ),
            // The same reader as scene files: nothing beside `ros__parameters`.
            (
                "heapflow_recorder:\n  ros__parameters: {}\n  topics: [/a]\n",
                "t.yaml: key `heapflow_recorder.topics`: unknown key in node section \
                 `heapflow_recorder`",
            ),
            // A misspelt section would be ignored as another node's.
            (
                "heapflow_sim:\n  ros__parameters: {}\nheapflow_analysiss:\n  ros__parameters: {}\n",
                "t.yaml: section `heapflow_analysiss` is not one heapflow reads: did you mean \
                 `heapflow_analysis`?",
            ),
            (
                "/heapflow_recordr:\n  ros__parameters: {}\n",
                "did you mean `heapflow_recorder`?",
            ),
            (
                "heapflow_launch:\n  ros__parameters: [heapflow_sim]\n",
                "t.yaml: `heapflow_launch.ros__parameters` must be a map of parameters",
            ),
        ] {
            let e = format!("{:#}", plan(text).unwrap_err());
            assert!(e.contains(want), "{text}: {e}");
        }
    }
}
