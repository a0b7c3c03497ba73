//! `heapflow bag repair`: rewrites a bag whose writer was killed (an MCAP file without
//! summary, no metadata.yaml) into a finished one, through [`BagWriter`], keeping every
//! complete message; the old MCAP file is kept beside it as a backup. A chunk that fails
//! its CRC or length checks, in a killed bag or a finished one, is dropped and reported
//! ([`DroppedChunk`]); every good chunk is kept.

use super::metadata::Qos;
use super::read::{early_custom_data, load_salvaging, message_stream};
pub use super::verify::DroppedChunk;
use super::{BagError, BagSummary, BagWriter, METADATA_FILE, Recovery, io_err, mcap_err};
use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

/// What [`repair`] did.
#[derive(Debug)]
pub enum Repaired {
    /// The bag was already finished (metadata.yaml and a summary): nothing was written.
    AlreadyFinished,
    /// The bag was rewritten.
    Rewritten {
        /// What the scan of the old file recovered; None when it had been finalized
        /// (and was rewritten to drop damaged chunks).
        recovery: Option<Recovery>,
        /// The damaged chunks left out, in file order.
        dropped: Vec<DroppedChunk>,
        /// The old MCAP file, renamed.
        backup: PathBuf,
        /// The finished bag.
        summary: Box<BagSummary>,
    },
}

/// Rewrites the unfinished bag directory `dir` in place: its MCAP file is renamed to
/// `<file>.unfinished`, and a finished `<dir name>_0.mcap` (summary, indexes) and
/// metadata.yaml are written from the old file's complete messages, in their order.
/// Chunks that fail their checks are left out and listed; a finished bag with such a
/// chunk is rewritten the same way. Refuses a file that is not MCAP, a directory with no or several MCAP files, and a
/// topic whose QoS is not one profile heapflow can write.
pub fn repair(dir: &Path) -> Result<Repaired, BagError> {
    let refuse = |detail: String| BagError::Repair {
        path: dir.to_path_buf(),
        detail,
    };
    if !dir.is_dir() {
        return Err(refuse("not a bag directory".into()));
    }
    let mut mcaps = Vec::new();
    for e in fs::read_dir(dir).map_err(io_err(dir))? {
        let p = e.map_err(io_err(dir))?.path();
        if p.extension().is_some_and(|x| x == "mcap") && p.is_file() {
            mcaps.push(p);
        }
    }
    let old = match mcaps.len() {
        1 => mcaps.pop().expect("one file"),
        n => return Err(refuse(format!("it holds {n} .mcap files, not one"))),
    };
    let (file, dropped, finalized) = load_salvaging(old.clone())?;
    let Some(recovery) = file.recovery.clone() else {
        if dir.join(METADATA_FILE).is_file() {
            return Ok(Repaired::AlreadyFinished);
        }
        return Err(refuse(format!(
            "{} is finished but {METADATA_FILE} is missing; this is not a killed bag",
            old.display()
        )));
    };
    let backup = PathBuf::from(format!("{}.unfinished", old.display()));
    if backup.exists() {
        return Err(refuse(format!(
            "the backup {} already exists; move it away first",
            backup.display()
        )));
    }
    fs::rename(&old, &backup).map_err(io_err(&old))?;
    match rewrite(dir, &file) {
        Ok(summary) => Ok(Repaired::Rewritten {
            recovery: (!finalized).then_some(recovery),
            dropped,
            backup,
            summary: Box::new(summary),
        }),
        Err(e) => {
            // Put the old file back as it was.
            let new = BagWriter::mcap_name(dir).map(|n| dir.join(n));
            if let Ok(new) = new {
                let _ = fs::remove_file(&new);
            }
            let _ = fs::remove_file(dir.join(METADATA_FILE));
            fs::rename(&backup, &old).map_err(io_err(&backup))?;
            Err(e)
        }
    }
}

/// Writes `file`'s messages into a new finished bag in `dir`.
fn rewrite(dir: &Path, file: &super::read::BagFile) -> Result<BagSummary, BagError> {
    let mut w = BagWriter::start(dir)?;
    // The scene and other entries the killed writer set before its first message.
    for (key, value) in early_custom_data(file)? {
        if key != "heapflow_version" {
            w.set_custom_data(&key, &value)?;
        }
    }
    // Channel id -> topic index in `w`.
    let mut topics: HashMap<u16, usize> = HashMap::new();
    let mut next = 0;
    for m in message_stream(file)? {
        let m = m.map_err(mcap_err(&file.path))?;
        let index = match topics.get(&m.channel.id) {
            Some(&i) => i,
            None => {
                let c = &m.channel;
                let schema = c.schema.as_ref().ok_or_else(|| BagError::Repair {
                    path: file.path.clone(),
                    detail: format!("topic {} has no schema", c.topic),
                })?;
                let qos_yaml = c
                    .metadata
                    .get("offered_qos_profiles")
                    .cloned()
                    .unwrap_or_default();
                let qos = match Qos::parse_profiles(&serde_yaml_ng::Value::String(qos_yaml))[..] {
                    [q] => q,
                    ref other => {
                        return Err(BagError::Repair {
                            path: file.path.clone(),
                            detail: format!(
                                "topic {} offers {} QoS profiles heapflow can write, not one",
                                c.topic,
                                other.len()
                            ),
                        });
                    }
                };
                let definition = String::from_utf8_lossy(&schema.data);
                w.add_topic_with::<super::Untyped>(&c.topic, &schema.name, &definition, qos)?;
                topics.insert(c.id, next);
                next += 1;
                next - 1
            }
        };
        w.write_raw_at(index, m.log_time, &m.data)?;
    }
    w.finish()
}
