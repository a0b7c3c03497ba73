//! The ROS 2 face of heapflow, in pure Rust (ros2-client over RustDDS): the simulation
//! node that publishes the simulated instruments on the DDS graph, and the recorder node
//! that writes what it receives into a rosbag2 bag. Thin adapters: the physics is in
//! [`crate::sim`], the bag format in [`crate::bag`].

pub mod analysis_node;
pub mod context;
pub mod cyclone_params;
pub mod launch;
pub mod param_client;
pub mod player;
pub mod recorder;
pub mod sim_node;

use crate::bag::Qos;
use ros2_client::QosProfile;
use ros2_client::qos::{Durability, History, Reliability, WhenFull};
use std::time::Duration;

/// The QoS every heapflow topic is published with, in ros2-client's terms: reliable,
/// volatile, keep-last 10 (what `ros2 topic echo` and `ros2 bag record` match with
/// their defaults). The same profile is written into bags as [`crate::run::TOPIC_QOS`].
pub fn topic_qos() -> QosProfile {
    QosProfile {
        reliability: Reliability::Reliable {
            when_full: WhenFull::Wait(Duration::from_millis(200)),
        },
        durability: Durability::Volatile,
        history: History::KeepLast { depth: 10 },
        ..QosProfile::publisher_default()
    }
}

/// The bag-side description of [`topic_qos`].
pub fn topic_qos_for_bag() -> Qos {
    crate::run::TOPIC_QOS
}

/// Runs a node's spinner (parameter services, graph information, rosout) on its own
/// thread until [`ros2_client::Node::stop_spinner`] is called.
pub fn spawn_spinner(node: &mut ros2_client::Node) -> anyhow::Result<std::thread::JoinHandle<()>> {
    let spinner = node.spinner()?;
    Ok(std::thread::Builder::new()
        .name("ros-spinner".into())
        .spawn(move || {
            if let Err(e) = futures::executor::block_on(spinner.spin()) {
                eprintln!("ROS spinner stopped with an error: {e:?}");
            }
        })?)
}
