//! Checkpoint files of `heapflow sim --checkpoint-every`: the complete state of a run
//! in its bag directory, written atomically, so that `heapflow sim --resume DIR`
//! continues the run after a stop or a kill as if it had never stopped.
//!
//! The file is `DIR/heapflow-checkpoint.bin`, little-endian:
//!
//! | bytes | what |
//! | --- | --- |
//! | 8 | magic `HFCKPT01` |
//! | 4 | format version ([`CHECKPOINT_VERSION`]) |
//! | ... | heapflow version, the scene (YAML), the checkpoint interval [s], the number of this checkpoint, the free grains at the start of the run |
//! | ... | the bag position: messages written, MCAP bytes, the message counts at which each checkpoint closed a chunk |
//! | ... | the tier's state, opaque here (`Simulation::encode_state`) |
//! | 8 | FNV-1a 64 of everything before it |
//!
//! `heapflow pile --checkpoint-every` writes the same file, `PILE.settling` beside the
//! pile it settles ([`settling_path`]), with an empty bag position and the settling's
//! state as the tier's; it is removed once the pile is saved.
//!
//! It is written beside under a unique temporary name, synced, renamed over the
//! old one and the directory synced ([`crate::io::atomic`]), so a kill at any moment leaves the previous
//! checkpoint or the new one, never half of one. Reading refuses a file that is
//! truncated or damaged (checksum), of another format version or another heapflow
//! version, naming the file and the reason.

use crate::dem::codec::{CodecError, Dec, Enc, fnv1a};
use crate::io::bag::BagPosition;
use std::fs;
use std::path::{Path, PathBuf};

/// The checkpoint's file name in the bag directory.
pub const CHECKPOINT_FILE: &str = "heapflow-checkpoint.bin";
/// Version of the file format; bumped with any change to the layout.
pub const CHECKPOINT_VERSION: u32 = 1;
const MAGIC: &[u8; 8] = b"HFCKPT01";

/// One checkpoint of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// The heapflow version that wrote it (a resume needs the same).
    pub heapflow_version: String,
    /// The run's scene, as `Scene::to_yaml` writes it.
    pub scene_yaml: String,
    /// [s] simulated time of the vibration run between checkpoints.
    pub every_s: f64,
    /// [1] which checkpoint this is (1 for the first).
    pub index: u64,
    /// [1] free grains at the start of the vibration run.
    pub grains_at_start: u64,
    /// Where the bag stood.
    pub bag: BagPosition,
    /// The tier's state.
    pub tier: Vec<u8>,
}

/// Why a checkpoint could not be written or used.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// Reading or writing failed.
    #[error("checkpoint {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The file is not usable: truncated, damaged, of another version.
    #[error("checkpoint {path}: {reason}")]
    Refused {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// The checkpoint file of the bag directory `dir`.
pub fn path_in(dir: &Path) -> PathBuf {
    dir.join(CHECKPOINT_FILE)
}

/// The file's bytes for `c`.
pub fn encode(c: &Checkpoint) -> Vec<u8> {
    let mut e = Enc::default();
    e.0.extend_from_slice(MAGIC);
    e.u32(CHECKPOINT_VERSION);
    e.str(&c.heapflow_version);
    e.str(&c.scene_yaml);
    e.f64(c.every_s);
    e.u64(c.index);
    e.u64(c.grains_at_start);
    e.u64(c.bag.messages);
    e.u64(c.bag.mcap_bytes);
    e.seq(&c.bag.chunk_breaks, |e, b| e.u64(*b));
    e.bytes(&c.tier);
    let sum = fnv1a(&e.0);
    e.u64(sum);
    e.0
}

/// Reads a checkpoint from its bytes; `path` names it in errors.
pub fn decode(path: &Path, bytes: &[u8]) -> Result<Checkpoint, CheckpointError> {
    let refused = |reason: String| CheckpointError::Refused {
        path: path.to_path_buf(),
        reason,
    };
    if bytes.len() < MAGIC.len() + 4 + 8 || &bytes[..MAGIC.len()] != MAGIC {
        return Err(refused(
            "not a heapflow checkpoint (no HFCKPT01 magic; empty or cut short?)".into(),
        ));
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
    if version != CHECKPOINT_VERSION {
        return Err(refused(format!(
            "checkpoint format version {version}; this heapflow reads version \
             {CHECKPOINT_VERSION}"
        )));
    }
    let (body, sum) = bytes.split_at(bytes.len() - 8);
    if fnv1a(body) != u64::from_le_bytes(sum.try_into().unwrap()) {
        return Err(refused(
            "checksum mismatch: the file is truncated or damaged".into(),
        ));
    }
    let mut d = Dec::new(&body[12..]);
    let read = |d: &mut Dec| -> Result<Checkpoint, CodecError> {
        let c = Checkpoint {
            heapflow_version: d.str()?,
            scene_yaml: d.str()?,
            every_s: d.f64()?,
            index: d.u64()?,
            grains_at_start: d.u64()?,
            bag: BagPosition {
                messages: d.u64()?,
                mcap_bytes: d.u64()?,
                chunk_breaks: d.seq(|d| d.u64())?,
            },
            tier: d.bytes()?.to_vec(),
        };
        d.end()?;
        Ok(c)
    };
    let c = read(&mut d).map_err(|e| refused(format!("malformed: {e}")))?;
    let ours = env!("CARGO_PKG_VERSION");
    if c.heapflow_version != ours {
        return Err(refused(format!(
            "written by heapflow {}, this is heapflow {ours}; resume it with the heapflow \
             that wrote it",
            c.heapflow_version
        )));
    }
    Ok(c)
}

/// The settling checkpoint of the pile file `pile` (`heapflow pile --checkpoint-every`):
/// `PILE.settling` beside it.
pub fn settling_path(pile: &Path) -> PathBuf {
    let mut name = pile.file_name().unwrap_or_default().to_os_string();
    name.push(".settling");
    pile.with_file_name(name)
}

/// Writes `c` as the checkpoint of `dir`, atomically (beside, synced, renamed over,
/// directory synced); returns its size [bytes].
pub fn write(dir: &Path, c: &Checkpoint) -> Result<usize, CheckpointError> {
    write_at(&path_in(dir), c)
}

/// Writes `c` to the file `target`, atomically, as [`write`] does; returns its size
/// [bytes].
pub fn write_at(target: &Path, c: &Checkpoint) -> Result<usize, CheckpointError> {
    let target = target.to_path_buf();
    let bytes = encode(c);
    crate::io::atomic::write_file(&target, &bytes, crate::io::atomic::Replace::Allow).map_err(
        |source| CheckpointError::Io {
            path: target.clone(),
            source,
        },
    )?;
    Ok(bytes.len())
}

/// Reads the checkpoint of `dir`.
pub fn read(dir: &Path) -> Result<Checkpoint, CheckpointError> {
    read_at(&path_in(dir))
}

/// Reads the checkpoint file `path`.
pub fn read_at(path: &Path) -> Result<Checkpoint, CheckpointError> {
    let path = path.to_path_buf();
    let bytes = fs::read(&path).map_err(|source| CheckpointError::Io {
        path: path.clone(),
        source,
    })?;
    decode(&path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Checkpoint {
        Checkpoint {
            heapflow_version: env!("CARGO_PKG_VERSION").into(),
            scene_yaml: "heapflow_sim:\n  ros__parameters:\n    seed: 3\n".into(),
            every_s: 0.25,
            index: 2,
            grains_at_start: 1234,
            bag: BagPosition {
                messages: 77,
                mcap_bytes: 4096,
                chunk_breaks: vec![40, 77],
            },
            tier: vec![1, 2, 3, 250],
        }
    }

    #[test]
    fn round_trip_and_every_damage_is_refused() {
        let c = sample();
        let bytes = encode(&c);
        let p = Path::new("x/heapflow-checkpoint.bin");
        assert_eq!(decode(p, &bytes).unwrap(), c);
        let why = |b: &[u8]| decode(p, b).unwrap_err().to_string();
        assert!(why(&bytes[..bytes.len() - 1]).contains("checksum"));
        assert!(why(&bytes[..5]).contains("magic"));
        for at in [12, bytes.len() / 2, bytes.len() - 9] {
            let mut b = bytes.clone();
            b[at] ^= 0x10;
            let e = why(&b);
            assert!(
                e.contains("checksum") && e.contains("x/heapflow"),
                "{at}: {e}"
            );
        }
        let mut b = bytes.clone();
        b[8] = 9;
        assert!(why(&b).contains("format version 9"));
        let other = encode(&Checkpoint {
            heapflow_version: "0.0.9".into(),
            ..c
        });
        assert!(why(&other).contains("written by heapflow 0.0.9"));
    }
}
