//! The ROS 2 face of heapflow, in pure Rust (ros2-client over RustDDS): the simulation
//! node that publishes the simulated instruments on the DDS graph, the recorder node
//! that writes what it receives into a rosbag2 bag, and the Foxglove live view of the
//! graph ([`foxglove`]). Thin adapters: the physics is in [`crate::tier::dem`], the bag
//! format in [`crate::io::bag`].

pub mod analysis_node;
pub mod context;
pub mod foreign;
pub mod foxglove;
pub mod launch_file;
pub mod param_client;
pub(crate) mod param_services;
pub mod player;
pub mod recorder;
pub mod sim_node;

use crate::io::bag::{self, Qos};
use crate::io::msgs::RosMessage;
use crate::io::topics::TOPIC_QOS;
use anyhow::Context as _;
use ros2_client::qos::{Durability, History, Reliability, WhenFull};
use ros2_client::{MessageTypeName, Name, Node, Publisher, QosProfile, Subscription};
use std::time::Duration;

/// The QoS every heapflow topic is published with: [`crate::io::topics::TOPIC_QOS`]
/// (the one definition, also written into bags) in ros2-client's terms. A full
/// reliable writer waits up to 200 ms for its readers.
pub fn topic_qos() -> QosProfile {
    dds_qos(&TOPIC_QOS)
}

/// A bag-form QoS as ros2-client's profile.
pub fn dds_qos(q: &Qos) -> QosProfile {
    QosProfile {
        reliability: match q.reliability {
            bag::Reliability::Reliable => Reliability::Reliable {
                when_full: WhenFull::Wait(Duration::from_millis(200)),
            },
            bag::Reliability::BestEffort => Reliability::BestEffort,
        },
        durability: match q.durability {
            bag::Durability::Volatile => Durability::Volatile,
            bag::Durability::TransientLocal => Durability::TransientLocal,
        },
        history: History::KeepLast {
            depth: q.history_depth as usize,
        },
        ..QosProfile::publisher_default()
    }
}

/// Reader history of heapflow's own subscribers: deep, so a simulation running faster
/// than real time waits in the reader instead of being overwritten before it is taken.
/// RustDDS keeps a topic's latest samples in its cache even once taken, by this count
/// and, in heapflow's vendored copy, by at most 64 MiB of payload a topic
/// (`MAX_CACHED_BYTES_PER_TOPIC`, vendor/rustdds/HEAPFLOW_PATCH.md): 10 000 scans of
/// 800 px (32 MB), but 3700 velocity profiles of 18 kB and 8 scans of 1e6 px.
pub const READER_DEPTH: usize = 10_000;

/// The topic `name` (e.g. `/profile`) carrying `T`, with heapflow's QoS; the ROS type
/// name comes from the message's own [`RosMessage::TYPE_NAME`], and its endpoints announce
/// the type's RIHS01 hash ([`crate::io::type_hash`]) as rmw_fastrtps_cpp does.
fn topic<T: RosMessage>(node: &mut Node, name: &str) -> anyhow::Result<rustdds::Topic> {
    let (pkg, ty) = T::TYPE_NAME
        .split_once("/msg/")
        .with_context(|| format!("type name {}", T::TYPE_NAME))?;
    // `parse`: names with a namespace (`/profile/points`) too.
    let n = Name::parse(name).map_err(|e| anyhow::anyhow!("topic {name}: {e:?}"))?;
    let type_name = MessageTypeName::new(pkg, ty).with_type_hash(&crate::io::type_hash::of::<T>());
    node.create_topic(&n, type_name, &topic_qos())
        .with_context(|| format!("creating topic {name}"))
}

/// A publisher of `T` on `name`, with heapflow's QoS.
pub fn publisher<T: RosMessage>(node: &mut Node, name: &str) -> anyhow::Result<Publisher<T>> {
    let t = topic::<T>(node, name)?;
    node.create_publisher::<T>(&t, None)
        .with_context(|| format!("creating publisher {name}"))
}

/// A subscription to `T` on `name`, with heapflow's QoS and a [`READER_DEPTH`] history.
/// RustDDS keeps that many of the topic's latest samples in its cache even once they
/// are taken, and at most 64 MiB of them: the memory the reader holds.
pub fn subscription<T: RosMessage + 'static>(
    node: &mut Node,
    name: &str,
) -> anyhow::Result<Subscription<T>> {
    let t = topic::<T>(node, name)?;
    let qos = QosProfile {
        history: History::KeepLast {
            depth: READER_DEPTH,
        },
        ..topic_qos()
    };
    node.create_subscription::<T>(&t, Some(qos))
        .with_context(|| format!("subscribing to {name}"))
}

/// Logs `msg` to `/rosout` as node `name` (the line is attributed to the caller's
/// file), and to stderr unless `quiet`.
#[track_caller]
pub fn log(node: &Node, name: &str, level: ros2_client::ros2::LogLevel, quiet: bool, msg: &str) {
    let at = std::panic::Location::caller();
    ros2_client::rosout::RosoutRaw::rosout_raw(
        node,
        ros2_client::builtin_interfaces::Time::now(),
        level,
        name,
        msg,
        at.file(),
        name,
        at.line(),
    );
    if !quiet {
        eprintln!("[{name}] {msg}");
    }
}

/// The longest a node leaving the graph waits for its reliable readers to acknowledge
/// what it published: a bound for a reader that stopped answering, not a pause (readers
/// that keep up acknowledge within milliseconds).
pub const ACK_TIMEOUT: Duration = Duration::from_secs(10);

/// A publisher of any message type, as the nodes that hold several see it.
pub trait AnyPublisher {
    /// Whether every matched reliable reader acknowledged all published, within `max_wait`.
    fn acked_within(&self, max_wait: Duration) -> bool;
    /// Readers matched now (`node`: the node that made the publisher).
    fn subscriptions(&self, node: &Node) -> usize;
}

impl<T: serde::Serialize> AnyPublisher for Publisher<T> {
    fn acked_within(&self, max_wait: Duration) -> bool {
        self.wait_for_acknowledgments(max_wait).unwrap_or(false)
    }
    fn subscriptions(&self, node: &Node) -> usize {
        self.get_subscription_count(node)
    }
}

/// Waits until the reliable readers of every publisher in `pubs` (topic name, publisher)
/// have acknowledged everything published on it, [`ACK_TIMEOUT`] at most in all, so that
/// a node that leaves the graph does not take its last messages with it. Returns the
/// warning to log when some did not, naming their topics.
pub fn await_acks(pubs: &[(&str, &dyn AnyPublisher)]) -> Option<String> {
    let deadline = std::time::Instant::now() + ACK_TIMEOUT;
    let unacked: Vec<&str> = pubs
        .iter()
        .filter(|(_, p)| {
            !p.acked_within(deadline.saturating_duration_since(std::time::Instant::now()))
        })
        .map(|(name, _)| *name)
        .collect();
    (!unacked.is_empty()).then(|| {
        format!(
            "readers of {} did not acknowledge the last messages within {} s; they may not \
             have received them",
            unacked.join(", "),
            ACK_TIMEOUT.as_secs()
        )
    })
}

/// Samples that could not be decoded, on the readers of one node. Any participant on the
/// domain can publish bytes under a topic's type name; such a sample is counted, logged
/// (the first of a burst: again after a second without one, or on another topic) and
/// dropped, and the node goes on.
#[derive(Debug, Default)]
pub struct Undecodable {
    /// Samples dropped so far.
    pub count: u64,
    /// The topic of the latest one, and when it came.
    last: Option<(String, std::time::Instant)>,
}

impl Undecodable {
    /// Counts one; returns the line to log when it starts a burst.
    fn note(&mut self, topic: &str, type_name: &str, reason: &str) -> Option<String> {
        self.count += 1;
        let new_burst = self
            .last
            .as_ref()
            .is_none_or(|(t, at)| t != topic || at.elapsed() > Duration::from_secs(1));
        self.last = Some((topic.to_string(), std::time::Instant::now()));
        new_burst.then(|| {
            format!(
                "{topic}: dropped a sample that does not decode as {type_name} ({reason}); \
                 {} so far",
                self.count
            )
        })
    }
}

/// A queue of at most `cap` items and `max_bytes` bytes (as `size` counts an item) that
/// drops its oldest to take a new one when full: what a node holds for later is bounded
/// whatever its inputs do. The drops are counted, and the first of each burst (again
/// after a second without one) is reported for the caller to log.
pub struct BoundedQueue<T> {
    items: std::collections::VecDeque<T>,
    bytes: usize,
    cap: usize,
    max_bytes: usize,
    size: fn(&T) -> usize,
    /// Items dropped so far.
    pub dropped: u64,
    last_drop: Option<std::time::Instant>,
}

impl<T> BoundedQueue<T> {
    /// An empty queue of at most `cap` items and `max_bytes` bytes.
    pub fn new(cap: usize, max_bytes: usize, size: fn(&T) -> usize) -> Self {
        BoundedQueue {
            items: std::collections::VecDeque::new(),
            bytes: 0,
            cap: cap.max(1),
            max_bytes,
            size,
            dropped: 0,
            last_drop: None,
        }
    }

    /// Appends `item`, dropping the oldest while a limit is passed (the new item is
    /// kept even if it alone is larger than `max_bytes`). Returns a line to log when
    /// this drop starts a burst.
    pub fn push(&mut self, item: T) -> Option<String> {
        self.bytes += (self.size)(&item);
        self.items.push_back(item);
        let mut now = 0;
        while self.items.len() > 1 && (self.items.len() > self.cap || self.bytes > self.max_bytes) {
            self.pop_front();
            now += 1;
        }
        if now == 0 {
            return None;
        }
        self.dropped += now;
        let burst = self
            .last_drop
            .is_none_or(|at| at.elapsed() > Duration::from_secs(1));
        self.last_drop = Some(std::time::Instant::now());
        burst.then(|| {
            format!(
                "dropped the oldest (the queue holds at most {} messages and {} MiB); {} \
                 dropped so far",
                self.cap,
                self.max_bytes >> 20,
                self.dropped
            )
        })
    }

    /// Removes and returns the oldest item.
    pub fn pop_front(&mut self) -> Option<T> {
        let item = self.items.pop_front()?;
        self.bytes -= (self.size)(&item);
        Some(item)
    }

    /// The oldest item.
    pub fn front(&self) -> Option<&T> {
        self.items.front()
    }

    /// The items, oldest first.
    pub fn iter(&self) -> impl DoubleEndedIterator<Item = &T> {
        self.items.iter()
    }

    /// Items held.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether it holds nothing.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }
}

/// The next sample of `sub` (topic `topic`) that decodes, passing over those that do
/// not: each is counted in `bad`, and the first of each burst is logged as a warning of
/// node `name` (`node`, see [`log`]). Other read errors are returned.
pub fn take_decodable<T: RosMessage + serde::de::DeserializeOwned + 'static>(
    sub: &Subscription<T>,
    topic: &str,
    bad: &mut Undecodable,
    (node, name): (&Node, &str),
) -> anyhow::Result<Option<T>> {
    loop {
        match sub.take() {
            Ok(s) => return Ok(s.map(|(m, _)| m)),
            Err(ros2_client::error::ReadError::Deserialization { reason }) => {
                dropped(bad, topic, T::TYPE_NAME, &reason, (node, name));
            }
            Err(e) => return Err(anyhow::anyhow!("reading {topic}: {e}")),
        }
    }
}

/// Counts one sample of `topic` that did not decode as `type_name` (`reason`: the
/// reader's error, which names the writer's GUID) in `bad`, and logs it as a warning of
/// node `name` when it starts a burst.
fn dropped(bad: &mut Undecodable, topic: &str, type_name: &str, reason: &str, at: (&Node, &str)) {
    if let Some(line) = bad.note(topic, type_name, reason) {
        log(at.0, at.1, ros2_client::ros2::LogLevel::Warn, false, &line);
    }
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

#[cfg(test)]
mod tests {
    use super::BoundedQueue;

    #[test]
    fn a_bounded_queue_drops_its_oldest_and_reports_a_burst_once() {
        let mut q: BoundedQueue<Vec<u8>> = BoundedQueue::new(3, 10, |v| v.len());
        for k in 0..3u8 {
            assert!(q.push(vec![k; 2]).is_none());
        }
        let line = q.push(vec![3; 2]).expect("the first drop is reported");
        assert!(line.contains("1 dropped so far"), "{line}");
        assert_eq!(q.front(), Some(&vec![1; 2]));
        // By bytes: 6 held and 7 more pass 10; two go.
        assert!(q.push(vec![4; 7]).is_none(), "the same burst");
        assert_eq!(q.len(), 2);
        assert_eq!(q.dropped, 3);
        assert_eq!(q.iter().map(|v| v[0]).collect::<Vec<_>>(), vec![3, 4]);
        // One larger than the byte limit is kept, alone.
        q.push(vec![5; 20]);
        assert_eq!(q.len(), 1);
        assert_eq!(q.pop_front(), Some(vec![5; 20]));
        assert!(q.is_empty());
    }
}
