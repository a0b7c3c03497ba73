//! The settled-pile cache on disk: piles keyed by a hash of the scene keys that shape
//! them, shared by bench, tradeoff, compare-tiers and campaigns, written atomically.

use crate::dem::dim::Dim;
use crate::io::atomic::{Replace, write_file};
use crate::scene::Scene;
use crate::tier::core::{Quiet, Start};
use crate::tier::dem::{Simulation, pile_fingerprint};
use anyhow::{Context as _, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// FNV-1a of (key, value) pairs: stable across runs and platforms (std's hasher is not).
fn fnv<'a>(pairs: impl IntoIterator<Item = &'a (String, String)>) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for (k, v) in pairs {
        for b in k.bytes().chain([b'=']).chain(v.bytes()).chain([b'\n']) {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

/// The cache file of a scene's settled pile: its name is a hash of the pile
/// fingerprint (every key the pile depends on), so any change to those settles anew.
pub fn pile_cache_path(scene: &Scene, cache_dir: &Path) -> PathBuf {
    pile_cache_path_with(scene, cache_dir, &[])
}

/// [`pile_cache_path`] with `extra` (key, value) pairs hashed in as well: for callers
/// whose piles depend on more than the fingerprint (`heapflow tradeoff` settles each
/// time step's pile with that step). The pile file still carries the plain fingerprint,
/// so it loads into any scene that agrees on it.
pub fn pile_cache_path_with(
    scene: &Scene,
    cache_dir: &Path,
    extra: &[(String, String)],
) -> PathBuf {
    let h = fnv(pile_fingerprint(scene).iter().chain(extra));
    cache_dir.join(format!("pile-{}d-{h:016x}.hfpile", scene.dimension))
}

/// The cache file of the state at the end of the vibration ramp (`--after-ramp`): it
/// depends on the pile and on every vibration and integrator key as well.
pub fn ramped_cache_path(scene: &Scene, cache_dir: &Path) -> PathBuf {
    let mut keys = pile_fingerprint(scene);
    keys.extend(
        scene
            .identity_params()
            .into_iter()
            .filter(|(k, _)| k.starts_with("vibration.") || k.starts_with("integrator."))
            .map(|(k, v)| (k, v.to_string())),
    );
    let h = fnv(&keys);
    cache_dir.join(format!("ramped-{}d-{h:016x}.hfpile", scene.dimension))
}

/// Where a prepared simulation's pile came from.
#[derive(Clone, Debug)]
pub struct CachedPile {
    /// The pile file.
    pub path: PathBuf,
    /// Whether it was loaded from the cache (else settled now and saved).
    pub cached: bool,
    /// [s] wall time of settling it, when known: measured now, or read from the
    /// `<pile>.json` note written beside it when it was settled (piles cached before
    /// those notes existed have none).
    pub settle_wall_s: Option<f64>,
    /// [s] simulated settling time, when known (as `settle_wall_s`).
    pub settle_sim_s: Option<f64>,
}

/// What the note beside a cached pile records about its settling.
#[derive(Serialize, serde::Deserialize)]
struct SettleNote {
    settle_wall_s: f64,
    settle_sim_s: f64,
    threads: usize,
}

fn note_path(pile: &Path) -> PathBuf {
    let mut s = pile.as_os_str().to_os_string();
    s.push(".json");
    PathBuf::from(s)
}

/// Prepares `scene` from its pile cached at `pile`, settling it (and saving it there,
/// with a note of the settling time) when it is not cached yet. `origin` names the
/// scene in messages. Run inside the thread pool the caller times with.
pub fn prepare_cached<D: Dim>(
    scene: &Scene,
    origin: &str,
    pile: &Path,
) -> Result<(Simulation<D>, CachedPile)> {
    if pile.is_file() {
        let sim = Simulation::<D>::prepare(scene, Start::from_pile(Some(pile)), &mut Quiet)
            .with_context(|| format!("loading the cached pile {}", pile.display()))?;
        let note: Option<SettleNote> = std::fs::read(note_path(pile))
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok());
        return Ok((
            sim,
            CachedPile {
                path: pile.to_path_buf(),
                cached: true,
                settle_wall_s: note.as_ref().map(|n| n.settle_wall_s),
                settle_sim_s: note.as_ref().map(|n| n.settle_sim_s),
            },
        ));
    }
    eprintln!(
        "settling the pile of {origin} once (cached as {})",
        pile.display()
    );
    let t0 = Instant::now();
    let sim = Simulation::<D>::prepare(scene, Start::from_pile(None), &mut Quiet)
        .with_context(|| format!("settling the pile of {origin}"))?;
    let wall = t0.elapsed().as_secs_f64();
    let sim_s = sim
        .settled
        .as_ref()
        .map_or(0.0, |r| r.time * sim.units.time_s);
    let dir = pile.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    // Whole or not at all, so a killed run never leaves half a pile; the note first,
    // so that a pile in the cache has its note. The cache owns its entries.
    let note = SettleNote {
        settle_wall_s: wall,
        settle_sim_s: sim_s,
        threads: rayon::current_num_threads(),
    };
    let note_bytes = serde_json::to_vec(&note).expect("plain JSON");
    let note = note_path(pile);
    write_file(&note, &note_bytes, Replace::Allow)
        .with_context(|| format!("writing {}", note.display()))?;
    sim.save_pile(pile, Replace::Allow)?;
    Ok((
        sim,
        CachedPile {
            path: pile.to_path_buf(),
            cached: false,
            settle_wall_s: Some(wall),
            settle_sim_s: Some(sim_s),
        },
    ))
}

/// The default cache directory: `$HEAPFLOW_CACHE_DIR`, else `$XDG_CACHE_HOME/heapflow`,
/// else `~/.cache/heapflow`, else `.heapflow-cache`.
pub fn default_cache_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("HEAPFLOW_CACHE_DIR") {
        return PathBuf::from(d);
    }
    if let Some(d) = std::env::var_os("XDG_CACHE_HOME") {
        return PathBuf::from(d).join("heapflow");
    }
    if let Some(d) = std::env::var_os("HOME") {
        return PathBuf::from(d).join(".cache").join("heapflow");
    }
    PathBuf::from(".heapflow-cache")
}

/// Writes `bytes` as the cache entry `path` in `dir` (created if need be), whole or
/// not at all, replacing an entry already there.
pub(crate) fn save_atomically(dir: &Path, path: &Path, bytes: &[u8]) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    write_file(path, bytes, Replace::Allow).with_context(|| format!("writing {}", path.display()))
}
