//! Spatial order of the grain store. The free grains are kept sorted along a Morton
//! (Z-order) curve over cells of one diameter, so that grains near in space are near in
//! memory: a pair's partner is then mostly in cache, and a run of consecutive grains is
//! a compact region of space. The force stage relies on the second property (it runs
//! fixed blocks of consecutive grains in parallel and only pairs between blocks need a
//! second pass).
//!
//! The order depends only on the positions and the stable ids (ties), never on the
//! order the store had before, and the step pipeline re-sorts on a fixed schedule of
//! step counts: two runs in the same state stay in the same layout whatever their
//! history of neighbour rebuilds (a saved pile resumes bit for bit).

use super::dim::Dim;
use super::grains::Grains;

/// Edge of a sorting cell [d].
const CELL: f64 = 1.0;

/// Spreads the low 21 bits of `x` to every third bit.
fn spread3(x: u64) -> u64 {
    let mut x = x & 0x1f_ffff;
    x = (x | (x << 32)) & 0x1f_0000_0000_ffff;
    x = (x | (x << 16)) & 0x1f_0000_ff00_00ff;
    x = (x | (x << 8)) & 0x100f_00f0_0f00_f00f;
    x = (x | (x << 4)) & 0x10c3_0c30_c30c_30c3;
    x = (x | (x << 2)) & 0x1249_2492_4924_9249;
    x
}

/// Spreads the low 32 bits of `x` to every second bit.
fn spread2(x: u64) -> u64 {
    let mut x = x & 0xffff_ffff;
    x = (x | (x << 16)) & 0x0000_ffff_0000_ffff;
    x = (x | (x << 8)) & 0x00ff_00ff_00ff_00ff;
    x = (x | (x << 4)) & 0x0f0f_0f0f_0f0f_0f0f;
    x = (x | (x << 2)) & 0x3333_3333_3333_3333;
    x = (x | (x << 1)) & 0x5555_5555_5555_5555;
    x
}

/// Morton code of integer cell coordinates (the first `dims` of `c`).
fn morton(c: [u64; 3], dims: usize) -> u64 {
    if dims == 2 {
        spread2(c[0]) | (spread2(c[1]) << 1)
    } else {
        spread3(c[0]) | (spread3(c[1]) << 1) | (spread3(c[2]) << 2)
    }
}

/// Width of the rim ring whose grains are sorted last [d].
const RIM: f64 = 3.0;

/// The free grains' indices in Morton order of their cells (ties by id), or `None` when
/// the store is already in that order. With an `edge` [d] (the disk's radius), the
/// grains within `RIM` of it come after all others, in their own Morton order: they
/// are the ones that leave, and a removal moves only the store's tail after the first
/// grain removed (in the 3D bench pile a grain leaves every few steps).
pub fn spatial_order<D: Dim>(grains: &Grains<D>, edge: Option<f64>) -> Option<Vec<u32>> {
    let n0 = grains.n_static;
    let n = grains.len();
    if n - n0 < 2 {
        return None;
    }
    let mut lo = [f64::INFINITY; 3];
    for p in &grains.pos[n0..] {
        for (k, l) in lo.iter_mut().enumerate().take(D::D) {
            *l = l.min(D::comp(p, k));
        }
    }
    // A grain far away (or not finite: the checks stop the run) lands in the last cell.
    let max = if D::D == 2 {
        u32::MAX as f64
    } else {
        0x1f_ffff as f64
    };
    let inner2 = edge.map_or(f64::INFINITY, |e| (e - RIM).max(0.0).powi(2));
    let mut keys: Vec<(bool, u64, u32, u32)> = (n0..n)
        .map(|i| {
            let p = &grains.pos[i];
            let rim = D::radial2(p) > inner2;
            let mut c = [0u64; 3];
            for (k, ck) in c.iter_mut().enumerate().take(D::D) {
                let x = ((D::comp(p, k) - lo[k]) / CELL).floor();
                *ck = if x.is_nan() { max } else { x.clamp(0.0, max) } as u64;
            }
            (rim, morton(c, D::D), grains.id[i], i as u32)
        })
        .collect();
    let key = |k: &(bool, u64, u32, u32)| (k.0, k.1, k.2);
    if keys.windows(2).all(|w| key(&w[0]) < key(&w[1])) {
        return None;
    }
    keys.sort_unstable_by_key(key);
    Some(keys.into_iter().map(|(_, _, _, i)| i).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn morton_interleaves_the_bits() {
        assert_eq!(morton([1, 0, 0], 3), 0b001);
        assert_eq!(morton([0, 1, 0], 3), 0b010);
        assert_eq!(morton([0, 0, 1], 3), 0b100);
        assert_eq!(morton([3, 0, 0], 3), 0b001_001);
        assert_eq!(morton([0x1f_ffff, 0, 0], 3), 0x1249_2492_4924_9249);
        assert_eq!(morton([1, 1, 0], 2), 0b11);
        assert_eq!(morton([2, 0, 0], 2), 0b100);
        assert_eq!(morton([u32::MAX as u64, 0, 0], 2), 0x5555_5555_5555_5555);
    }
}
