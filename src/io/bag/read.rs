//! The bag reader: [`BagReader`] opens a rosbag2 MCAP bag directory (through its
//! metadata.yaml) or a lone `.mcap` file (through its summary, or a scan when it has
//! none), and yields its messages raw ([`RawMessage`]) or decoded.

use super::metadata::{MetadataFile, Qos};
use super::{BagError, METADATA_FILE, io_err, mcap_err, verify};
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
            let data = verify::read_checked(path)?;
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
            let data = verify::read_checked(&p)?;
            files.push((p, data));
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
        for (p, data) in &files {
            types_agree(&meta_path, p, data, &topics)?;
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
