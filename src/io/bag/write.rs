//! The bag writer: [`BagWriter`] creates a bag directory, adds typed topics
//! ([`TopicHandle`]), writes CDR messages into zstd-compressed MCAP chunks of about
//! [`super::CHUNK_SIZE`] bytes or [`super::CHUNK_INTERVAL_NS`] of log time (so that a
//! kill loses at most the open chunk), and finishes the MCAP (summary, indexes, rosbag2
//! metadata record) and metadata.yaml.

use super::metadata::{
    BagInfo, FileInfo, Nanoseconds, Qos, SinceEpoch, TopicMetadata, TopicWithCount,
    write_metadata_yaml,
};
use super::{
    BagError, CHUNK_INTERVAL_NS, CHUNK_SIZE, EARLY_CUSTOM_DATA, METADATA_VERSION, ROS_DISTRO,
    io_err, mcap_err,
};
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
    /// RIHS01 hash of the type (metadata.yaml's `type_description_hash`).
    type_hash: String,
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
    /// The MCAP file again, for syncing it at checkpoints.
    sync: File,
    schemas: HashMap<String, u16>,
    topics: Vec<WriterTopic>,
    /// (earliest, latest) log time written.
    bounds: Option<(u64, u64)>,
    /// [ns] log time of the open chunk's first message; None when no chunk is open.
    chunk_start_ns: Option<u64>,
    message_count: u64,
    /// Reused for every message's CDR payload.
    buf: Vec<u8>,
    /// Entries for metadata.yaml's `custom_data`, besides `heapflow_version`.
    custom_data: BTreeMap<String, String>,
    /// Message counts at which checkpoints closed a chunk.
    breaks: Vec<u64>,
    /// The set-aside file and the position to copy it up to ([`BagWriter::reopen`]).
    replay: Option<(PathBuf, BagPosition)>,
}

/// Where a bag stands at a checkpoint ([`BagWriter::checkpoint`]).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct BagPosition {
    /// [1] messages written (and on disk).
    pub messages: u64,
    /// [bytes] length of the MCAP file then.
    pub mcap_bytes: u64,
    /// [1] the message counts at which the checkpoints so far closed a chunk, this one
    /// last.
    pub chunk_breaks: Vec<u64>,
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
        Self::start(dir)
    }

    /// The MCAP file's name in `dir`: `<dir name>_0.mcap`, as rosbag2 names it.
    pub(super) fn mcap_name(dir: &Path) -> Result<String, BagError> {
        // "." or "a/.." have no file name of their own; the resolved path has.
        let name = match dir.file_name() {
            Some(n) => n.to_os_string(),
            None => fs::canonicalize(dir)
                .map_err(io_err(dir))?
                .file_name()
                .map(|n| n.to_os_string())
                .unwrap_or_else(|| "bag".into()),
        };
        Ok(format!("{}_0.mcap", name.to_string_lossy()))
    }

    /// Starts the MCAP file in the existing directory `dir`.
    pub(super) fn start(dir: &Path) -> Result<BagWriter, BagError> {
        let mcap_name = Self::mcap_name(dir)?;
        let mcap_path = dir.join(&mcap_name);
        let file = File::create_new(&mcap_path).map_err(io_err(&mcap_path))?;
        let sync = file.try_clone().map_err(io_err(&mcap_path))?;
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
            sync,
            schemas: HashMap::new(),
            topics: Vec::new(),
            bounds: None,
            chunk_start_ns: None,
            message_count: 0,
            buf: Vec::with_capacity(4096),
            custom_data: BTreeMap::new(),
            breaks: Vec::new(),
            replay: None,
        })
    }

    /// Reopens the unfinished bag in `dir` to continue it from a checkpoint's `pos`
    /// ([`BagWriter::checkpoint`]): the MCAP file written so far (complete, or cut
    /// anywhere by a kill) is set aside as `.<name>_0.mcap.resume`, and a new
    /// `<name>_0.mcap` is started. Add the same topics in the same order as the first
    /// writer did, then call [`BagWriter::replay`], which copies the first
    /// `pos.messages` messages over and deletes the old file. A reopen that is itself
    /// interrupted leaves the set-aside file, which the next reopen uses again.
    pub fn reopen(dir: &Path, pos: &BagPosition) -> Result<BagWriter, BagError> {
        let name = Self::mcap_name(dir)?;
        let current = dir.join(&name);
        // The files are found by their endings, not by name: the directory may have
        // been renamed since they were written.
        let found = |ending: &str| -> Result<Vec<PathBuf>, BagError> {
            let mut out = Vec::new();
            for e in fs::read_dir(dir).map_err(io_err(dir))? {
                let p = e.map_err(io_err(dir))?.path();
                if p.file_name()
                    .is_some_and(|n| n.to_string_lossy().ends_with(ending))
                {
                    out.push(p);
                }
            }
            Ok(out)
        };
        let one = |mut v: Vec<PathBuf>, what: &str| match v.len() {
            1 => Ok(v.pop()),
            0 => Ok(None),
            _ => Err(BagError::Resume {
                path: dir.to_path_buf(),
                detail: format!("it holds {} {what} files; keep only one", v.len()),
            }),
        };
        let aside = match one(found("_0.mcap.resume")?, "set-aside .resume")? {
            // An earlier resume was interrupted: start its copy again.
            Some(aside) => {
                match fs::remove_file(&current) {
                    Err(e) if e.kind() != io::ErrorKind::NotFound => {
                        return Err(io_err(&current)(e));
                    }
                    _ => {}
                }
                aside
            }
            None => {
                let old = one(found("_0.mcap")?, "_0.mcap")?.ok_or_else(|| BagError::Resume {
                    path: dir.to_path_buf(),
                    detail: "it holds no _0.mcap file to continue".to_string(),
                })?;
                let aside = dir.join(format!(".{name}.resume"));
                fs::rename(&old, &aside).map_err(io_err(&old))?;
                aside
            }
        };
        let mut w = Self::start(dir)?;
        w.replay = Some((aside, pos.clone()));
        Ok(w)
    }

    /// Copies the messages a reopened bag ([`BagWriter::reopen`]) had up to its
    /// checkpoint, closing chunks where the checkpoints did, so that the MCAP file is
    /// again, byte for byte, what it was at the checkpoint (checked against its length
    /// then); deletes the set-aside file.
    pub fn replay(&mut self) -> Result<(), BagError> {
        let Some((aside, pos)) = self.replay.take() else {
            return Ok(());
        };
        let data = fs::read(&aside).map_err(io_err(&aside))?;
        let damaged = |detail: String| BagError::Resume {
            path: aside.clone(),
            detail,
        };
        let stream = mcap::MessageStream::new_with_options(
            &data,
            mcap::read::Options::IgnoreEndMagic.into(),
        )
        .map_err(mcap_err(&aside))?;
        let mut breaks = pos.chunk_breaks.iter().copied().peekable();
        for m in stream {
            if self.message_count == pos.messages {
                break;
            }
            let m = m.map_err(|e| {
                damaged(format!(
                    "message {} of the {} the checkpoint counts cannot be read: {e}",
                    self.message_count + 1,
                    pos.messages
                ))
            })?;
            let index = self
                .topics
                .iter()
                .position(|t| t.name == m.channel.topic)
                .ok_or_else(|| {
                    damaged(format!(
                        "topic {} is not one of the resumed run's",
                        m.channel.topic
                    ))
                })?;
            self.write_raw_at(index, m.log_time, &m.data)?;
            while breaks.peek() == Some(&self.message_count) {
                breaks.next();
                self.checkpoint()?;
            }
        }
        if self.message_count != pos.messages {
            return Err(damaged(format!(
                "holds {} messages, the checkpoint counts {}",
                self.message_count, pos.messages
            )));
        }
        // Breaks at the count reached (checkpoints with no message since the last).
        while breaks.next().is_some() {
            self.checkpoint()?;
        }
        let len = self.sync.metadata().map_err(io_err(&self.mcap_path))?.len();
        if len != pos.mcap_bytes {
            return Err(damaged(format!(
                "copied up to the checkpoint, the MCAP file has {len} bytes, the checkpoint \
                 says {}",
                pos.mcap_bytes
            )));
        }
        fs::remove_file(&aside).map_err(io_err(&aside))?;
        Ok(())
    }

    /// Makes everything written so far durable for a checkpoint: closes the chunk under
    /// way, flushes and syncs the MCAP file, and says where the bag stands.
    pub fn checkpoint(&mut self) -> Result<BagPosition, BagError> {
        let mcap = self.mcap.as_mut().ok_or(BagError::Finished)?;
        mcap.flush().map_err(mcap_err(&self.mcap_path))?;
        self.chunk_start_ns = None;
        self.sync.sync_data().map_err(io_err(&self.mcap_path))?;
        self.breaks.push(self.message_count);
        Ok(BagPosition {
            messages: self.message_count,
            mcap_bytes: self.sync.metadata().map_err(io_err(&self.mcap_path))?.len(),
            chunk_breaks: self.breaks.clone(),
        })
    }

    /// Stops writing without finishing the bag: the chunk under way is written, but the
    /// MCAP file gets no summary or footer and the directory no metadata.yaml, as a
    /// killed writer leaves them (what `--stop-after-checkpoint` is for).
    pub fn abandon(mut self) -> Result<(), BagError> {
        if let Some(mut mcap) = self.mcap.take() {
            mcap.flush().map_err(mcap_err(&self.mcap_path))?;
            self.sync.sync_data().map_err(io_err(&self.mcap_path))?;
            // Dropped without finish(): nothing more is written.
            std::mem::forget(mcap);
        }
        Ok(())
    }

    /// The bag directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Sets an entry of the bag's `custom_data` (metadata.yaml and the MCAP's rosbag2
    /// metadata record), e.g. the scene that made the bag, so that readers can know
    /// what no topic says. Set before [`BagWriter::finish`]; a later value for the same
    /// key replaces the earlier one. `heapflow_version` is always written.
    ///
    /// Set before the first message, the entry is also written at once into the MCAP
    /// file, as a metadata record named [`EARLY_CUSTOM_DATA`]: the rosbag2 record is
    /// written only when the bag is finished, and a bag whose writer was killed keeps
    /// this one ([`BagReader`](super::BagReader), `heapflow bag repair`).
    pub fn set_custom_data(&mut self, key: &str, value: &str) -> Result<(), BagError> {
        self.custom_data.insert(key.to_string(), value.to_string());
        if self.message_count > 0 {
            return Ok(());
        }
        let mcap = self.mcap.as_mut().ok_or(BagError::Finished)?;
        mcap.write_metadata(&mcap::records::Metadata {
            name: EARLY_CUSTOM_DATA.to_string(),
            metadata: BTreeMap::from([(key.to_string(), value.to_string())]),
        })
        .map_err(mcap_err(&self.mcap_path))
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

    pub(super) fn add_topic_with<T>(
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
        let type_hash = crate::io::type_hash::rihs01(type_name, definition).map_err(|source| {
            BagError::TypeHash {
                topic: topic.to_string(),
                cause: source,
            }
        })?;
        // As rosbag2 (Jazzy) writes a channel: its QoS and its type's hash.
        let metadata = BTreeMap::from([
            ("offered_qos_profiles".to_string(), qos.to_yaml()),
            ("topic_type_hash".to_string(), type_hash.clone()),
        ]);
        let channel_id = mcap
            .add_channel(schema_id, topic, "cdr", &metadata)
            .map_err(mcap_err(&self.mcap_path))?;
        self.topics.push(WriterTopic {
            name: topic.to_string(),
            type_name: type_name.to_string(),
            qos,
            type_hash,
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
                cause: source,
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
        self.write_raw_at(topic.index, log_time_ns, cdr_payload)
    }

    /// Writes a payload to topic number `index`.
    pub(super) fn write_raw_at(
        &mut self,
        index: usize,
        log_time_ns: u64,
        cdr_payload: &[u8],
    ) -> Result<(), BagError> {
        let mcap = self.mcap.as_mut().ok_or(BagError::Finished)?;
        let t = &mut self.topics[index];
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
        // Closing the chunk on log time alone keeps a resumed bag's replay
        // (`BagWriter::replay`) byte-identical: it writes the same times.
        let start = *self.chunk_start_ns.get_or_insert(log_time_ns);
        if log_time_ns.saturating_sub(start) >= CHUNK_INTERVAL_NS {
            // Closes the chunk and writes it through to the file (no sync: a killed
            // process's writes survive in the page cache).
            mcap.flush().map_err(mcap_err(&self.mcap_path))?;
            self.chunk_start_ns = None;
        }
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
                        type_description_hash: t.type_hash.clone(),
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
