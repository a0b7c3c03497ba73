//! Saved piles: the grains and their contact history in a small binary file, so that
//! vibration runs start from a settled pile without settling it again (and, later,
//! checkpoints of long runs).
//!
//! Layout (little-endian): magic `HFPILE01`, dimension (u32), the fingerprint (the scene
//! keys the pile depends on, as text pairs), the grains (id, kind, diameter, position,
//! velocity, angular velocity, force, torque: velocity Verlet needs the forces of the
//! state to take its next step), the contact history (pair key, u), and an FNV-1a hash
//! of everything before it, so truncated or damaged files are refused instead of
//! loading a different pile.

use super::codec::fnv1a;
use super::dim::Dim;
use super::grains::{GrainInit, Grains, Kind};
use super::neighbours::HistoryEntry;
use super::world::World;
use std::path::Path;

const MAGIC: &[u8; 8] = b"HFPILE01";

/// Why a saved pile could not be written or used.
#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    /// Reading or writing the file failed.
    #[error("pile file {path}: {error}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        error: std::io::Error,
    },
    /// The file is not a heapflow pile, or is damaged.
    #[error("pile file {path}: {message}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// The pile was made for a scene that differs in a key the pile depends on.
    #[error(
        "pile file {path} was made with scene key `{key}` = {saved}, this scene has {scene}; \
         build a new pile for this scene"
    )]
    Mismatch {
        /// The file.
        path: String,
        /// The differing key.
        key: String,
        /// Its value in the file.
        saved: String,
        /// Its value in the scene.
        scene: String,
    },
}

struct Out(Vec<u8>);
impl Out {
    fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn str(&mut self, s: &str) {
        self.u32(s.len() as u32);
        self.0.extend_from_slice(s.as_bytes());
    }
}

struct In<'a> {
    b: &'a [u8],
    at: usize,
    path: &'a str,
}
impl<'a> In<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], SnapshotError> {
        if n > self.b.len() - self.at {
            return Err(SnapshotError::Format {
                path: self.path.into(),
                message: format!("truncated at byte {}", self.at),
            });
        }
        let s = &self.b[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    /// A count of records of at least `each` bytes, refused (before anything is
    /// allocated for them) when the bytes left cannot hold that many.
    fn count(&mut self, n: u64, each: usize, what: &str) -> Result<usize, SnapshotError> {
        let room = (self.b.len() - self.at) / each;
        if n > room as u64 {
            return Err(SnapshotError::Format {
                path: self.path.into(),
                message: format!(
                    "byte {}: the file says {n} {what}, its {} bytes left hold at most {room}",
                    self.at,
                    self.b.len() - self.at
                ),
            });
        }
        Ok(n as usize)
    }
    fn u8(&mut self) -> Result<u8, SnapshotError> {
        Ok(self.take(1)?[0])
    }
    fn u32(&mut self) -> Result<u32, SnapshotError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap()))
    }
    fn u64(&mut self) -> Result<u64, SnapshotError> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().unwrap()))
    }
    fn f64(&mut self) -> Result<f64, SnapshotError> {
        Ok(f64::from_le_bytes(self.take(8)?.try_into().unwrap()))
    }
    fn str(&mut self) -> Result<String, SnapshotError> {
        let n = self.u32()? as usize;
        String::from_utf8(self.take(n)?.to_vec()).map_err(|_| SnapshotError::Format {
            path: self.path.into(),
            message: "a text field is not UTF-8".into(),
        })
    }
}

fn put_v<D: Dim>(o: &mut Out, v: &D::V) {
    let c = D::xyz(v);
    o.f64(c[0]);
    if D::D == 3 {
        o.f64(c[1]);
    }
    o.f64(c[2]);
}

fn get_v<D: Dim>(i: &mut In) -> Result<D::V, SnapshotError> {
    let x = i.f64()?;
    let y = if D::D == 3 { i.f64()? } else { 0.0 };
    let z = i.f64()?;
    Ok(D::vec(x, y, z))
}

/// The pile file's bytes: the world's grains and contact history with the scene
/// fingerprint (the caller writes them, `crate::io::atomic`).
pub fn encode<D: Dim>(w: &World<D>, fingerprint: &[(String, String)]) -> Vec<u8> {
    // A deferred kick would save velocities half a step behind.
    assert!(
        !w.kick_pending(),
        "a world is saved with its velocities whole (World::sync_kick)"
    );
    let g = &w.grains;
    let mut o = Out(Vec::new());
    o.0.extend_from_slice(MAGIC);
    o.u32(D::D as u32);
    o.u32(fingerprint.len() as u32);
    for (k, v) in fingerprint {
        o.str(k);
        o.str(v);
    }
    o.u64(g.len() as u64);
    for i in 0..g.len() {
        o.u32(g.id[i]);
        let kind = if i < g.n_static {
            g.static_kind[i]
        } else {
            Kind::Free
        };
        o.u8(match kind {
            Kind::Free => 0,
            Kind::Base => 1,
            Kind::Fixed => 2,
        });
        o.f64(2.0 * g.radius[i]);
        put_v::<D>(
            &mut o,
            if i < g.n_static {
                &g.home[i]
            } else {
                &g.pos[i]
            },
        );
        put_v::<D>(&mut o, &g.vel[i]);
        put_w::<D>(&mut o, &g.omega[i]);
        put_v::<D>(&mut o, &g.force[i]);
        put_w::<D>(&mut o, &g.torque[i]);
    }
    let hist = w.nlist.extract_history(g);
    o.u64(hist.len() as u64);
    for h in &hist {
        o.u64(h.key);
        put_v::<D>(&mut o, &h.u);
    }
    let sum = fnv1a(&o.0);
    o.u64(sum);
    o.0
}

fn put_w<D: Dim>(o: &mut Out, w: &D::W) {
    let c = omega_components::<D>(w);
    if D::D == 3 {
        o.f64(c[0]);
        o.f64(c[1]);
        o.f64(c[2]);
    } else {
        o.f64(c[1]);
    }
}

fn get_w<D: Dim>(i: &mut In) -> Result<D::W, SnapshotError> {
    Ok(if D::D == 3 {
        let (a, b, c) = (i.f64()?, i.f64()?, i.f64()?);
        D::ang(a, b, c)
    } else {
        D::ang(0.0, i.f64()?, 0.0)
    })
}

/// Components (wx, wy, wz) of an angular velocity; only wy is non-zero in 2D.
fn omega_components<D: Dim>(w: &D::W) -> [f64; 3] {
    // D::W is f64 (about y) in 2D and a 3-vector in 3D; D::ang builds it from components,
    // so probe it with unit components to read them back without knowing the type.
    let ex = D::ang(1.0, 0.0, 0.0);
    let ey = D::ang(0.0, 1.0, 0.0);
    let ez = D::ang(0.0, 0.0, 1.0);
    use super::dim::Quantity;
    [w.dot(&ex), w.dot(&ey), w.dot(&ez)]
}

/// Reads a saved pile, refusing one whose fingerprint differs from `fingerprint`.
pub fn load<D: Dim>(
    path: &Path,
    fingerprint: &[(String, String)],
) -> Result<(Grains<D>, Vec<HistoryEntry<D>>), SnapshotError> {
    let p = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| SnapshotError::Io {
        path: p.clone(),
        error: e,
    })?;
    let bad = |m: &str| SnapshotError::Format {
        path: p.clone(),
        message: m.to_string(),
    };
    if bytes.len() < 16 || &bytes[..8] != MAGIC {
        return Err(bad("not a heapflow pile file (wrong magic)"));
    }
    let body = &bytes[..bytes.len() - 8];
    let sum = u64::from_le_bytes(bytes[bytes.len() - 8..].try_into().unwrap());
    if fnv1a(body) != sum {
        return Err(bad("checksum mismatch: the file is truncated or damaged"));
    }
    let mut i = In {
        b: body,
        at: 8,
        path: &p,
    };
    let dim = i.u32()?;
    if dim as usize != D::D {
        return Err(SnapshotError::Mismatch {
            path: p.clone(),
            key: "dimension".into(),
            saved: dim.to_string(),
            scene: D::D.to_string(),
        });
    }
    let nf = i.u32()?;
    let nf = i.count(nf.into(), 8, "fingerprint keys")?;
    let mut saved = Vec::with_capacity(nf);
    for _ in 0..nf {
        saved.push((i.str()?, i.str()?));
    }
    for (k, v) in fingerprint {
        let s = saved
            .iter()
            .find(|(sk, _)| sk == k)
            .map(|(_, sv)| sv.clone());
        if s.as_deref() != Some(v.as_str()) {
            return Err(SnapshotError::Mismatch {
                path: p.clone(),
                key: k.clone(),
                saved: s.unwrap_or_else(|| "(absent)".into()),
                scene: v.clone(),
            });
        }
    }
    // id, kind, diameter, then position, velocity, force (D floats each), angular
    // velocity and torque (1 float in 2D, 3 in 3D).
    let w_len = if D::D == 3 { 3 } else { 1 };
    let n = i.u64()?;
    let n = i.count(n, 13 + 8 * (3 * D::D + 2 * w_len), "grains")?;
    let mut init = Vec::with_capacity(n);
    let mut forces = Vec::with_capacity(n);
    for _ in 0..n {
        let id = i.u32()?;
        let kind = match i.u8()? {
            0 => Kind::Free,
            1 => Kind::Base,
            2 => Kind::Fixed,
            _ => return Err(bad("unknown grain kind")),
        };
        let diameter = i.f64()?;
        let pos = get_v::<D>(&mut i)?;
        let vel = get_v::<D>(&mut i)?;
        let omega = get_w::<D>(&mut i)?;
        forces.push((get_v::<D>(&mut i)?, get_w::<D>(&mut i)?));
        init.push(GrainInit {
            id,
            pos,
            vel,
            omega,
            diameter,
            kind,
        });
    }
    let nh = i.u64()?;
    let nh = i.count(nh, 8 + 8 * D::D, "contact history entries")?;
    let mut hist = Vec::with_capacity(nh);
    for _ in 0..nh {
        let key = i.u64()?;
        let u = get_v::<D>(&mut i)?;
        hist.push(HistoryEntry { key, u });
    }
    if i.at != body.len() {
        return Err(bad("trailing bytes after the contact history"));
    }
    let mut grains = Grains::new(&init);
    if grains.id.iter().zip(&init).any(|(id, gi)| *id != gi.id) {
        return Err(bad("static grains are not stored first"));
    }
    for (k, (f, t)) in forces.into_iter().enumerate() {
        grains.force[k] = f;
        grains.torque[k] = t;
    }
    grains.check().map_err(|m| bad(&m))?;
    Ok((grains, hist))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::dim::Dim2;

    /// A 2D pile file of `grains` (id, diameter, x), with a checksum that matches,
    /// its counts as given (`nkeys` fingerprint keys of which one is written, `n`
    /// grains).
    fn crafted(nkeys: u32, n: u64, grains: &[(u32, f64, f64)]) -> Vec<u8> {
        let mut o = Out(Vec::new());
        o.0.extend_from_slice(MAGIC);
        o.u32(2);
        o.u32(nkeys);
        o.str("seed");
        o.str("3");
        o.u64(n);
        for &(id, d, x) in grains {
            o.u32(id);
            o.u8(0);
            o.f64(d);
            // position (x, z), velocity, angular velocity, force, torque
            for v in [x, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0] {
                o.f64(v);
            }
        }
        o.u64(0);
        let sum = fnv1a(&o.0);
        o.u64(sum);
        o.0
    }

    fn load_bytes(bytes: &[u8]) -> Result<usize, String> {
        let dir = std::env::temp_dir().join(format!("heapflow-snap-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(format!("{:016x}.hfpile", fnv1a(bytes)));
        std::fs::write(&p, bytes).unwrap();
        let r = load::<Dim2>(&p, &[("seed".into(), "3".into())]);
        let _ = std::fs::remove_file(&p);
        r.map(|(g, _)| g.len()).map_err(|e| e.to_string())
    }

    #[test]
    fn crafted_pile_files_with_valid_checksums_are_refused_before_allocating() {
        let two = [(1, 1.0, 0.0), (2, 1.0, 2.0)];
        assert_eq!(load_bytes(&crafted(1, 2, &two)), Ok(2));
        let why = |b: Vec<u8>| load_bytes(&b).unwrap_err();
        let e = why(crafted(u32::MAX, 2, &two));
        assert!(e.contains("4294967295 fingerprint keys"), "{e}");
        for n in [4_000_000_000, 1 << 62, u64::MAX] {
            let e = why(crafted(1, n, &two));
            assert!(e.contains(&format!("{n} grains")), "{e}");
        }
        for d in [-1.0, 0.0, f64::NAN, f64::INFINITY] {
            let e = why(crafted(1, 2, &[(1, 1.0, 0.0), (2, d, 2.0)]));
            assert!(e.contains(&format!("diameter {d}")), "{e}");
        }
        let e = why(crafted(1, 2, &[(7, 1.0, 0.0), (7, 1.0, 2.0)]));
        assert!(e.contains("grain id 7 is used twice"), "{e}");
        let e = why(crafted(1, 2, &[(1, 1.0, f64::INFINITY), (2, 1.0, 2.0)]));
        assert!(e.contains("position that is not finite"), "{e}");
    }
}
