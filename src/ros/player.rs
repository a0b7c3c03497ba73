//! `heapflow play`: republishes a recorded bag on the graph with its original timing
//! (scaled by `rate`), so the analysis node (or any ROS 2 tool) can run on a recorded
//! experiment. Bags without `/clock` get one, stamped with the messages' log times, for
//! `use_sim_time` consumers.

use super::{publisher, spawn_spinner};
use crate::io::bag::{BagReader, RawMessage};
use crate::io::msgs::{
    Clock, FlowEstimate, NdtFit, PointCloud2, ProfileScan, RosMessage, ShearBand, Time,
    VelocityProfile, VibrationState,
};
use anyhow::{Context as _, Result, bail};
use ros2_client::{Context, Node, NodeName, NodeOptions, Publisher};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The node's name on the graph.
pub const NODE_NAME: &str = "heapflow_player";

enum AnyPub {
    Profile(Publisher<ProfileScan>),
    Vibration(Publisher<VibrationState>),
    Clock(Publisher<Clock>),
    Grains(Publisher<PointCloud2>),
    Flow(Publisher<FlowEstimate>),
    NdtFit(Publisher<NdtFit>),
    VelocityProfile(Publisher<VelocityProfile>),
    ShearBand(Publisher<ShearBand>),
}

impl AnyPub {
    fn new(node: &mut Node, topic: &str, type_name: &str) -> Result<AnyPub> {
        Ok(match type_name {
            t if t == ProfileScan::TYPE_NAME => AnyPub::Profile(publisher(node, topic)?),
            t if t == VibrationState::TYPE_NAME => AnyPub::Vibration(publisher(node, topic)?),
            t if t == Clock::TYPE_NAME => AnyPub::Clock(publisher(node, topic)?),
            t if t == PointCloud2::TYPE_NAME => AnyPub::Grains(publisher(node, topic)?),
            t if t == FlowEstimate::TYPE_NAME => AnyPub::Flow(publisher(node, topic)?),
            t if t == NdtFit::TYPE_NAME => AnyPub::NdtFit(publisher(node, topic)?),
            t if t == VelocityProfile::TYPE_NAME => {
                AnyPub::VelocityProfile(publisher(node, topic)?)
            }
            t if t == ShearBand::TYPE_NAME => AnyPub::ShearBand(publisher(node, topic)?),
            other => bail!("topic {topic} has type {other}, which heapflow play cannot republish"),
        })
    }

    fn publish(&self, data: &[u8]) -> Result<()> {
        fn go<T: RosMessage + std::fmt::Debug>(p: &Publisher<T>, data: &[u8]) -> Result<()> {
            let m: T = crate::io::cdr::from_slice(data)?;
            p.publish(m)
                .map_err(|e| anyhow::anyhow!("publishing: {e:?}"))
        }
        match self {
            AnyPub::Profile(p) => go(p, data),
            AnyPub::Vibration(p) => go(p, data),
            AnyPub::Clock(p) => go(p, data),
            AnyPub::Grains(p) => go(p, data),
            AnyPub::Flow(p) => go(p, data),
            AnyPub::NdtFit(p) => go(p, data),
            AnyPub::VelocityProfile(p) => go(p, data),
            AnyPub::ShearBand(p) => go(p, data),
        }
    }

    fn as_any(&self) -> &dyn super::AnyPublisher {
        match self {
            AnyPub::Profile(p) => p,
            AnyPub::Vibration(p) => p,
            AnyPub::Clock(p) => p,
            AnyPub::Grains(p) => p,
            AnyPub::Flow(p) => p,
            AnyPub::NdtFit(p) => p,
            AnyPub::VelocityProfile(p) => p,
            AnyPub::ShearBand(p) => p,
        }
    }
}

/// Options of a replay.
#[derive(Clone, Debug)]
pub struct PlayOptions {
    /// Only these topics (empty: all). E.g. `/profile`, `/vibration`, `/clock`, to run
    /// the analysis node on a bag that already holds an analysis.
    pub topics: Vec<String>,
    /// Speed factor: 2 plays twice as fast as recorded.
    pub rate: f64,
    /// Before playing, wait (up to 10 s) until `/profile` has this many subscribers.
    pub wait_for_subscribers: usize,
}

/// Replays `bag` on `ctx`; returns the number of messages published.
pub fn play(ctx: &Context, bag: &Path, opts: &PlayOptions, stop: &AtomicBool) -> Result<u64> {
    check_rate(opts.rate)?;
    let reader = BagReader::open(bag)?;
    for t in &opts.topics {
        if reader.topic(t).is_err() {
            let have: Vec<&str> = reader.topics().iter().map(|t| t.name.as_str()).collect();
            bail!(
                "{}: no topic {t} (it has {})",
                bag.display(),
                have.join(", ")
            );
        }
    }
    let wanted = |name: &str| opts.topics.is_empty() || opts.topics.iter().any(|t| t == name);
    let mut node = ctx.new_node(
        NodeName::new("/", NODE_NAME).map_err(|e| anyhow::anyhow!("{e:?}"))?,
        NodeOptions::new().enable_rosout(true),
    )?;
    let mut pubs = Vec::new();
    for t in reader.topics().iter().filter(|t| wanted(&t.name)) {
        pubs.push((
            t.name.clone(),
            AnyPub::new(&mut node, &t.name, &t.type_name)?,
        ));
    }
    let synth_clock = if reader
        .topics()
        .iter()
        .any(|t| t.name == crate::io::topics::CLOCK)
    {
        // Recorded (played, or left out on purpose with --topics).
        None
    } else {
        Some(publisher::<Clock>(&mut node, crate::io::topics::CLOCK)?)
    };
    let spinner = spawn_spinner(&mut node)?;
    if opts.wait_for_subscribers > 0 {
        let t0 = Instant::now();
        let profile = pubs
            .iter()
            .find(|(n, _)| n == crate::io::topics::PROFILE)
            .map(|(_, p)| p);
        let Some(profile) = profile else {
            bail!("{} has no /profile to wait on", bag.display())
        };
        while profile.as_any().subscriptions(&node) < opts.wait_for_subscribers {
            if t0.elapsed() > Duration::from_secs(10) {
                bail!("no subscriber for /profile within 10 s");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    let msgs = timeline(&reader, wanted)?;
    let n = paced(&msgs, opts.rate, stop, |m| {
        let p = &pubs
            .iter()
            .find(|(name, _)| *name == m.topic)
            .expect("every topic has a publisher")
            .1;
        p.publish(&m.data)
            .with_context(|| format!("{} at {} ns", m.topic, m.log_time_ns))?;
        if let Some(c) = &synth_clock {
            c.publish(Clock {
                clock: Time::from_nanos(m.log_time_ns)?,
            })
            .map_err(|e| anyhow::anyhow!("publishing /clock: {e:?}"))?;
        }
        Ok(())
    })?;
    // The last messages reach their readers before the publishers go.
    let mut acked: Vec<(&str, &dyn super::AnyPublisher)> = pubs
        .iter()
        .map(|(name, p)| (name.as_str(), p.as_any()))
        .collect();
    if let Some(c) = &synth_clock {
        acked.push((crate::io::topics::CLOCK, c));
    }
    if let Some(w) = super::await_acks(&acked) {
        eprintln!("[{NODE_NAME}] warning: {w}");
    }
    node.stop_spinner();
    let _ = spinner.join();
    Ok(n)
}

/// Refuses a `--rate` that is not a positive number.
pub(crate) fn check_rate(rate: f64) -> Result<()> {
    if !(rate.is_finite() && rate > 0.0) {
        bail!("--rate must be a positive number, got {rate}");
    }
    Ok(())
}

/// The messages of `reader` on the topics `wanted` accepts, in log-time order: what a
/// replay sends.
pub(crate) fn timeline(
    reader: &BagReader,
    wanted: impl Fn(&str) -> bool,
) -> Result<Vec<RawMessage>> {
    let mut msgs: Vec<_> = reader
        .messages()
        .filter(|m| m.as_ref().map_or(true, |m| wanted(&m.topic)))
        .collect::<Result<Vec<_>, _>>()?;
    msgs.sort_by_key(|m| m.log_time_ns);
    Ok(msgs)
}

/// Hands each of `msgs` (in log-time order) to `send` at its log time after the first
/// one's, divided by `rate`, counted from now, until `stop` is set; returns how many
/// were sent. The one timing of `heapflow play` and `heapflow view`.
pub(crate) fn paced(
    msgs: &[RawMessage],
    rate: f64,
    stop: &AtomicBool,
    mut send: impl FnMut(&RawMessage) -> Result<()>,
) -> Result<u64> {
    let t_first = msgs.first().map_or(0, |m| m.log_time_ns);
    let wall0 = Instant::now();
    let mut n = 0;
    for m in msgs {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let due = Duration::from_secs_f64((m.log_time_ns - t_first) as f64 * 1e-9 / rate);
        if let Some(wait) = due.checked_sub(wall0.elapsed()) {
            std::thread::sleep(wait);
        }
        send(m)?;
        n += 1;
    }
    Ok(n)
}
