//! The bag writer: [`BagWriter`] creates a bag directory, adds typed topics
//! ([`TopicHandle`]), writes CDR messages into zstd-compressed MCAP chunks of about
//! [`super::CHUNK_SIZE`] bytes, and finishes the MCAP (summary, indexes, rosbag2
//! metadata record) and metadata.yaml.

use super::metadata::{
    BagInfo, FileInfo, Nanoseconds, Qos, SinceEpoch, TopicMetadata, TopicWithCount,
    write_metadata_yaml,
};
use super::{BagError, CHUNK_SIZE, METADATA_VERSION, ROS_DISTRO, io_err, mcap_err};
use crate::io::cdr;
use crate::io::msgs::RosMessage;
use std::collections::{BTreeMap, HashMap};
use std::fs::{self, File};
use std::io::{self, BufWriter};
use std::marker::PhantomData;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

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

        write_metadata_yaml(&self.dir, info)?;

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
