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
//! - Chunks of at most about 1 MiB or 1 s of log time ([`CHUNK_INTERVAL_NS`]), zstd
//!   compressed inside the MCAP. That is not rosbag2's
//!   file or message compression, so `compression_format` and `compression_mode` stay
//!   empty in metadata.yaml.
//! - metadata.yaml in rosbag2's version 9 format, written when the bag is finished;
//!   `custom_data` set before the first message is also written at once into the MCAP
//!   file ([`EARLY_CUSTOM_DATA`]), so that a killed bag keeps its scene.
//!
//! The QoS of a topic appears twice, in the channel metadata and in metadata.yaml;
//! `rosbags` silently yields no messages for a topic whose two copies do not parse
//! equal. Both are therefore rendered from one [`Qos`] value.

mod metadata;
mod read;
mod repair;
mod verify;
mod write;

pub use metadata::{Durability, Qos, Reliability};
pub use read::{BagReader, RawMessage, Recovery, TopicInfo};
pub use repair::{DroppedChunk, Repaired, repair};
pub use write::{BagPosition, BagSummary, BagWriter, TopicHandle, TopicSummary, Untyped};

use crate::io::cdr::CdrError;
use std::io;
use std::path::{Path, PathBuf};

/// rosbag2's metadata format version written (Jazzy's; `rosbags` rejects 10).
pub const METADATA_VERSION: u32 = 9;
/// The file rosbag2 looks for in a bag directory.
pub const METADATA_FILE: &str = "metadata.yaml";
/// [bytes] uncompressed size at which a chunk is closed.
pub const CHUNK_SIZE: u64 = 1024 * 1024;
/// [ns] bag (log) time after which a chunk is closed whatever its size, bounding what
/// a killed writer loses to about this much of the bag.
pub const CHUNK_INTERVAL_NS: u64 = 1_000_000_000;
/// Name of the MCAP metadata records that hold `custom_data` entries set before the
/// first message ([`BagWriter::set_custom_data`]), which a killed bag keeps.
pub const EARLY_CUSTOM_DATA: &str = "heapflow_custom_data";
/// The ROS 2 distribution whose bag format is written.
pub const ROS_DISTRO: &str = "jazzy";

/// What went wrong with a bag, naming the file, topic or message concerned.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    // Causes are shown in the message and are not error sources: anyhow's `{:#}`
    // would print them twice ("X: Bad magic number: Bad magic number").
    #[error(
        "bag directory {0} already exists and is not empty; refusing to write into it \
         (choose a new directory or remove the old bag)"
    )]
    DirNotEmpty(PathBuf),
    #[error("{path}: {cause}")]
    Io { path: PathBuf, cause: io::Error },
    #[error("{path}: MCAP error: {cause}")]
    Mcap {
        path: PathBuf,
        cause: mcap::McapError,
    },
    #[error("{path}: damaged: the {what} at byte {offset}: {detail}; refusing to read it")]
    Damaged {
        path: PathBuf,
        /// [bytes] where the damaged record starts in the file.
        offset: u64,
        what: &'static str,
        detail: String,
    },
    #[error("{path}: cannot resume the bag from its checkpoint: {detail}")]
    Resume { path: PathBuf, detail: String },
    #[error("topic {0} was already added to this bag")]
    DuplicateTopic(String),
    #[error("topic name {0:?} is not a fully qualified ROS 2 name (it must start with '/')")]
    BadTopicName(String),
    #[error("this topic handle belongs to another bag writer")]
    ForeignHandle,
    #[error("the bag writer has already been finished")]
    Finished,
    #[error("topic {topic}: {cause}")]
    TypeHash {
        topic: String,
        cause: crate::io::type_hash::TypeHashError,
    },
    #[error("encoding a {type_name} for {topic}: {cause}")]
    Encode {
        topic: String,
        type_name: &'static str,
        cause: CdrError,
    },
    #[error(
        "decoding message {index} of {topic} ({type_name}, log time {log_time_ns} ns): {cause}"
    )]
    Decode {
        topic: String,
        type_name: String,
        index: usize,
        log_time_ns: u64,
        cause: CdrError,
    },
    #[error("{0} has no metadata.yaml and no .mcap file, so it is not a rosbag2 bag")]
    MissingMetadata(PathBuf),
    #[error(
        "{path} has no metadata.yaml and {count} .mcap files; a killed bag has one (open \
         the one you mean directly)"
    )]
    ManyMcap { path: PathBuf, count: usize },
    #[error("{0} is not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcapFile(PathBuf),
    #[error("{path}: cannot repair the bag: {detail}")]
    Repair { path: PathBuf, detail: String },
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
    move |cause| BagError::Io {
        path: path.to_path_buf(),
        cause,
    }
}

fn mcap_err(path: &Path) -> impl FnOnce(mcap::McapError) -> BagError + '_ {
    move |cause| BagError::Mcap {
        path: path.to_path_buf(),
        cause,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::cdr;
    use crate::io::msgs::{Clock, Header, ProfileScan, Time, VibrationState};
    use std::fs;
    use std::sync::atomic::{AtomicU64, Ordering};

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
        w.set_custom_data("heapflow_scene", "first").unwrap();
        w.set_custom_data("heapflow_scene", scene).unwrap();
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

    /// Regression (found by `cargo fuzz`, fuzz/fuzz_targets/mcap.rs): a header record
    /// whose profile string claims 0xFFFFFF04 bytes in its 8 made the MCAP reader
    /// reserve 4 GB before reading, an abort under a 3 GB address-space limit. The
    /// check refuses it naming the record and offset; a real bag, summary and all,
    /// passes every field check.
    #[test]
    fn a_string_longer_than_its_record_is_refused_before_it_is_read() {
        let mut bad = mcap::MAGIC.to_vec();
        bad.push(0x01);
        bad.extend_from_slice(&8u64.to_le_bytes());
        bad.extend_from_slice(&0xFFFF_FF04u32.to_le_bytes());
        bad.extend_from_slice(b"ros2");
        let e = verify::check(Path::new("x.mcap"), &bad).unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, BagError::Damaged { offset: 8, .. }), "{msg}");
        assert!(
            msg.contains("header") && msg.contains("4294967044"),
            "{msg}"
        );
        // A string map whose inner string runs past the map.
        let mut meta = mcap::MAGIC.to_vec();
        let mut body = Vec::new();
        body.extend_from_slice(&1u32.to_le_bytes());
        body.push(b'm');
        body.extend_from_slice(&8u32.to_le_bytes());
        body.extend_from_slice(&0x7FFF_FFFFu32.to_le_bytes());
        body.extend_from_slice(b"keys");
        meta.push(0x0C);
        meta.extend_from_slice(&(body.len() as u64).to_le_bytes());
        meta.extend_from_slice(&body);
        let e = verify::check(Path::new("x.mcap"), &meta).unwrap_err();
        assert!(e.to_string().contains("map"), "{e}");
        let tmp = TempDir::new("fields");
        let dir = tmp.path().join("f");
        write_small_bag(&dir);
        let data = fs::read(dir.join("f_0.mcap")).unwrap();
        verify::check(&dir.join("f_0.mcap"), &data).unwrap();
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
        // As `main` prints it ({:#}, the causes too): the path and the cause once each.
        let not_mcap = tmp.path().join("x.mcap");
        fs::write(&not_mcap, b"not an mcap file").unwrap();
        for p in [tmp.path().join("nope"), not_mcap] {
            let shown = format!(
                "{:#}",
                anyhow::Error::from(BagReader::open(&p).unwrap_err())
            );
            let tail = shown.rsplit(": ").next().unwrap();
            assert_eq!(shown.matches(tail).count(), 1, "{shown}");
            assert_eq!(shown.matches(&*p.to_string_lossy()).count(), 1, "{shown}");
        }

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

        // metadata.yaml giving /profile another type than its MCAP schema.
        let meta = fs::read_to_string(dir.join("metadata.yaml")).unwrap();
        let wrong = meta.replacen(
            "type: heapflow_msgs/msg/ProfileScan",
            "type: heapflow_msgs/msg/VibrationState",
            1,
        );
        assert_ne!(wrong, meta);
        fs::write(dir.join("metadata.yaml"), wrong).unwrap();
        let err = BagReader::open(&dir).unwrap_err().to_string();
        assert!(
            err.contains("/profile has type heapflow_msgs/msg/VibrationState")
                && err.contains("but heapflow_msgs/msg/ProfileScan"),
            "{err}"
        );
        fs::write(dir.join("metadata.yaml"), meta).unwrap();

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

    /// Byte offsets of the top-level records with `opcode` in the MCAP file `data`.
    fn record_offsets(data: &[u8], opcode: u8) -> Vec<usize> {
        let (mut pos, mut out) = (mcap::MAGIC.len(), Vec::new());
        while pos + 9 <= data.len() - mcap::MAGIC.len() {
            if data[pos] == opcode {
                out.push(pos);
            }
            pos += 9 + u64::from_le_bytes(data[pos + 1..pos + 9].try_into().unwrap()) as usize;
        }
        out
    }

    #[test]
    fn damaged_chunks_are_refused_naming_their_offset() {
        let tmp = TempDir::new("damaged");
        let dir = tmp.path().join("bag");
        let summary = write_small_bag(&dir);
        let good = fs::read(&summary.mcap_path).unwrap();
        let chunks = record_offsets(&good, 0x06);
        assert_eq!(chunks.len(), 1, "the small bag has one chunk");
        let chunk = chunks[0];
        let chunk_len = u64::from_le_bytes(good[chunk + 1..chunk + 9].try_into().unwrap());
        // One bit of every 11th byte of the chunk record, and of all of its header.
        let end = chunk + 9 + chunk_len as usize;
        for at in (chunk + 1..chunk + 80).chain((chunk + 80..end).step_by(11)) {
            let mut bad = good.clone();
            bad[at] ^= 1 << (at % 8);
            fs::write(&summary.mcap_path, &bad).unwrap();
            match BagReader::open(&dir) {
                Err(BagError::Damaged { offset, what, .. }) => assert!(
                    offset == chunk as u64 || what == "data section",
                    "flip at {at}: {what} at {offset}, not the chunk at {chunk}"
                ),
                Err(e) => panic!("flip at {at}: not refused as damaged: {e}"),
                Ok(_) => panic!("flip at {at} was accepted"),
            }
        }
        // A length claiming 2^49 bytes is refused, not allocated.
        let mut bad = good.clone();
        bad[chunk + 7] ^= 0x02;
        fs::write(&summary.mcap_path, &bad).unwrap();
        let err = BagReader::open(&dir).unwrap_err().to_string();
        assert!(
            err.contains(&format!("chunk at byte {chunk}")) && err.contains("claims"),
            "{err}"
        );
        // A damaged summary too.
        let mut bad = good.clone();
        let footer = record_offsets(&good, 0x02)[0];
        bad[footer - 3] ^= 0x10;
        fs::write(&summary.mcap_path, &bad).unwrap();
        let err = BagReader::open(&dir).unwrap_err().to_string();
        assert!(err.contains("summary section"), "{err}");
        fs::write(&summary.mcap_path, &good).unwrap();
        assert_eq!(BagReader::open(&dir).unwrap().messages().count(), 11);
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
