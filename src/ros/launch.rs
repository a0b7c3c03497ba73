//! `heapflow launch`: the simulation, analysis and recorder nodes in one process, each a
//! node of its own on the graph (and a DDS participant of its own, as if they ran on
//! different machines). The recorder and the analysis subscribe before the simulation
//! publishes anything; when the scene is over (or on Ctrl-C) the analysis finishes the
//! profiles in flight, the recorder drains what is left, checks that it holds every
//! message published, and finalizes the bag.

use super::analysis_node::{AnalysisConfig, AnalysisNode};
use super::context::RosEnv;
use super::recorder::Recorder;
use super::sim_node::{Published, SimNode, SimNodeOptions};
use crate::bag::BagSummary;
use crate::scene::Scene;
use anyhow::{Result, bail};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// What a launch did.
#[derive(Debug)]
pub struct LaunchReport {
    /// Published by the simulation node.
    pub published: Published,
    /// Recorded by the recorder.
    pub recorded: Published,
    /// `/flow` messages published by the analysis node (one per profile).
    pub flows: u64,
    /// The bag.
    pub bag: BagSummary,
}

/// How long the recorder may take, after the simulation ends, to receive what is still
/// in flight.
const DRAIN_TIMEOUT: Duration = Duration::from_secs(10);

/// Runs `scene` as a simulation node and records it into `bag_dir`. `stop` (Ctrl-C)
/// ends the run early with a complete bag.
pub fn launch(
    scene: &Scene,
    analysis: &AnalysisConfig,
    bag_dir: &Path,
    opts: &SimNodeOptions,
    stop: Arc<AtomicBool>,
) -> Result<LaunchReport> {
    crate::run::check_output_dir(bag_dir)?;
    // Refuse an unusable scene before anything appears on the graph.
    crate::sim::time_step(scene)?;
    let env = RosEnv::from_env()?;
    // One DDS participant per node, as if they ran in separate processes: they find
    // each other by ordinary discovery, which is also what makes the match observable.
    let rec_ctx = env.context()?;
    let ana_ctx = env.context()?;
    let sim_ctx = env.context()?;
    let recorder = Arc::new(Mutex::new(Recorder::new(&rec_ctx, bag_dir)?));
    let analysis = Arc::new(Mutex::new(AnalysisNode::new(&ana_ctx, analysis.clone())?));
    let sim = SimNode::new(&sim_ctx, scene)?;
    // Every publisher needs both readers (recorder and analysis) before it starts.
    sim.wait_for_subscribers(2, Duration::from_secs(10))?;
    let t0 = Instant::now();
    while recorder.lock().unwrap().flow_publishers() < 1 {
        if t0.elapsed() > Duration::from_secs(10) {
            bail!("the recorder did not discover the analysis node's /flow within 10 s");
        }
        std::thread::sleep(Duration::from_millis(10));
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
    let a = analysis.clone();
    let ana_thread = poller("analysis", Box::new(move || a.lock().unwrap().poll()))?;
    let r = recorder.clone();
    let rec_thread = poller("recorder", Box::new(move || r.lock().unwrap().poll()))?;
    let run = sim.run(scene, opts, &stop);
    sim_done.store(true, Ordering::Release);
    let rec_result = rec_thread
        .join()
        .map_err(|_| anyhow::anyhow!("the recorder thread panicked"))?
        .and(
            ana_thread
                .join()
                .map_err(|_| anyhow::anyhow!("the analysis thread panicked"))?,
        );
    let published = match run {
        Ok(p) => p,
        Err(e) => {
            // Keep what was recorded: finalize the bag before reporting.
            let _ = analysis.lock().unwrap().poll();
            let _ = recorder.lock().unwrap().poll();
            let summary = finish(recorder, analysis, sim)?;
            bail!(
                "{e:#}\nthe bag {} was finalized with the {} messages received",
                summary.dir.display(),
                summary.message_count
            );
        }
    };
    rec_result?;
    // Drain what is still in flight, until every published message is in the bag.
    let t0 = Instant::now();
    loop {
        let flows = {
            let mut a = analysis.lock().unwrap();
            a.poll()?;
            a.analysed
        };
        let mut r = recorder.lock().unwrap();
        r.poll()?;
        if r.received() == published && flows == published.profile && r.received_flow() == flows {
            break;
        }
        if t0.elapsed() > DRAIN_TIMEOUT {
            let (got, got_flow) = (r.received(), r.received_flow());
            drop(r);
            let summary = finish(recorder, analysis, sim)?;
            bail!(
                "messages were lost: published {published:?} and {flows} /flow, recorded {got:?} and \
                 {got_flow} /flow; the bag {} holds what arrived",
                summary.dir.display()
            );
        }
        drop(r);
        std::thread::sleep(Duration::from_millis(2));
    }
    let recorded = recorder.lock().unwrap().received();
    let flows = analysis.lock().unwrap().analysed;
    let bag = finish(recorder, analysis, sim)?;
    Ok(LaunchReport {
        published,
        recorded,
        flows,
        bag,
    })
}

fn finish(
    recorder: Arc<Mutex<Recorder>>,
    analysis: Arc<Mutex<AnalysisNode>>,
    sim: SimNode,
) -> Result<BagSummary> {
    let rec = Arc::try_unwrap(recorder)
        .map_err(|_| anyhow::anyhow!("recorder still in use"))?
        .into_inner()
        .unwrap();
    let summary = rec.finish()?;
    if let Ok(a) = Arc::try_unwrap(analysis) {
        a.into_inner().unwrap().shutdown();
    }
    sim.shutdown();
    Ok(summary)
}
