//! rosbag2 bags in MCAP storage: [`BagWriter`] records heapflow's topics, [`BagReader`]
//! reads them (and other rosbag2 MCAP bags) back.
//!
//! A bag is a directory `<name>/` holding `metadata.yaml` and one `<name>_0.mcap`, laid
//! out as ROS 2 Jazzy's rosbag2 with its MCAP storage plugin writes them, so that
//! `ros2 bag`, Python `rosbags` and `mcap` + `mcap-ros2-support` read heapflow's bags
//! without the heapflow_msgs package installed:
//!
//! - MCAP profile `ros2`; per type one schema named `pkg/msg/Type`, encoding `ros2msg`,
//!   whose data is the full definition text ([`RosMessage::definition`]); per topic one
//!   channel, message encoding `cdr`, with channel metadata `offered_qos_profiles`.
//! - Messages are CDR payloads ([`crate::io::cdr`]); log time = publish time, in ns on the
//!   bag's clock (simulated time).
//! - Chunks of about 1 MiB, zstd compressed inside the MCAP. That is not rosbag2's
//!   file or message compression, so `compression_format` and `compression_mode` stay
//!   empty in metadata.yaml.
//! - metadata.yaml in rosbag2's version 9 format, written when the bag is finished.
//!
//! The QoS of a topic appears twice, in the channel metadata and in metadata.yaml;
//! `rosbags` silently yields no messages for a topic whose two copies do not parse
//! equal. Both are therefore rendered from one [`Qos`] value.

use crate::io::cdr;
use crate::io::cdr::CdrError;
use crate::io::msgs::RosMessage;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::fs::{self, File};
use std::io::{self, BufWriter, Write};
use std::marker::PhantomData;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// rosbag2's metadata format version written (Jazzy's; `rosbags` rejects 10).
pub const METADATA_VERSION: u32 = 9;
/// The file rosbag2 looks for in a bag directory.
pub const METADATA_FILE: &str = "metadata.yaml";
/// [bytes] uncompressed size at which a chunk is closed.
pub const CHUNK_SIZE: u64 = 1024 * 1024;
/// The ROS 2 distribution whose bag format is written.
pub const ROS_DISTRO: &str = "jazzy";

/// What went wrong with a bag, naming the file, topic or message concerned.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error(
        "bag directory {0} already exists and is not empty; refusing to write into it \
         (choose a new directory or remove the old bag)"
    )]
    DirNotEmpty(PathBuf),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("{path}: MCAP error: {source}")]
    Mcap {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },
    #[error("topic {0} was already added to this bag")]
    DuplicateTopic(String),
    #[error("topic name {0:?} is not a fully qualified ROS 2 name (it must start with '/')")]
    BadTopicName(String),
    #[error("this topic handle belongs to another bag writer")]
    ForeignHandle,
    #[error("the bag writer has already been finished")]
    Finished,
    #[error("encoding a {type_name} for {topic}: {source}")]
    Encode {
        topic: String,
        type_name: &'static str,
        #[source]
        source: CdrError,
    },
    #[error(
        "decoding message {index} of {topic} ({type_name}, log time {log_time_ns} ns): {source}"
    )]
    Decode {
        topic: String,
        type_name: String,
        index: usize,
        log_time_ns: u64,
        #[source]
        source: CdrError,
    },
    #[error(
        "{0} has no metadata.yaml, so it is not a complete rosbag2 bag (a writer that \
         was killed leaves none); open its .mcap file directly instead"
    )]
    MissingMetadata(PathBuf),
    #[error("{path}: invalid rosbag2 metadata: {detail}")]
    BadMetadata { path: PathBuf, detail: String },
    #[error("{0}: the bag lists no .mcap file")]
    NoMcap(PathBuf),
    #[error("{path}: storage is {storage:?}; only MCAP bags can be read")]
    NotMcap { path: PathBuf, storage: String },
    #[error("no topic {topic:?} in {bag}; it has: {available}")]
    UnknownTopic {
        topic: String,
        bag: PathBuf,
        available: String,
    },
    #[error("topic {topic} holds {actual}, not {requested}")]
    TypeMismatch {
        topic: String,
        actual: String,
        requested: &'static str,
    },
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> BagError + '_ {
    move |source| BagError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn mcap_err(path: &Path) -> impl FnOnce(mcap::McapError) -> BagError + '_ {
    move |source| BagError::Mcap {
        path: path.to_path_buf(),
        source,
    }
}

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
    fn profiles_value(&self) -> serde_yaml_ng::Value {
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
    fn parse_profiles(v: &serde_yaml_ng::Value) -> Vec<Qos> {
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
struct MetadataFile {
    rosbag2_bagfile_information: BagInfo,
}

#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
struct Nanoseconds {
    nanoseconds: u64,
}

#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
struct SinceEpoch {
    nanoseconds_since_epoch: u64,
}

#[derive(Debug, Serialize, Deserialize)]
struct BagInfo {
    version: u32,
    storage_identifier: String,
    duration: Nanoseconds,
    starting_time: SinceEpoch,
    message_count: u64,
    topics_with_message_count: Vec<TopicWithCount>,
    #[serde(default)]
    compression_format: String,
    #[serde(default)]
    compression_mode: String,
    relative_file_paths: Vec<String>,
    #[serde(default)]
    files: Vec<FileInfo>,
    // rosbag2 writes `~` when empty.
    #[serde(default)]
    custom_data: Option<BTreeMap<String, String>>,
    #[serde(default)]
    ros_distro: String,
}

#[derive(Debug, Serialize, Deserialize)]
struct TopicWithCount {
    topic_metadata: TopicMetadata,
    message_count: u64,
}

#[derive(Debug, Serialize, Deserialize)]
struct TopicMetadata {
    name: String,
    #[serde(rename = "type")]
    type_name: String,
    serialization_format: String,
    // A list in version 9, a YAML string before.
    #[serde(default)]
    offered_qos_profiles: serde_yaml_ng::Value,
    #[serde(default)]
    type_description_hash: String,
}

#[derive(Debug, Serialize, Deserialize)]
struct FileInfo {
    path: String,
    starting_time: SinceEpoch,
    duration: Nanoseconds,
    message_count: u64,
}

/// The type parameter of a [`TopicHandle`] for a topic whose type is known only at run
/// time ([`BagWriter::add_topic_dynamic`]).
#[derive(Debug, Clone, Copy)]
pub enum Untyped {}

/// A topic added to a [`BagWriter`], typed so that only `T` can be written to it.
#[derive(Debug)]
pub struct TopicHandle<T> {
    writer_id: u64,
    index: usize,
    _type: PhantomData<fn(&T)>,
}

impl<T> Clone for TopicHandle<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for TopicHandle<T> {}

#[derive(Debug)]
struct WriterTopic {
    name: String,
    type_name: String,
    qos: Qos,
    channel_id: u16,
    count: u64,
}

/// A finished bag, as written into its metadata.yaml.
#[derive(Debug, Clone, PartialEq)]
pub struct BagSummary {
    /// The bag directory.
    pub dir: PathBuf,
    /// Its single MCAP file.
    pub mcap_path: PathBuf,
    /// [1] messages over all topics.
    pub message_count: u64,
    /// [ns] earliest log time (0 for an empty bag).
    pub starting_time_ns: u64,
    /// [ns] latest minus earliest log time.
    pub duration_ns: u64,
    /// Topics in the order they were added.
    pub topics: Vec<TopicSummary>,
}

/// One topic of a [`BagSummary`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicSummary {
    pub name: String,
    pub type_name: String,
    pub message_count: u64,
}

static NEXT_WRITER_ID: AtomicU64 = AtomicU64::new(1);

/// Writes one rosbag2 bag directory. Call [`BagWriter::finish`]; if the writer is
/// dropped instead (an error path, a panic unwinding), `Drop` finishes the bag so it
/// stays readable, and prints any error to stderr.
pub struct BagWriter {
    id: u64,
    dir: PathBuf,
    mcap_name: String,
    mcap_path: PathBuf,
    mcap: Option<mcap::Writer<BufWriter<File>>>,
    schemas: HashMap<String, u16>,
    topics: Vec<WriterTopic>,
    /// (earliest, latest) log time written.
    bounds: Option<(u64, u64)>,
    message_count: u64,
    /// Reused for every message's CDR payload.
    buf: Vec<u8>,
    /// Entries for metadata.yaml's `custom_data`, besides `heapflow_version`.
    custom_data: BTreeMap<String, String>,
}

impl std::fmt::Debug for BagWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BagWriter")
            .field("dir", &self.dir)
            .field("topics", &self.topics)
            .field("message_count", &self.message_count)
            .field("finished", &self.mcap.is_none())
            .finish_non_exhaustive()
    }
}

impl BagWriter {
    /// Starts a bag in `dir`, which must not exist or be empty: an old bag is never
    /// overwritten. The MCAP file is `<dir name>_0.mcap`, as rosbag2 names it.
    pub fn create(dir: &Path) -> Result<BagWriter, BagError> {
        match fs::read_dir(dir) {
            Ok(mut entries) => {
                if entries.next().is_some() {
                    return Err(BagError::DirNotEmpty(dir.to_path_buf()));
                }
            }
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                fs::create_dir_all(dir).map_err(io_err(dir))?
            }
            Err(e) => return Err(io_err(dir)(e)),
        }
        // "." or "a/.." have no file name of their own; the resolved path has.
        let name = match dir.file_name() {
            Some(n) => n.to_os_string(),
            None => fs::canonicalize(dir)
                .map_err(io_err(dir))?
                .file_name()
                .map(|n| n.to_os_string())
                .unwrap_or_else(|| "bag".into()),
        };
        let mcap_name = format!("{}_0.mcap", name.to_string_lossy());
        let mcap_path = dir.join(&mcap_name);
        let file = File::create_new(&mcap_path).map_err(io_err(&mcap_path))?;
        let options = mcap::WriteOptions::new()
            .profile("ros2")
            .library(format!("heapflow {}", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            // The simulation keeps every core busy; one thread compresses ~300 MB/s,
            // far more than a bag's data rate.
            .compression_threads(0)
            .chunk_size(Some(CHUNK_SIZE));
        let mcap = options
            .create(BufWriter::new(file))
            .map_err(mcap_err(&mcap_path))?;
        Ok(BagWriter {
            id: NEXT_WRITER_ID.fetch_add(1, Ordering::Relaxed),
            dir: dir.to_path_buf(),
            mcap_name,
            mcap_path,
            mcap: Some(mcap),
            schemas: HashMap::new(),
            topics: Vec::new(),
            bounds: None,
            message_count: 0,
            buf: Vec::with_capacity(4096),
            custom_data: BTreeMap::new(),
        })
    }

    /// The bag directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Sets an entry of the bag's `custom_data` (metadata.yaml and the MCAP's rosbag2
    /// metadata record), e.g. the scene that made the bag, so that readers can know
    /// what no topic says. Set before [`BagWriter::finish`]; a later value for the same
    /// key replaces the earlier one. `heapflow_version` is always written.
    pub fn set_custom_data(&mut self, key: &str, value: &str) {
        self.custom_data.insert(key.to_string(), value.to_string());
    }

    /// Adds topic `topic` (e.g. `/profile`) carrying `T`, offered with `qos`.
    pub fn add_topic<T: RosMessage>(
        &mut self,
        topic: &str,
        qos: Qos,
    ) -> Result<TopicHandle<T>, BagError> {
        self.add_topic_with(topic, T::TYPE_NAME, &T::definition(), qos)
    }

    /// Adds a topic of a type heapflow does not know at compile time (a foreign topic
    /// the recorder was asked for): `type_name` is `pkg/msg/Type`, `definition` its full
    /// `ros2msg` text (the type's own fields, then each nested type after a delimiter).
    /// Only [`BagWriter::write_raw`] can write to it.
    pub fn add_topic_dynamic(
        &mut self,
        topic: &str,
        type_name: &str,
        definition: &str,
        qos: Qos,
    ) -> Result<TopicHandle<Untyped>, BagError> {
        self.add_topic_with(topic, type_name, definition, qos)
    }

    fn add_topic_with<T>(
        &mut self,
        topic: &str,
        type_name: &str,
        definition: &str,
        qos: Qos,
    ) -> Result<TopicHandle<T>, BagError> {
        if !topic.starts_with('/') || topic.len() < 2 {
            return Err(BagError::BadTopicName(topic.to_string()));
        }
        if self.topics.iter().any(|t| t.name == topic) {
            return Err(BagError::DuplicateTopic(topic.to_string()));
        }
        let mcap = self.mcap.as_mut().ok_or(BagError::Finished)?;
        let schema_id = match self.schemas.get(type_name) {
            Some(&id) => id,
            None => {
                let id = mcap
                    .add_schema(type_name, "ros2msg", definition.as_bytes())
                    .map_err(mcap_err(&self.mcap_path))?;
                self.schemas.insert(type_name.to_string(), id);
                id
            }
        };
        let metadata = BTreeMap::from([("offered_qos_profiles".to_string(), qos.to_yaml())]);
        let channel_id = mcap
            .add_channel(schema_id, topic, "cdr", &metadata)
            .map_err(mcap_err(&self.mcap_path))?;
        self.topics.push(WriterTopic {
            name: topic.to_string(),
            type_name: type_name.to_string(),
            qos,
            channel_id,
            count: 0,
        });
        Ok(TopicHandle {
            writer_id: self.id,
            index: self.topics.len() - 1,
            _type: PhantomData,
        })
    }

    /// Writes `msg` to the topic at log (and publish) time `log_time_ns` [ns].
    pub fn write<T: RosMessage>(
        &mut self,
        topic: &TopicHandle<T>,
        log_time_ns: u64,
        msg: &T,
    ) -> Result<(), BagError> {
        let mut buf = std::mem::take(&mut self.buf);
        let result = match cdr::to_vec_into(msg, &mut buf) {
            Ok(()) => self.write_raw(topic, log_time_ns, &buf),
            Err(source) => Err(BagError::Encode {
                topic: self.topic(topic)?.name.clone(),
                type_name: T::TYPE_NAME,
                source,
            }),
        };
        self.buf = buf;
        result
    }

    /// Writes an already serialised CDR payload (encapsulation header included) to the
    /// topic. The payload is stored as given, not checked against the topic's type.
    pub fn write_raw<T>(
        &mut self,
        topic: &TopicHandle<T>,
        log_time_ns: u64,
        cdr_payload: &[u8],
    ) -> Result<(), BagError> {
        self.topic(topic)?;
        let mcap = self.mcap.as_mut().ok_or(BagError::Finished)?;
        let t = &mut self.topics[topic.index];
        let header = mcap::records::MessageHeader {
            channel_id: t.channel_id,
            // Per-channel sequence numbers; u32 wraps after 4e9 messages, which
            // readers tolerate (sequence is informational).
            sequence: t.count as u32,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        mcap.write_to_known_channel(&header, cdr_payload)
            .map_err(mcap_err(&self.mcap_path))?;
        t.count += 1;
        self.message_count += 1;
        self.bounds = Some(match self.bounds {
            None => (log_time_ns, log_time_ns),
            Some((lo, hi)) => (lo.min(log_time_ns), hi.max(log_time_ns)),
        });
        Ok(())
    }

    fn topic<T>(&self, handle: &TopicHandle<T>) -> Result<&WriterTopic, BagError> {
        if handle.writer_id != self.id {
            return Err(BagError::ForeignHandle);
        }
        self.topics.get(handle.index).ok_or(BagError::ForeignHandle)
    }

    /// Completes the MCAP file (summary and indexes) and writes metadata.yaml.
    pub fn finish(mut self) -> Result<BagSummary, BagError> {
        self.finish_inner()
    }

    fn finish_inner(&mut self) -> Result<BagSummary, BagError> {
        let mut mcap = self.mcap.take().ok_or(BagError::Finished)?;
        let (start, end) = self.bounds.unwrap_or((0, 0));
        let info = self.bag_info(start, end - start);
        // rosbag2 also stores its metadata inside the MCAP, so a lone .mcap file keeps
        // what metadata.yaml says.
        let serialized = serde_yaml_ng::to_string(&info).expect("bag metadata is plain YAML data");
        mcap.write_metadata(&mcap::records::Metadata {
            name: "rosbag2".into(),
            metadata: BTreeMap::from([("serialized_metadata".into(), serialized)]),
        })
        .map_err(mcap_err(&self.mcap_path))?;
        mcap.finish().map_err(mcap_err(&self.mcap_path))?;
        let file = mcap
            .into_inner()
            .into_inner()
            .map_err(|e| io_err(&self.mcap_path)(e.into_error()))?;
        file.sync_all().map_err(io_err(&self.mcap_path))?;

        let yaml = serde_yaml_ng::to_string(&MetadataFile {
            rosbag2_bagfile_information: info,
        })
        .expect("bag metadata is plain YAML data");
        // Written beside and renamed over, so a reader never sees half a file.
        let tmp = self.dir.join(".metadata.yaml.tmp");
        let target = self.dir.join(METADATA_FILE);
        let mut f = File::create(&tmp).map_err(io_err(&tmp))?;
        f.write_all(yaml.as_bytes()).map_err(io_err(&tmp))?;
        f.sync_all().map_err(io_err(&tmp))?;
        fs::rename(&tmp, &target).map_err(io_err(&target))?;

        Ok(BagSummary {
            dir: self.dir.clone(),
            mcap_path: self.mcap_path.clone(),
            message_count: self.message_count,
            starting_time_ns: start,
            duration_ns: end - start,
            topics: self
                .topics
                .iter()
                .map(|t| TopicSummary {
                    name: t.name.clone(),
                    type_name: t.type_name.to_string(),
                    message_count: t.count,
                })
                .collect(),
        })
    }

    fn bag_info(&self, start: u64, duration: u64) -> BagInfo {
        BagInfo {
            version: METADATA_VERSION,
            storage_identifier: "mcap".into(),
            duration: Nanoseconds {
                nanoseconds: duration,
            },
            starting_time: SinceEpoch {
                nanoseconds_since_epoch: start,
            },
            message_count: self.message_count,
            topics_with_message_count: self
                .topics
                .iter()
                .map(|t| TopicWithCount {
                    topic_metadata: TopicMetadata {
                        name: t.name.clone(),
                        type_name: t.type_name.to_string(),
                        serialization_format: "cdr".into(),
                        offered_qos_profiles: t.qos.profiles_value(),
                        type_description_hash: String::new(),
                    },
                    message_count: t.count,
                })
                .collect(),
            compression_format: String::new(),
            compression_mode: String::new(),
            relative_file_paths: vec![self.mcap_name.clone()],
            files: vec![FileInfo {
                path: self.mcap_name.clone(),
                starting_time: SinceEpoch {
                    nanoseconds_since_epoch: start,
                },
                duration: Nanoseconds {
                    nanoseconds: duration,
                },
                message_count: self.message_count,
            }],
            custom_data: Some({
                let mut m = self.custom_data.clone();
                m.insert(
                    "heapflow_version".to_string(),
                    env!("CARGO_PKG_VERSION").to_string(),
                );
                m
            }),
            ros_distro: ROS_DISTRO.into(),
        }
    }
}

impl Drop for BagWriter {
    fn drop(&mut self) {
        if self.mcap.is_some()
            && let Err(e) = self.finish_inner()
        {
            eprintln!(
                "heapflow: could not finish bag {} while dropping its writer: {e}",
                self.dir.display()
            );
        }
    }
}

/// A topic of a bag opened with [`BagReader`].
#[derive(Debug, Clone, PartialEq)]
pub struct TopicInfo {
    /// e.g. `/profile`.
    pub name: String,
    /// e.g. `heapflow_msgs/msg/ProfileScan`.
    pub type_name: String,
    /// [1] messages on the topic.
    pub message_count: u64,
    /// The offered QoS profiles that [`Qos`] can express (foreign bags may hold others,
    /// see `qos_yaml`).
    pub qos: Vec<Qos>,
    /// `offered_qos_profiles` as YAML text.
    pub qos_yaml: String,
}

/// One message of a bag, undecoded.
#[derive(Debug, Clone, PartialEq)]
pub struct RawMessage {
    pub topic: String,
    /// [ns] log time on the bag's clock.
    pub log_time_ns: u64,
    /// [ns] publish time.
    pub publish_time_ns: u64,
    /// The CDR payload, encapsulation header included.
    pub data: Vec<u8>,
}

/// Reads a rosbag2 MCAP bag: a bag directory (with metadata.yaml) or one `.mcap` file.
/// The files are read into memory when the bag is opened.
#[derive(Debug)]
pub struct BagReader {
    path: PathBuf,
    files: Vec<(PathBuf, Vec<u8>)>,
    topics: Vec<TopicInfo>,
    custom_data: BTreeMap<String, String>,
}

impl BagReader {
    /// Opens a bag directory, taking the topics and counts from its metadata.yaml, or a
    /// single `.mcap` file, taking them from its summary (or, lacking one, a scan).
    pub fn open(path: &Path) -> Result<BagReader, BagError> {
        let meta = fs::metadata(path).map_err(io_err(path))?;
        if meta.is_dir() {
            Self::open_dir(path)
        } else {
            let data = fs::read(path).map_err(io_err(path))?;
            let topics = mcap_topics(path, &data)?;
            let custom_data = mcap_custom_data(path, &data)?;
            Ok(BagReader {
                path: path.to_path_buf(),
                files: vec![(path.to_path_buf(), data)],
                topics,
                custom_data,
            })
        }
    }

    fn open_dir(dir: &Path) -> Result<BagReader, BagError> {
        let meta_path = dir.join(METADATA_FILE);
        let text = match fs::read_to_string(&meta_path) {
            Ok(t) => t,
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                return Err(BagError::MissingMetadata(dir.to_path_buf()));
            }
            Err(e) => return Err(io_err(&meta_path)(e)),
        };
        let info = serde_yaml_ng::from_str::<MetadataFile>(&text)
            .map_err(|e| BagError::BadMetadata {
                path: meta_path.clone(),
                detail: e.to_string(),
            })?
            .rosbag2_bagfile_information;
        if info.storage_identifier != "mcap" {
            return Err(BagError::NotMcap {
                path: meta_path,
                storage: info.storage_identifier,
            });
        }
        if info.relative_file_paths.is_empty() {
            return Err(BagError::NoMcap(meta_path));
        }
        let custom_data = info.custom_data.unwrap_or_default();
        let mut files = Vec::new();
        for rel in &info.relative_file_paths {
            let p = dir.join(rel);
            let data = fs::read(&p).map_err(io_err(&p))?;
            files.push((p, data));
        }
        let topics = info
            .topics_with_message_count
            .into_iter()
            .map(|t| {
                let m = t.topic_metadata;
                TopicInfo {
                    qos: Qos::parse_profiles(&m.offered_qos_profiles),
                    qos_yaml: yaml_text(&m.offered_qos_profiles),
                    name: m.name,
                    type_name: m.type_name,
                    message_count: t.message_count,
                }
            })
            .collect();
        Ok(BagReader {
            path: dir.to_path_buf(),
            files,
            topics,
            custom_data,
        })
    }

    /// The bag's topics.
    pub fn topics(&self) -> &[TopicInfo] {
        &self.topics
    }

    /// The bag's `custom_data` (from metadata.yaml, or for a lone MCAP file from its
    /// rosbag2 metadata record); empty when it has none.
    pub fn custom_data(&self) -> &BTreeMap<String, String> {
        &self.custom_data
    }

    /// The path the bag was opened from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// One topic, or an error listing those the bag has.
    pub fn topic(&self, name: &str) -> Result<&TopicInfo, BagError> {
        self.topics
            .iter()
            .find(|t| t.name == name)
            .ok_or_else(|| BagError::UnknownTopic {
                topic: name.to_string(),
                bag: self.path.clone(),
                available: self
                    .topics
                    .iter()
                    .map(|t| t.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// Every message of every file, in file order (rosbag2 bags are written in time
    /// order).
    pub fn messages(&self) -> impl Iterator<Item = Result<RawMessage, BagError>> + '_ {
        self.files.iter().flat_map(|(path, data)| {
            let stream = mcap::MessageStream::new(data).map_err(mcap_err(path));
            let (stream, first_err) = match stream {
                Ok(s) => (Some(s), None),
                Err(e) => (None, Some(Err(e))),
            };
            first_err
                .into_iter()
                .chain(stream.into_iter().flatten().map(move |m| {
                    let m = m.map_err(mcap_err(path))?;
                    Ok(RawMessage {
                        topic: m.channel.topic.clone(),
                        log_time_ns: m.log_time,
                        publish_time_ns: m.publish_time,
                        data: m.data.into_owned(),
                    })
                }))
        })
    }

    /// The (log time [ns], CDR payload) of every message on `topic`.
    pub fn raw(&self, topic: &str) -> Result<Vec<(u64, Vec<u8>)>, BagError> {
        self.topic(topic)?;
        let mut out = Vec::new();
        for m in self.messages() {
            let m = m?;
            if m.topic == topic {
                out.push((m.log_time_ns, m.data));
            }
        }
        Ok(out)
    }

    /// The (log time [ns], message) of every message on `topic`, decoded as `T`, which
    /// must be the topic's type.
    pub fn read<T: RosMessage>(&self, topic: &str) -> Result<Vec<(u64, T)>, BagError> {
        let info = self.topic(topic)?;
        if info.type_name != T::TYPE_NAME {
            return Err(BagError::TypeMismatch {
                topic: topic.to_string(),
                actual: info.type_name.clone(),
                requested: T::TYPE_NAME,
            });
        }
        self.raw(topic)?
            .into_iter()
            .enumerate()
            .map(|(index, (t, data))| {
                cdr::from_slice(&data)
                    .map(|m| (t, m))
                    .map_err(|source| BagError::Decode {
                        topic: topic.to_string(),
                        type_name: info.type_name.clone(),
                        index,
                        log_time_ns: t,
                        source,
                    })
            })
            .collect()
    }
}

fn yaml_text(v: &serde_yaml_ng::Value) -> String {
    match v {
        serde_yaml_ng::Value::String(s) => s.clone(),
        serde_yaml_ng::Value::Null => String::new(),
        v => serde_yaml_ng::to_string(v).unwrap_or_default(),
    }
}

/// `custom_data` of a lone MCAP file, from the `serialized_metadata` of its `rosbag2`
/// metadata record (rosbag2 writes the bag's metadata there, with or without the
/// `rosbag2_bagfile_information` key); empty when it has no such record.
fn mcap_custom_data(path: &Path, data: &[u8]) -> Result<BTreeMap<String, String>, BagError> {
    let Some(summary) = mcap::Summary::read(data).map_err(mcap_err(path))? else {
        return Ok(BTreeMap::new());
    };
    for index in summary
        .metadata_indexes
        .iter()
        .filter(|i| i.name == "rosbag2")
    {
        let record = mcap::read::metadata(data, index).map_err(mcap_err(path))?;
        let Some(text) = record.metadata.get("serialized_metadata") else {
            continue;
        };
        let v: serde_yaml_ng::Value =
            serde_yaml_ng::from_str(text).map_err(|e| BagError::BadMetadata {
                path: path.to_path_buf(),
                detail: format!("rosbag2 metadata record: {e}"),
            })?;
        let info = v.get("rosbag2_bagfile_information").unwrap_or(&v);
        let Some(custom) = info.get("custom_data").filter(|c| !c.is_null()) else {
            return Ok(BTreeMap::new());
        };
        return serde_yaml_ng::from_value(custom.clone()).map_err(|e| BagError::BadMetadata {
            path: path.to_path_buf(),
            detail: format!("rosbag2 metadata record: custom_data: {e}"),
        });
    }
    Ok(BTreeMap::new())
}

/// Topics of a lone MCAP file: channels and counts from its summary, or from a scan of
/// all messages when the file has no summary (its writer did not finish).
fn mcap_topics(path: &Path, data: &[u8]) -> Result<Vec<TopicInfo>, BagError> {
    let summary = mcap::Summary::read(data).map_err(mcap_err(path))?;
    let mut channels: BTreeMap<u16, (TopicInfo, u64)> = BTreeMap::new();
    let mut add = |c: &mcap::Channel<'_>| {
        channels.entry(c.id).or_insert_with(|| {
            let qos_yaml = c
                .metadata
                .get("offered_qos_profiles")
                .cloned()
                .unwrap_or_default();
            let info = TopicInfo {
                name: c.topic.clone(),
                type_name: c
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default(),
                message_count: 0,
                qos: Qos::parse_profiles(&serde_yaml_ng::Value::String(qos_yaml.clone())),
                qos_yaml,
            };
            (info, 0)
        });
    };
    match summary {
        Some(s) => {
            for c in s.channels.values() {
                add(c);
            }
            let counts = s
                .stats
                .map(|st| st.channel_message_counts)
                .unwrap_or_default();
            for (id, (info, _)) in channels.iter_mut() {
                info.message_count = counts.get(id).copied().unwrap_or(0);
            }
        }
        None => {
            let mut counts: HashMap<u16, u64> = HashMap::new();
            for m in mcap::MessageStream::new(data).map_err(mcap_err(path))? {
                let m = m.map_err(mcap_err(path))?;
                add(&m.channel);
                *counts.entry(m.channel.id).or_default() += 1;
            }
            for (id, (info, _)) in channels.iter_mut() {
                info.message_count = counts.get(id).copied().unwrap_or(0);
            }
        }
    }
    Ok(channels.into_values().map(|(i, _)| i).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::msgs::{Clock, Header, ProfileScan, Time, VibrationState};

    /// A fresh directory under the system temp dir, removed on drop.
    struct TempDir(PathBuf);
    impl TempDir {
        fn new(name: &str) -> TempDir {
            static N: AtomicU64 = AtomicU64::new(0);
            let base = std::env::temp_dir().join(format!(
                "heapflow-bag-test-{}-{}-{name}",
                std::process::id(),
                N.fetch_add(1, Ordering::Relaxed)
            ));
            let _ = fs::remove_dir_all(&base);
            fs::create_dir_all(&base).unwrap();
            TempDir(base)
        }
        fn path(&self) -> &Path {
            &self.0
        }
    }
    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = fs::remove_dir_all(&self.0);
        }
    }

    fn scan(i: u32) -> ProfileScan {
        let mut heights: Vec<f32> = (0..800).map(|p| (i * 1000 + p) as f32 * 1e-6).collect();
        heights[3] = f32::NAN;
        ProfileScan {
            header: Header {
                stamp: Time::from_nanos(u64::from(i) * 20_000_000).unwrap(),
                frame_id: "profiler".into(),
            },
            x_increment: 50e-6,
            scan_time: 0.02,
            intensities: vec![0.5; 800],
            heights,
            ..Default::default()
        }
    }

    fn write_small_bag(dir: &Path) -> BagSummary {
        let mut w = BagWriter::create(dir).unwrap();
        let profile = w
            .add_topic::<ProfileScan>("/profile", Qos::reliable_volatile(10))
            .unwrap();
        let clock = w
            .add_topic::<Clock>("/clock", Qos::best_effort_volatile(1))
            .unwrap();
        let vib = w
            .add_topic::<VibrationState>("/vibration", Qos::reliable_volatile(10))
            .unwrap();
        for i in 0..5u32 {
            let t = u64::from(i) * 20_000_000;
            w.write(&profile, t, &scan(i)).unwrap();
            w.write(
                &clock,
                t,
                &Clock {
                    clock: Time::from_nanos(t).unwrap(),
                },
            )
            .unwrap();
        }
        w.write(
            &vib,
            7,
            &VibrationState {
                t: -2.5,
                ..Default::default()
            },
        )
        .unwrap();
        w.finish().unwrap()
    }

    #[test]
    fn round_trip_write_then_read() {
        let tmp = TempDir::new("rt");
        let dir = tmp.path().join("run1");
        let summary = write_small_bag(&dir);
        assert_eq!(summary.message_count, 11);
        assert_eq!(summary.starting_time_ns, 0);
        assert_eq!(summary.duration_ns, 80_000_000);
        assert_eq!(summary.mcap_path, dir.join("run1_0.mcap"));

        let r = BagReader::open(&dir).unwrap();
        let names: Vec<_> = r
            .topics()
            .iter()
            .map(|t| (t.name.as_str(), t.message_count))
            .collect();
        assert_eq!(names, [("/profile", 5), ("/clock", 5), ("/vibration", 1)]);
        assert_eq!(
            r.topic("/clock").unwrap().qos,
            [Qos::best_effort_volatile(1)]
        );
        let scans = r.read::<ProfileScan>("/profile").unwrap();
        assert_eq!(scans.len(), 5);
        for (i, (t, s)) in scans.iter().enumerate() {
            assert_eq!(*t, i as u64 * 20_000_000);
            assert_eq!(s.header, scan(i as u32).header);
            assert!(s.heights[3].is_nan());
            assert_eq!(s.heights[4], scan(i as u32).heights[4]);
        }
        let v = r.read::<VibrationState>("/vibration").unwrap();
        assert_eq!((v[0].0, v[0].1.t), (7, -2.5));

        // The lone MCAP file tells the same story from its summary.
        let m = BagReader::open(&summary.mcap_path).unwrap();
        let mut a: Vec<_> = m.topics().to_vec();
        let mut b: Vec<_> = r.topics().to_vec();
        a.sort_by(|x, y| x.name.cmp(&y.name));
        b.sort_by(|x, y| x.name.cmp(&y.name));
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(
                (&x.name, &x.type_name, x.message_count),
                (&y.name, &y.type_name, y.message_count)
            );
            assert_eq!(x.qos, y.qos);
        }
        assert_eq!(m.messages().count(), 11);
    }

    #[test]
    fn custom_data_reaches_metadata_yaml_and_the_lone_mcap() {
        let tmp = TempDir::new("custom");
        let dir = tmp.path().join("c");
        let mut w = BagWriter::create(&dir).unwrap();
        let scene = "heapflow_sim:\n  ros__parameters:\n    dimension: 3\n";
        w.set_custom_data("heapflow_scene", "first");
        w.set_custom_data("heapflow_scene", scene);
        let s = w.finish().unwrap();
        for path in [&dir, &s.mcap_path] {
            let r = BagReader::open(path).unwrap();
            let c = r.custom_data();
            assert_eq!(c.get("heapflow_scene").map(String::as_str), Some(scene));
            assert_eq!(
                c.get("heapflow_version").map(String::as_str),
                Some(env!("CARGO_PKG_VERSION")),
                "{}",
                path.display()
            );
        }
        // A bag written without extra entries still has heapflow_version only.
        let plain = tmp.path().join("p");
        write_small_bag(&plain);
        let r = BagReader::open(&plain).unwrap();
        assert_eq!(
            r.custom_data().keys().collect::<Vec<_>>(),
            ["heapflow_version"]
        );
    }

    #[test]
    fn metadata_yaml_has_the_rosbag2_v9_fields() {
        let tmp = TempDir::new("meta");
        let dir = tmp.path().join("b");
        write_small_bag(&dir);
        let text = fs::read_to_string(dir.join("metadata.yaml")).unwrap();
        let y: serde_yaml_ng::Value = serde_yaml_ng::from_str(&text).unwrap();
        let i = &y["rosbag2_bagfile_information"];
        assert_eq!(i["version"].as_u64(), Some(9));
        assert_eq!(i["storage_identifier"].as_str(), Some("mcap"));
        assert_eq!(i["message_count"].as_u64(), Some(11));
        assert_eq!(i["duration"]["nanoseconds"].as_u64(), Some(80_000_000));
        assert_eq!(
            i["starting_time"]["nanoseconds_since_epoch"].as_u64(),
            Some(0)
        );
        assert_eq!(i["compression_format"].as_str(), Some(""));
        assert_eq!(i["compression_mode"].as_str(), Some(""));
        assert_eq!(i["relative_file_paths"][0].as_str(), Some("b_0.mcap"));
        assert_eq!(i["files"][0]["path"].as_str(), Some("b_0.mcap"));
        assert_eq!(i["files"][0]["message_count"].as_u64(), Some(11));
        assert_eq!(i["ros_distro"].as_str(), Some("jazzy"));
        let t = &i["topics_with_message_count"][0];
        assert_eq!(t["message_count"].as_u64(), Some(5));
        let m = &t["topic_metadata"];
        assert_eq!(m["name"].as_str(), Some("/profile"));
        assert_eq!(m["type"].as_str(), Some("heapflow_msgs/msg/ProfileScan"));
        assert_eq!(m["serialization_format"].as_str(), Some("cdr"));
        let q = &m["offered_qos_profiles"][0];
        assert_eq!(q["history"].as_str(), Some("keep_last"));
        assert_eq!(q["depth"].as_u64(), Some(10));
        assert_eq!(q["reliability"].as_str(), Some("reliable"));
        assert_eq!(q["durability"].as_str(), Some("volatile"));
        assert_eq!(q["deadline"]["sec"].as_u64(), Some(9_223_372_036));
        assert!(!dir.join(".metadata.yaml.tmp").exists());
    }

    #[test]
    fn channel_qos_string_parses_equal_to_metadata_entry() {
        let tmp = TempDir::new("qos");
        let dir = tmp.path().join("q");
        write_small_bag(&dir);
        let y: serde_yaml_ng::Value =
            serde_yaml_ng::from_str(&fs::read_to_string(dir.join("metadata.yaml")).unwrap())
                .unwrap();
        let data = fs::read(dir.join("q_0.mcap")).unwrap();
        let summary = mcap::Summary::read(&data).unwrap().unwrap();
        for t in y["rosbag2_bagfile_information"]["topics_with_message_count"]
            .as_sequence()
            .unwrap()
        {
            let m = &t["topic_metadata"];
            let ch = summary
                .channels
                .values()
                .find(|c| Some(c.topic.as_str()) == m["name"].as_str())
                .unwrap();
            let from_channel: serde_yaml_ng::Value =
                serde_yaml_ng::from_str(&ch.metadata["offered_qos_profiles"]).unwrap();
            assert_eq!(from_channel, m["offered_qos_profiles"], "{:?}", m["name"]);
            let schema = ch.schema.as_ref().unwrap();
            assert_eq!(schema.encoding, "ros2msg");
            assert_eq!(Some(schema.name.as_str()), m["type"].as_str());
            assert_eq!(ch.message_encoding, "cdr");
        }
    }

    #[test]
    fn mcap_header_profile_library_and_compressed_chunks() {
        let tmp = TempDir::new("hdr");
        let dir = tmp.path().join("h");
        write_small_bag(&dir);
        let data = fs::read(dir.join("h_0.mcap")).unwrap();
        let header = mcap::read::LinearReader::new(&data)
            .unwrap()
            .find_map(|r| match r.unwrap() {
                mcap::records::Record::Header(h) => Some(h),
                _ => None,
            })
            .unwrap();
        assert_eq!(header.profile, "ros2");
        assert!(header.library.starts_with("heapflow "));
        let summary = mcap::Summary::read(&data).unwrap().unwrap();
        assert!(!summary.chunk_indexes.is_empty());
        assert!(
            summary
                .chunk_indexes
                .iter()
                .all(|c| c.compression == "zstd")
        );
        // 5 scans of 6.5 kB compress well below their raw size.
        assert!(data.len() < 5 * 6460, "{} bytes", data.len());
    }

    #[test]
    fn refuses_a_non_empty_directory_and_keeps_its_contents() {
        let tmp = TempDir::new("ne");
        fs::write(tmp.path().join("precious.txt"), "keep me").unwrap();
        let err = BagWriter::create(tmp.path()).unwrap_err();
        assert!(matches!(err, BagError::DirNotEmpty(_)), "{err}");
        assert!(err.to_string().contains("not empty"));
        assert_eq!(
            fs::read_to_string(tmp.path().join("precious.txt")).unwrap(),
            "keep me"
        );
        // An existing empty directory is fine.
        let empty = tmp.path().join("empty");
        fs::create_dir(&empty).unwrap();
        BagWriter::create(&empty).unwrap().finish().unwrap();
        assert!(empty.join("empty_0.mcap").exists());
    }

    #[test]
    fn dropping_the_writer_finishes_the_bag() {
        let tmp = TempDir::new("drop");
        let dir = tmp.path().join("dropped");
        let result = std::panic::catch_unwind(|| {
            let mut w = BagWriter::create(&dir).unwrap();
            let clock = w
                .add_topic::<Clock>("/clock", Qos::reliable_volatile(1))
                .unwrap();
            for i in 0..3 {
                w.write(&clock, i * 10, &Clock::default()).unwrap();
            }
            panic!("simulated failure mid-run");
        });
        assert!(result.is_err());
        let r = BagReader::open(&dir).unwrap();
        assert_eq!(r.topic("/clock").unwrap().message_count, 3);
        assert_eq!(r.read::<Clock>("/clock").unwrap().len(), 3);
        // And the MCAP has its summary, i.e. was properly finished.
        let data = fs::read(dir.join("dropped_0.mcap")).unwrap();
        assert!(mcap::Summary::read(&data).unwrap().is_some());
    }

    #[test]
    fn reader_errors_say_what_is_missing() {
        let tmp = TempDir::new("errs");
        let err = BagReader::open(tmp.path()).unwrap_err();
        assert!(matches!(err, BagError::MissingMetadata(_)), "{err}");
        assert!(err.to_string().contains("metadata.yaml"));

        let err = BagReader::open(&tmp.path().join("nope")).unwrap_err();
        assert!(err.to_string().contains("nope"), "{err}");

        let dir = tmp.path().join("bag");
        write_small_bag(&dir);
        let r = BagReader::open(&dir).unwrap();
        let err = r.read::<Clock>("/clok").unwrap_err();
        assert!(
            err.to_string().contains("/clok") && err.to_string().contains("/clock"),
            "{err}"
        );
        let err = r.read::<Clock>("/profile").unwrap_err();
        assert!(matches!(err, BagError::TypeMismatch { .. }), "{err}");

        fs::remove_file(dir.join("bag_0.mcap")).unwrap();
        let err = BagReader::open(&dir).unwrap_err();
        assert!(err.to_string().contains("bag_0.mcap"), "{err}");

        fs::write(
            dir.join("metadata.yaml"),
            "rosbag2_bagfile_information: {version: 9}",
        )
        .unwrap();
        let err = BagReader::open(&dir).unwrap_err();
        assert!(matches!(err, BagError::BadMetadata { .. }), "{err}");
    }

    #[test]
    fn writer_rejects_misuse() {
        let tmp = TempDir::new("misuse");
        let mut a = BagWriter::create(&tmp.path().join("a")).unwrap();
        let mut b = BagWriter::create(&tmp.path().join("b")).unwrap();
        let ha = a
            .add_topic::<Clock>("/clock", Qos::reliable_volatile(1))
            .unwrap();
        b.add_topic::<Clock>("/clock", Qos::reliable_volatile(1))
            .unwrap();
        assert!(matches!(
            b.write(&ha, 0, &Clock::default()),
            Err(BagError::ForeignHandle)
        ));
        assert!(matches!(
            a.add_topic::<Clock>("/clock", Qos::reliable_volatile(1)),
            Err(BagError::DuplicateTopic(_))
        ));
        assert!(matches!(
            a.add_topic::<Clock>("clock", Qos::reliable_volatile(1)),
            Err(BagError::BadTopicName(_))
        ));
        // Two topics of one type share a schema.
        a.add_topic::<Clock>("/clock2", Qos::reliable_volatile(1))
            .unwrap();
        let s = a.finish().unwrap();
        let data = fs::read(&s.mcap_path).unwrap();
        assert_eq!(
            mcap::Summary::read(&data).unwrap().unwrap().schemas.len(),
            1
        );
    }

    #[test]
    fn write_raw_stores_payload_verbatim() {
        let tmp = TempDir::new("raw");
        let dir = tmp.path().join("r");
        let mut w = BagWriter::create(&dir).unwrap();
        let h = w
            .add_topic::<Clock>("/clock", Qos::reliable_volatile(1))
            .unwrap();
        let payload = cdr::to_vec(&Clock {
            clock: Time { sec: 4, nanosec: 2 },
        })
        .unwrap();
        w.write_raw(&h, 99, &payload).unwrap();
        w.finish().unwrap();
        let r = BagReader::open(&dir).unwrap();
        assert_eq!(r.raw("/clock").unwrap(), [(99, payload)]);
        let m = r.messages().next().unwrap().unwrap();
        assert_eq!((m.log_time_ns, m.publish_time_ns), (99, 99));
    }

    #[test]
    fn qos_parses_old_numeric_and_new_named_forms() {
        let old = "- history: 1\n  depth: 5\n  reliability: 2\n  durability: 1\n";
        assert_eq!(
            Qos::parse_profiles(&serde_yaml_ng::Value::String(old.into())),
            [Qos {
                reliability: Reliability::BestEffort,
                durability: Durability::TransientLocal,
                history_depth: 5
            }]
        );
        let q = Qos::reliable_transient_local(3);
        assert_eq!(
            Qos::parse_profiles(&serde_yaml_ng::Value::String(q.to_yaml())),
            [q]
        );
        let unknown =
            "- history: unknown\n  depth: 0\n  reliability: reliable\n  durability: volatile\n";
        assert!(Qos::parse_profiles(&serde_yaml_ng::Value::String(unknown.into())).is_empty());
    }
}
