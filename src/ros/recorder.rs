//! The recorder node `heapflow_recorder`: subscribes to heapflow's topics on the DDS
//! graph and writes every message it receives into a rosbag2 bag of the same format as
//! `heapflow sim` writes (same readers open it), with the topics' QoS recorded in the
//! channel metadata and `metadata.yaml`. Messages are logged at their header stamp
//! (simulated time), so a recorded bag lines up with a directly written one.
//!
//! Topics named on the command line (`--topic /name[:pkg/msg/Type]`) of any type are
//! recorded too, as the raw CDR bytes that arrive, with the schema assembled from `.msg`
//! files ([`super::foreign`]); the type of a topic given without one is taken from its
//! publishers once discovery finds them, and the reader takes their reliability.

use super::foreign::{
    MsgResolver, RawAdapter, RawCdr, TopicRequest, dds_type_from_ros, ros_type_from_dds,
};
use super::{READER_DEPTH, spawn_spinner, subscription};
use crate::io::bag;
use crate::io::bag::{BagSummary, BagWriter, TopicHandle, Untyped};
use crate::io::msgs::{
    Clock, FlowEstimate, NdtFit, PointCloud2, ProfileScan, RosMessage, ShearBand, VelocityProfile,
    VibrationState,
};
use crate::io::topics;
use crate::ros::sim_node::Published;
use anyhow::{Context as _, Result, bail};
use ros2_client::{Context, Node, NodeName, NodeOptions, Subscription};
use rustdds::no_key::DataReader;
use rustdds::policy::{Durability, History, Reliability};
use rustdds::{QosPolicyBuilder, TopicKind};
use std::path::Path;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The node's name on the graph.
pub const NODE_NAME: &str = "heapflow_recorder";

struct Channel<T: RosMessage> {
    topic: &'static str,
    sub: Subscription<T>,
    /// Samples that did not decode (dropped, the recorder goes on).
    bad: super::Undecodable,
    handle: Option<TopicHandle<T>>,
    count: u64,
    /// Log time of the latest message [ns].
    last_ns: u64,
}

fn channel<T: RosMessage + 'static>(node: &mut Node, topic: &'static str) -> Result<Channel<T>> {
    Ok(Channel {
        topic,
        sub: subscription::<T>(node, topic)?,
        bad: super::Undecodable::default(),
        handle: None,
        count: 0,
        last_ns: 0,
    })
}

impl<T: RosMessage + 'static> Channel<T> {
    /// Takes everything waiting and writes it; the bag topic is added on the first
    /// message, so topics nobody publishes do not appear in the bag.
    fn drain(
        &mut self,
        bag: &mut BagWriter,
        node: &Node,
        stamp: impl Fn(&T) -> u64,
    ) -> Result<u64> {
        let mut n = 0;
        while let Some(msg) =
            super::take_decodable(&self.sub, self.topic, &mut self.bad, (node, NODE_NAME))?
        {
            let h = match self.handle {
                Some(h) => h,
                None => {
                    let h = bag.add_topic::<T>(self.topic, crate::io::topics::TOPIC_QOS)?;
                    self.handle = Some(h);
                    h
                }
            };
            let t = stamp(&msg);
            bag.write(&h, t, &msg)?;
            self.last_ns = t;
            n += 1;
        }
        self.count += n;
        Ok(n)
    }
}

/// A topic named on the command line, waiting for its type or being recorded.
enum Extra {
    /// Not yet seen on the graph (no type given, no publisher discovered).
    Waiting(TopicRequest),
    Recording {
        topic: String,
        /// Its ROS type (`pkg/msg/Type`).
        ros_type: String,
        reader: Box<DataReader<RawCdr, RawAdapter>>,
        handle: TopicHandle<Untyped>,
        count: u64,
        /// Log time of the previous message [ns], so log times never go backwards.
        last_ns: u64,
    },
}

/// An RTPS timestamp (seconds and 2^-32 fractions since 1970) in ns.
fn rtps_ns(t: rustdds::Timestamp) -> u64 {
    let ticks = t.to_ticks();
    (ticks >> 32) * 1_000_000_000 + (((ticks & 0xffff_ffff) * 1_000_000_000) >> 32)
}

fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn ns(t: &crate::io::msgs::Time) -> u64 {
    t.to_nanos().max(0) as u64
}

/// The recorder node and its bag.
pub struct Recorder {
    node: Node,
    spinner: Option<JoinHandle<()>>,
    bag: BagWriter,
    profile: Channel<ProfileScan>,
    vibration: Channel<VibrationState>,
    clock: Channel<Clock>,
    grains: Channel<PointCloud2>,
    points: Channel<PointCloud2>,
    flow: Channel<FlowEstimate>,
    ndt_fit: Channel<NdtFit>,
    velocity_profile: Channel<VelocityProfile>,
    shear_band: Channel<ShearBand>,
    ctx: Context,
    extra: Vec<Extra>,
    resolver: MsgResolver,
    last_discovery: Option<Instant>,
    /// Samples of the extra topics that could not be taken (an encapsulation other than
    /// plain CDR): dropped, the recorder goes on.
    extra_bad: super::Undecodable,
}

impl Recorder {
    /// Creates the bag (refusing an existing non-empty directory) and the node, which
    /// records heapflow's topics.
    pub fn new(ctx: &Context, bag_dir: &Path) -> Result<Recorder> {
        Self::with_extra_topics(ctx, bag_dir, &[], MsgResolver::default())
    }

    /// As [`Recorder::new`], and also records `extra` topics of any type, their
    /// definitions found by `resolver`. A topic whose type is given is checked against
    /// the resolver at once, so a missing definition is an error before recording
    /// starts.
    pub fn with_extra_topics(
        ctx: &Context,
        bag_dir: &Path,
        extra: &[TopicRequest],
        resolver: MsgResolver,
    ) -> Result<Recorder> {
        let own = [
            topics::PROFILE,
            topics::VIBRATION,
            topics::CLOCK,
            topics::GRAINS,
            topics::PROFILE_POINTS,
            topics::FLOW,
            topics::NDT_FIT,
            topics::VELOCITY_PROFILE,
            topics::SHEAR_BAND,
        ];
        for (i, e) in extra.iter().enumerate() {
            if own.contains(&e.topic.as_str()) {
                bail!(
                    "{} is recorded anyway; do not name it with --topic",
                    e.topic
                );
            }
            if extra[..i].iter().any(|o| o.topic == e.topic) {
                bail!("topic {} is named twice", e.topic);
            }
            if let Some(t) = &e.type_name {
                resolver.full_definition(t)?;
            }
        }
        let bag = BagWriter::create(bag_dir)?;
        let mut node = ctx
            .new_node(
                NodeName::new("/", NODE_NAME).map_err(|e| anyhow::anyhow!("{e:?}"))?,
                NodeOptions::new().enable_rosout(true),
            )
            .context("creating node heapflow_recorder")?;
        let profile = channel(&mut node, topics::PROFILE)?;
        let vibration = channel(&mut node, topics::VIBRATION)?;
        let clock = channel(&mut node, topics::CLOCK)?;
        let grains = channel(&mut node, topics::GRAINS)?;
        let points = channel(&mut node, topics::PROFILE_POINTS)?;
        let flow = channel(&mut node, topics::FLOW)?;
        let ndt_fit = channel(&mut node, topics::NDT_FIT)?;
        let velocity_profile = channel(&mut node, topics::VELOCITY_PROFILE)?;
        let shear_band = channel(&mut node, topics::SHEAR_BAND)?;
        let spinner = Some(spawn_spinner(&mut node)?);
        let mut rec = Recorder {
            node,
            spinner,
            bag,
            profile,
            vibration,
            clock,
            grains,
            points,
            flow,
            ndt_fit,
            velocity_profile,
            shear_band,
            ctx: ctx.clone(),
            extra: extra.iter().cloned().map(Extra::Waiting).collect(),
            resolver,
            last_discovery: None,
            extra_bad: super::Undecodable::default(),
        };
        rec.discover()?;
        Ok(rec)
    }

    /// Writes every message waiting; returns how many.
    pub fn poll(&mut self) -> Result<u64> {
        if self
            .last_discovery
            .is_none_or(|t| t.elapsed() > Duration::from_millis(100))
        {
            self.discover()?;
        }
        let (b, node) = (&mut self.bag, &self.node);
        let mut n = self.profile.drain(b, node, |m| ns(&m.header.stamp))?
            + self.vibration.drain(b, node, |m| ns(&m.header.stamp))?
            + self.clock.drain(b, node, |m| ns(&m.clock))?
            + self.grains.drain(b, node, |m| ns(&m.header.stamp))?
            + self.points.drain(b, node, |m| ns(&m.header.stamp))?
            + self.flow.drain(b, node, |m| ns(&m.header.stamp))?
            + self.ndt_fit.drain(b, node, |m| ns(&m.header.stamp))?
            + self
                .velocity_profile
                .drain(b, node, |m| ns(&m.header.stamp))?
            + self.shear_band.drain(b, node, |m| ns(&m.header.stamp))?;
        // Raw messages have no stamp we can read. As `ros2 bag record --use-sim-time`
        // does, they are logged at the latest /clock when there is one, so they line up
        // with the simulation's topics; else at their source (wall-clock) timestamp.
        let sim_clock = (self.clock.count > 0).then_some(self.clock.last_ns);
        for e in &mut self.extra {
            if let Extra::Recording {
                topic,
                ros_type,
                reader,
                handle,
                count,
                last_ns,
            } = e
            {
                loop {
                    let s = match reader.take_next_sample() {
                        Ok(Some(s)) => s,
                        Ok(None) => break,
                        // Raw bytes always "decode"; an encapsulation that is not
                        // plain CDR (XCDR2, say) does not.
                        Err(rustdds::dds::ReadError::Deserialization { reason }) => {
                            super::dropped(
                                &mut self.extra_bad,
                                topic,
                                ros_type,
                                &reason,
                                (node, NODE_NAME),
                            );
                            continue;
                        }
                        Err(err) => return Err(anyhow::anyhow!("reading {topic}: {err:?}")),
                    };
                    let t = sim_clock
                        .or_else(|| s.sample_info().source_timestamp().map(rtps_ns))
                        .unwrap_or_else(wall_ns)
                        .max(*last_ns);
                    b.write_raw(handle, t, &s.value().bytes)?;
                    *last_ns = t;
                    *count += 1;
                    n += 1;
                }
            }
        }
        Ok(n)
    }

    /// Starts recording the extra topics whose publishers discovery has found.
    fn discover(&mut self) -> Result<()> {
        self.last_discovery = Some(Instant::now());
        if !self.extra.iter().any(|e| matches!(e, Extra::Waiting(_))) {
            return Ok(());
        }
        let dp = self.ctx.domain_participant();
        let writers = dp.discovered_writers();
        for e in &mut self.extra {
            let Extra::Waiting(req) = e else { continue };
            let dds_topic = format!("rt{}", req.topic);
            let found: Vec<_> = writers
                .iter()
                .map(|w| &w.publication_topic_data)
                .filter(|p| p.topic_name == dds_topic)
                .collect();
            let Some(first) = found.first() else {
                continue;
            };
            let ros_type = ros_type_from_dds(&first.type_name).with_context(|| {
                format!(
                    "{} is published with DDS type {:?}, which is not a ROS 2 message type",
                    req.topic, first.type_name
                )
            })?;
            if let Some(t) = &req.type_name
                && *t != ros_type
            {
                bail!(
                    "{} is published as {ros_type}, not {t} as asked on the command line",
                    req.topic
                );
            }
            let definition = self.resolver.full_definition(&ros_type)?;
            // A reliable reader would not match a best-effort publisher.
            let best_effort = found
                .iter()
                .any(|p| matches!(p.reliability, Some(Reliability::BestEffort)));
            let transient = found
                .iter()
                .all(|p| matches!(p.durability, Some(Durability::TransientLocal)));
            let reliability = if best_effort {
                Reliability::BestEffort
            } else {
                Reliability::Reliable {
                    max_blocking_time: rustdds::Duration::from_millis(100),
                }
            };
            let qos = QosPolicyBuilder::new()
                .reliability(reliability)
                .durability(if transient {
                    Durability::TransientLocal
                } else {
                    Durability::Volatile
                })
                .history(History::KeepLast {
                    depth: READER_DEPTH as i32,
                })
                .build();
            let topic = dp
                .create_topic(
                    dds_topic.clone(),
                    dds_type_from_ros(&ros_type)?,
                    &qos,
                    TopicKind::NoKey,
                )
                .with_context(|| format!("creating topic {}", req.topic))?;
            let reader = dp
                .create_subscriber(&qos)?
                .create_datareader_no_key::<RawCdr, RawAdapter>(&topic, Some(qos.clone()))
                .with_context(|| format!("subscribing to {}", req.topic))?;
            let offered = bag::Qos {
                reliability: if best_effort {
                    bag::Reliability::BestEffort
                } else {
                    bag::Reliability::Reliable
                },
                durability: if transient {
                    bag::Durability::TransientLocal
                } else {
                    bag::Durability::Volatile
                },
                // SEDP does not carry the publisher's history depth: ROS 2's default.
                history_depth: 10,
            };
            let handle = self
                .bag
                .add_topic_dynamic(&req.topic, &ros_type, &definition, offered)?;
            eprintln!("[heapflow_recorder] recording {} ({ros_type})", req.topic);
            *e = Extra::Recording {
                topic: req.topic.clone(),
                ros_type: ros_type.clone(),
                reader: Box::new(reader),
                handle,
                count: 0,
                last_ns: 0,
            };
        }
        Ok(())
    }

    /// Extra topics: (name, messages recorded, or None while no publisher is known).
    pub fn extra_topics(&self) -> Vec<(String, Option<u64>)> {
        self.extra
            .iter()
            .map(|e| match e {
                Extra::Waiting(r) => (r.topic.clone(), None),
                Extra::Recording { topic, count, .. } => (topic.clone(), Some(*count)),
            })
            .collect()
    }

    /// Messages recorded so far from the simulation's topics.
    pub fn received(&self) -> Published {
        Published {
            profile: self.profile.count,
            vibration: self.vibration.count,
            clock: self.clock.count,
            grains: self.grains.count,
            velocity_profile: self.velocity_profile.count,
            points: self.points.count,
        }
    }

    /// Samples dropped so far because they did not decode, over every topic recorded.
    pub fn undecodable(&self) -> u64 {
        self.profile.bad.count
            + self.vibration.bad.count
            + self.clock.bad.count
            + self.grains.bad.count
            + self.points.bad.count
            + self.flow.bad.count
            + self.ndt_fit.bad.count
            + self.velocity_profile.bad.count
            + self.shear_band.bad.count
            + self.extra_bad.count
    }

    /// The bag directory.
    pub fn bag_dir(&self) -> &Path {
        self.bag.dir()
    }

    /// Publishers matched on each of the analysis node's topics (`/flow`, `/ndt_fit`,
    /// `/shear_band`): the fewest.
    pub fn analysis_publishers(&self) -> usize {
        self.flow
            .sub
            .get_publisher_count(&self.node)
            .min(self.ndt_fit.sub.get_publisher_count(&self.node))
            .min(self.shear_band.sub.get_publisher_count(&self.node))
    }

    /// `/ndt_fit` messages recorded so far.
    pub fn received_ndt_fit(&self) -> u64 {
        self.ndt_fit.count
    }

    /// `/flow` messages recorded so far.
    pub fn received_flow(&self) -> u64 {
        self.flow.count
    }

    /// `/shear_band` messages recorded so far.
    pub fn received_shear_band(&self) -> u64 {
        self.shear_band.count
    }

    /// Finalizes the bag and leaves the graph.
    pub fn finish(mut self) -> Result<BagSummary> {
        self.node.stop_spinner();
        if let Some(h) = self.spinner.take() {
            let _ = h.join();
        }
        Ok(self.bag.finish()?)
    }
}
