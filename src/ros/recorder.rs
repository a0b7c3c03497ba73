//! The recorder node `heapflow_recorder`: subscribes to heapflow's topics on the DDS
//! graph and writes every message it receives into a rosbag2 bag of the same format as
//! `heapflow sim` writes (same readers open it), with the topics' QoS recorded in the
//! channel metadata and `metadata.yaml`. Messages are logged at their header stamp
//! (simulated time), so a recorded bag lines up with a directly written one.

use super::{spawn_spinner, subscription};
use crate::bag::{BagSummary, BagWriter, TopicHandle};
use crate::msgs::{
    Clock, FlowEstimate, PointCloud2, ProfileScan, RosMessage, ShearBand, VelocityProfile,
    VibrationState,
};
use crate::ros::sim_node::Published;
use crate::run::topics;
use anyhow::{Context as _, Result};
use ros2_client::{Context, Node, NodeName, NodeOptions, Subscription};
use std::path::Path;
use std::thread::JoinHandle;

/// The node's name on the graph.
pub const NODE_NAME: &str = "heapflow_recorder";

struct Channel<T: RosMessage> {
    topic: &'static str,
    sub: Subscription<T>,
    handle: Option<TopicHandle<T>>,
    count: u64,
}

fn channel<T: RosMessage + 'static>(node: &mut Node, topic: &'static str) -> Result<Channel<T>> {
    Ok(Channel {
        topic,
        sub: subscription::<T>(node, topic)?,
        handle: None,
        count: 0,
    })
}

impl<T: RosMessage + 'static> Channel<T> {
    /// Takes everything waiting and writes it; the bag topic is added on the first
    /// message, so topics nobody publishes do not appear in the bag.
    fn drain(&mut self, bag: &mut BagWriter, stamp: impl Fn(&T) -> u64) -> Result<u64> {
        let mut n = 0;
        while let Some((msg, _info)) = self
            .sub
            .take()
            .map_err(|e| anyhow::anyhow!("reading {}: {e:?}", self.topic))?
        {
            let h = match self.handle {
                Some(h) => h,
                None => {
                    let h = bag.add_topic::<T>(self.topic, crate::run::TOPIC_QOS)?;
                    self.handle = Some(h);
                    h
                }
            };
            bag.write(&h, stamp(&msg), &msg)?;
            n += 1;
        }
        self.count += n;
        Ok(n)
    }
}

fn ns(t: &crate::msgs::Time) -> u64 {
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
    flow: Channel<FlowEstimate>,
    velocity_profile: Channel<VelocityProfile>,
    shear_band: Channel<ShearBand>,
}

impl Recorder {
    /// Creates the bag (refusing an existing non-empty directory) and the node.
    pub fn new(ctx: &Context, bag_dir: &Path) -> Result<Recorder> {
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
        let flow = channel(&mut node, topics::FLOW)?;
        let velocity_profile = channel(&mut node, topics::VELOCITY_PROFILE)?;
        let shear_band = channel(&mut node, topics::SHEAR_BAND)?;
        let spinner = Some(spawn_spinner(&mut node)?);
        Ok(Recorder {
            node,
            spinner,
            bag,
            profile,
            vibration,
            clock,
            grains,
            flow,
            velocity_profile,
            shear_band,
        })
    }

    /// Writes every message waiting; returns how many.
    pub fn poll(&mut self) -> Result<u64> {
        let b = &mut self.bag;
        Ok(self.profile.drain(b, |m| ns(&m.header.stamp))?
            + self.vibration.drain(b, |m| ns(&m.header.stamp))?
            + self.clock.drain(b, |m| ns(&m.clock))?
            + self.grains.drain(b, |m| ns(&m.header.stamp))?
            + self.flow.drain(b, |m| ns(&m.header.stamp))?
            + self.velocity_profile.drain(b, |m| ns(&m.header.stamp))?
            + self.shear_band.drain(b, |m| ns(&m.header.stamp))?)
    }

    /// Messages recorded so far from the simulation's topics.
    pub fn received(&self) -> Published {
        Published {
            profile: self.profile.count,
            vibration: self.vibration.count,
            clock: self.clock.count,
            grains: self.grains.count,
            velocity_profile: self.velocity_profile.count,
        }
    }

    /// Publishers matched on `/flow`.
    pub fn flow_publishers(&self) -> usize {
        self.flow.sub.get_publisher_count(&self.node)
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
