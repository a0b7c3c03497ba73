//! The bag reader: [`BagReader`] opens a rosbag2 MCAP bag directory (through its
//! metadata.yaml) or a lone `.mcap` file (through its summary), and yields its messages
//! raw ([`RawMessage`]) or decoded. A bag whose writer was killed (no metadata.yaml, an
//! MCAP file without summary or footer) is read by scanning its complete records; a
//! truncated last record is skipped, and what was recovered is said ([`Recovery`]).

use super::metadata::{MetadataFile, Qos};
use super::{BagError, EARLY_CUSTOM_DATA, METADATA_FILE, io_err, mcap_err, verify};
use crate::io::cdr;
use crate::io::msgs::RosMessage;
use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::io;
use std::path::{Path, PathBuf};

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

/// What a scan of an MCAP file that was not finalized (no summary or footer: its writer
/// was killed) recovered.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recovery {
    /// The MCAP file.
    pub path: PathBuf,
    /// [1] complete messages recovered.
    pub messages: u64,
    /// [ns] earliest and latest log time recovered; None when no message was.
    pub span_ns: Option<(u64, u64)>,
    /// [bytes] where the last complete record ends; what follows was skipped.
    pub complete_bytes: u64,
    /// [bytes] the file's length.
    pub file_bytes: u64,
}

impl std::fmt::Display for Recovery {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} was not finalized (no summary: its writer was killed?); recovered {} \
             messages",
            self.path.display(),
            self.messages
        )?;
        verify::write_span(f, self.span_ns)?;
        if self.complete_bytes < self.file_bytes {
            write!(
                f,
                "; skipped a truncated last record at byte {} ({} bytes)",
                self.complete_bytes,
                self.file_bytes - self.complete_bytes
            )?;
        }
        Ok(())
    }
}

/// One MCAP file of a bag, in memory.
#[derive(Debug)]
pub(super) struct BagFile {
    pub(super) path: PathBuf,
    /// The file, or for an unfinalized one its complete records and a Data End record.
    data: Vec<u8>,
    /// Set when the file was not finalized.
    pub(super) recovery: Option<Recovery>,
}

/// Reads a rosbag2 MCAP bag: a bag directory (with metadata.yaml) or one `.mcap` file.
/// The files are read into memory when the bag is opened. A bag that was not
/// finalized is read as far as its records are complete, with one warning line on
/// stderr saying what was recovered ([`BagReader::recovery`]).
#[derive(Debug)]
pub struct BagReader {
    path: PathBuf,
    files: Vec<BagFile>,
    topics: Vec<TopicInfo>,
    custom_data: BTreeMap<String, String>,
}

impl BagReader {
    /// Opens a bag directory, taking the topics and counts from its metadata.yaml, or a
    /// single `.mcap` file, taking them from its summary. A directory without
    /// metadata.yaml but with one `.mcap` file, or a `.mcap` file without summary, is
    /// scanned (see [`BagReader::recovery`]).
    pub fn open(path: &Path) -> Result<BagReader, BagError> {
        let reader = Self::open_quiet(path)?;
        for r in reader.recovery() {
            eprintln!("heapflow: warning: {r}; `heapflow bag repair` finalizes it");
        }
        Ok(reader)
    }

    /// [`BagReader::open`] without the warning line.
    pub fn open_quiet(path: &Path) -> Result<BagReader, BagError> {
        let meta = fs::metadata(path).map_err(io_err(path))?;
        if meta.is_dir() {
            Self::open_dir(path)
        } else {
            Self::open_mcap(path.to_path_buf(), path)
        }
    }

    /// Opens the lone MCAP file `file`; the bag is known as `path`.
    fn open_mcap(file: PathBuf, path: &Path) -> Result<BagReader, BagError> {
        let f = load(file)?;
        let topics = mcap_topics(&f)?;
        let custom_data = match f.recovery {
            // The rosbag2 metadata record is written when the bag is finished; what
            // was set before the first message is in the early records.
            Some(_) => early_custom_data(&f)?,
            None => mcap_custom_data(&f.path, &f.data)?,
        };
        Ok(BagReader {
            path: path.to_path_buf(),
            files: vec![f],
            topics,
            custom_data,
        })
    }

    /// What was recovered from each file that was not finalized; empty for a
    /// finished bag.
    pub fn recovery(&self) -> impl Iterator<Item = &Recovery> {
        self.files.iter().filter_map(|f| f.recovery.as_ref())
    }

    fn open_dir(dir: &Path) -> Result<BagReader, BagError> {
        let meta_path = dir.join(METADATA_FILE);
        let text = match fs::read_to_string(&meta_path) {
            Ok(t) => t,
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                // A killed writer leaves its MCAP file alone in the directory.
                let mut mcaps = Vec::new();
                for e in fs::read_dir(dir).map_err(io_err(dir))? {
                    let p = e.map_err(io_err(dir))?.path();
                    if p.extension().is_some_and(|x| x == "mcap") && p.is_file() {
                        mcaps.push(p);
                    }
                }
                return match mcaps.len() {
                    0 => Err(BagError::MissingMetadata(dir.to_path_buf())),
                    1 => Self::open_mcap(mcaps.pop().expect("one file"), dir),
                    count => Err(BagError::ManyMcap {
                        path: dir.to_path_buf(),
                        count,
                    }),
                };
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
            files.push(load(dir.join(rel))?);
        }
        let topics: Vec<TopicInfo> = info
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
        for f in &files {
            types_agree(&meta_path, &f.path, &f.data, &topics)?;
        }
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
        self.files.iter().flat_map(|f| {
            let path = &f.path;
            let stream = message_stream(f);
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
                        cause: source,
                    })
            })
            .collect()
    }
}

/// Refuses a bag whose metadata.yaml (`meta_path`) gives a topic another type than
/// the schema of its channel in the finished MCAP file `file`: one of the two is wrong,
/// and decoding by either could read one type's bytes as another's.
fn types_agree(
    meta_path: &Path,
    file: &Path,
    data: &[u8],
    topics: &[TopicInfo],
) -> Result<(), BagError> {
    if !data.ends_with(mcap::MAGIC) {
        return Ok(());
    }
    let Some(summary) = mcap::Summary::read(data).map_err(mcap_err(file))? else {
        return Ok(());
    };
    for c in summary.channels.values() {
        let Some(schema) = &c.schema else { continue };
        if let Some(t) = topics
            .iter()
            .find(|t| t.name == c.topic && t.type_name != schema.name)
        {
            return Err(BagError::BadMetadata {
                path: meta_path.to_path_buf(),
                detail: format!(
                    "topic {} has type {} here but {} in {} (its MCAP schema); the two \
                     disagree, so neither is trusted",
                    t.name,
                    t.type_name,
                    schema.name,
                    file.display()
                ),
            });
        }
    }
    Ok(())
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

/// `custom_data` of an unfinished MCAP file: the entries of its
/// [`EARLY_CUSTOM_DATA`] metadata records, a later one for a key replacing an earlier.
pub(super) fn early_custom_data(f: &BagFile) -> Result<BTreeMap<String, String>, BagError> {
    let mut out = BTreeMap::new();
    let reader = mcap::read::LinearReader::new_with_options(
        &f.data,
        mcap::read::Options::IgnoreEndMagic.into(),
    )
    .map_err(mcap_err(&f.path))?;
    for record in reader {
        if let mcap::records::Record::Metadata(m) = record.map_err(mcap_err(&f.path))?
            && m.name == EARLY_CUSTOM_DATA
        {
            out.extend(m.metadata);
        }
    }
    Ok(out)
}

/// Reads an MCAP file; one that does not end in the MCAP magic (its writer was killed)
/// is cut after its last complete record, and the cut said in its [`Recovery`].
pub(super) fn load(path: PathBuf) -> Result<BagFile, BagError> {
    let data = fs::read(&path).map_err(io_err(&path))?;
    load_bytes(path, data)
}

/// [`load`] for `bag repair`: the chunks that fail their checks are cut out of the file
/// (with their message indexes, and its summary if it had one) instead of refusing it.
/// Returns the file, the chunks dropped, and whether the file had been finalized (then
/// its [`BagFile::recovery`] is only what was read past the cut).
pub(super) fn load_salvaging(
    path: PathBuf,
) -> Result<(BagFile, Vec<verify::DroppedChunk>, bool), BagError> {
    let data = fs::read(&path).map_err(io_err(&path))?;
    let Some(salvaged) = verify::salvage(&data) else {
        let f = load_bytes(path, data)?;
        let finalized = f.recovery.is_none();
        return Ok((f, Vec::new(), finalized));
    };
    let file_bytes = data.len() as u64;
    drop(data);
    let mut f = load_bytes(path, salvaged.data)?;
    if let Some(r) = f.recovery.as_mut() {
        // In the original file's bytes.
        r.file_bytes = file_bytes;
        r.complete_bytes = salvaged.complete_bytes;
    }
    Ok((f, salvaged.dropped, salvaged.finalized))
}

/// [`load`] of the bytes `data` read from `path`.
fn load_bytes(path: PathBuf, mut data: Vec<u8>) -> Result<BagFile, BagError> {
    // Lengths and CRCs of every complete record; a killed writer's torn tail is left to
    // the scan below.
    verify::check(&path, &data)?;
    if !data.starts_with(mcap::MAGIC) {
        return Err(BagError::NotMcapFile(path));
    }
    if data.len() >= 2 * mcap::MAGIC.len() && data.ends_with(mcap::MAGIC) {
        return Ok(BagFile {
            path,
            data,
            recovery: None,
        });
    }
    let file_bytes = data.len() as u64;
    let complete = complete_records(&data);
    data.truncate(complete);
    // A Data End record (data section CRC 0: not computed) ends the stream there, as a
    // finished writer would have.
    data.push(0x0F);
    data.extend_from_slice(&4u64.to_le_bytes());
    data.extend_from_slice(&0u32.to_le_bytes());
    let mut f = BagFile {
        recovery: Some(Recovery {
            path: path.clone(),
            messages: 0,
            span_ns: None,
            complete_bytes: complete as u64,
            file_bytes,
        }),
        path,
        data,
    };
    let mut messages = 0;
    let mut span_ns: Option<(u64, u64)> = None;
    for m in message_stream(&f)? {
        let m = m.map_err(mcap_err(&f.path))?;
        messages += 1;
        span_ns = Some(verify::widen_span(span_ns, m.log_time));
    }
    if let Some(r) = f.recovery.as_mut() {
        r.messages = messages;
        r.span_ns = span_ns;
    }
    Ok(f)
}

/// [bytes] the length of the leading complete records of an MCAP file (magic, then
/// records of opcode u8, length u64 LE, body): where a killed writer's output stops
/// being whole.
fn complete_records(data: &[u8]) -> usize {
    let mut pos = mcap::MAGIC.len();
    while let Some(head) = data.get(pos..pos + 9) {
        let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
        // Checked against what remains before it is trusted.
        match (pos as u64 + 9).checked_add(len) {
            Some(end) if end <= data.len() as u64 => pos = end as usize,
            _ => break,
        }
    }
    pos
}

/// The messages of one file: a finalized one through its end magic, an unfinalized
/// one through its complete records only.
pub(super) fn message_stream(f: &BagFile) -> Result<mcap::MessageStream<'_>, BagError> {
    let stream = if f.recovery.is_some() {
        mcap::MessageStream::new_with_options(&f.data, mcap::read::Options::IgnoreEndMagic.into())
    } else {
        mcap::MessageStream::new(&f.data)
    };
    stream.map_err(mcap_err(&f.path))
}

/// Topics of a lone MCAP file: channels and counts from its summary, or from a scan of
/// its messages when the file was not finalized.
fn mcap_topics(f: &BagFile) -> Result<Vec<TopicInfo>, BagError> {
    let (path, data) = (&f.path, &f.data);
    let summary = match f.recovery {
        Some(_) => None,
        None => mcap::Summary::read(data).map_err(mcap_err(path))?,
    };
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
            for m in message_stream(f)? {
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
