//! The metadata model of a rosbag2 bag: the QoS profiles a topic was offered with
//! ([`Qos`], rendered once for both the MCAP channel metadata and metadata.yaml), and
//! metadata.yaml field for field as rosbag2 (Jazzy) writes it, with its atomic write.

use super::{BagError, METADATA_FILE, io_err};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// DDS reliability of a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reliability {
    Reliable,
    BestEffort,
}

/// DDS durability of a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Durability {
    Volatile,
    TransientLocal,
}

/// The QoS a topic was offered with, as far as heapflow sets it: keep-last history of
/// `history_depth`, and everything else (deadline, lifespan, liveliness) at the ROS 2
/// defaults.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    pub reliability: Reliability,
    pub durability: Durability,
    /// [messages] keep-last history depth.
    pub history_depth: u32,
}

/// RMW_DURATION_INFINITE, as rosbag2 writes an unset deadline/lifespan/lease.
const INFINITE: RmwTime = RmwTime {
    sec: 9_223_372_036,
    nsec: 854_775_807,
};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct RmwTime {
    sec: u64,
    nsec: u64,
}

/// One offered QoS profile in rosbag2's version 9 YAML form (policy names as strings).
#[derive(Debug, Clone, PartialEq, Serialize)]
struct QosProfileYaml {
    history: &'static str,
    depth: u32,
    reliability: &'static str,
    durability: &'static str,
    deadline: RmwTime,
    lifespan: RmwTime,
    liveliness: &'static str,
    liveliness_lease_duration: RmwTime,
    avoid_ros_namespace_conventions: bool,
}

impl Qos {
    /// Reliable, volatile, keep last `depth`: heapflow's default for data topics.
    pub const fn reliable_volatile(depth: u32) -> Qos {
        Qos {
            reliability: Reliability::Reliable,
            durability: Durability::Volatile,
            history_depth: depth,
        }
    }

    /// Best effort, volatile, keep last `depth`: the ROS 2 sensor-data profile.
    pub const fn best_effort_volatile(depth: u32) -> Qos {
        Qos {
            reliability: Reliability::BestEffort,
            durability: Durability::Volatile,
            history_depth: depth,
        }
    }

    /// Reliable, transient local ("latched"), keep last `depth`.
    pub const fn reliable_transient_local(depth: u32) -> Qos {
        Qos {
            reliability: Reliability::Reliable,
            durability: Durability::TransientLocal,
            history_depth: depth,
        }
    }

    /// The offered-profiles list (one profile) as a YAML value: the single source of
    /// both the channel metadata string and the metadata.yaml entry.
    pub(super) fn profiles_value(&self) -> serde_yaml_ng::Value {
        let profile = QosProfileYaml {
            history: "keep_last",
            depth: self.history_depth,
            reliability: match self.reliability {
                Reliability::Reliable => "reliable",
                Reliability::BestEffort => "best_effort",
            },
            durability: match self.durability {
                Durability::Volatile => "volatile",
                Durability::TransientLocal => "transient_local",
            },
            deadline: INFINITE,
            lifespan: INFINITE,
            liveliness: "automatic",
            liveliness_lease_duration: INFINITE,
            avoid_ros_namespace_conventions: false,
        };
        serde_yaml_ng::to_value([profile]).expect("a QoS profile is plain YAML data")
    }

    /// `offered_qos_profiles` as the YAML text rosbag2 puts into MCAP channel metadata.
    pub fn to_yaml(&self) -> String {
        serde_yaml_ng::to_string(&self.profiles_value()).expect("a QoS profile is plain YAML data")
    }

    /// Parses one profile of an `offered_qos_profiles` list, in the version 9 form
    /// (policy names) or the older one (rmw enum numbers). None for profiles heapflow's
    /// [`Qos`] cannot express (keep-all or unknown history, system-default policies).
    fn from_profile(p: &serde_yaml_ng::Value) -> Option<Qos> {
        let policy = |key: &str, names: [&str; 2], numbers: [u64; 2]| -> Option<usize> {
            match p.get(key)? {
                serde_yaml_ng::Value::String(s) => names.iter().position(|n| n == s),
                v => numbers.iter().position(|n| Some(*n) == v.as_u64()),
            }
        };
        policy("history", ["keep_last", "keep_last"], [1, 1])?;
        let reliability = match policy("reliability", ["reliable", "best_effort"], [1, 2])? {
            0 => Reliability::Reliable,
            _ => Reliability::BestEffort,
        };
        let durability = match policy("durability", ["volatile", "transient_local"], [2, 1])? {
            0 => Durability::Volatile,
            _ => Durability::TransientLocal,
        };
        let history_depth = u32::try_from(p.get("depth")?.as_u64()?).ok()?;
        Some(Qos {
            reliability,
            durability,
            history_depth,
        })
    }

    /// All expressible profiles of an `offered_qos_profiles` YAML text or list.
    pub(super) fn parse_profiles(v: &serde_yaml_ng::Value) -> Vec<Qos> {
        let parsed;
        let list = match v {
            serde_yaml_ng::Value::String(s) => {
                parsed = serde_yaml_ng::from_str::<serde_yaml_ng::Value>(s).unwrap_or_default();
                &parsed
            }
            v => v,
        };
        list.as_sequence()
            .map(|s| s.iter().filter_map(Qos::from_profile).collect())
            .unwrap_or_default()
    }
}

// metadata.yaml, field for field as rosbag2 (Jazzy) encodes BagMetadata.
#[derive(Debug, Serialize, Deserialize)]
pub(super) struct MetadataFile {
    pub(super) rosbag2_bagfile_information: BagInfo,
}

#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub(super) struct Nanoseconds {
    pub(super) nanoseconds: u64,
}

#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub(super) struct SinceEpoch {
    pub(super) nanoseconds_since_epoch: u64,
}

#[derive(Debug, Serialize, Deserialize)]
pub(super) struct BagInfo {
    pub(super) version: u32,
    pub(super) storage_identifier: String,
    pub(super) duration: Nanoseconds,
    pub(super) starting_time: SinceEpoch,
    pub(super) message_count: u64,
    pub(super) topics_with_message_count: Vec<TopicWithCount>,
    #[serde(default)]
    pub(super) compression_format: String,
    #[serde(default)]
    pub(super) compression_mode: String,
    pub(super) relative_file_paths: Vec<String>,
    #[serde(default)]
    pub(super) files: Vec<FileInfo>,
    // rosbag2 writes `~` when empty.
    #[serde(default)]
    pub(super) custom_data: Option<BTreeMap<String, String>>,
    #[serde(default)]
    pub(super) ros_distro: String,
}

#[derive(Debug, Serialize, Deserialize)]
pub(super) struct TopicWithCount {
    pub(super) topic_metadata: TopicMetadata,
    pub(super) message_count: u64,
}

#[derive(Debug, Serialize, Deserialize)]
pub(super) struct TopicMetadata {
    pub(super) name: String,
    #[serde(rename = "type")]
    pub(super) type_name: String,
    pub(super) serialization_format: String,
    // A list in version 9, a YAML string before.
    #[serde(default)]
    pub(super) offered_qos_profiles: serde_yaml_ng::Value,
    /// RIHS01 hash of the type ([`crate::io::type_hash`]); empty in bags of older writers.
    #[serde(default)]
    pub(super) type_description_hash: String,
}

#[derive(Debug, Serialize, Deserialize)]
pub(super) struct FileInfo {
    pub(super) path: String,
    pub(super) starting_time: SinceEpoch,
    pub(super) duration: Nanoseconds,
    pub(super) message_count: u64,
}

/// Writes metadata.yaml into `dir` beside and renames it over, so a reader never sees
/// half a file.
pub(super) fn write_metadata_yaml(dir: &Path, info: BagInfo) -> Result<(), BagError> {
    let yaml = serde_yaml_ng::to_string(&MetadataFile {
        rosbag2_bagfile_information: info,
    })
    .expect("bag metadata is plain YAML data");
    let target = dir.join(METADATA_FILE);
    // The bag's own file: a resumed or repaired bag replaces it.
    crate::io::atomic::write_file(&target, yaml.as_bytes(), crate::io::atomic::Replace::Allow)
        .map_err(io_err(&target))
}
