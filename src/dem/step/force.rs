//! Stage 3: contact forces, in fixed blocks of consecutive grains run in parallel.
//!
//! The store is in spatial order ([`crate::dem::layout`]), so a block of consecutive
//! grains is a compact region and most of its pairs lie inside it. Each block sweeps
//! its near pairs (those of its rows within the near list's thin skin,
//! [`crate::dem::neighbours::NearList`], taken afresh from the rows when stale) twice: a
//! branch-free filter for those that touch or still carry history, then the contact law
//! on those in batches, adding each force to both grains when both are in the block;
//! the share of a partner in an earlier block (partners are lower) is kept aside, and
//! added afterwards, block by block in pair order. A block writes only its own grains,
//! pairs, candidates and aside list: no atomics, no locks, no per-pair force scratch.
//! The blocks are fixed by the store (`World::force_block` grains each), not by the
//! threads, so the sums are the same for any number of threads.

use crate::dem::contact::{PairForce, PairIn, evaluate_lanes};
use crate::dem::dim::{Dim, Quantity};
use crate::dem::grains::Kind;
use crate::dem::neighbours::max_moved2;
use crate::dem::world::{Aside, BlockScratch, BlowUp, BlowUpKind, World};
use crate::par::team::Disjoint;

/// Computes `grains.force` and `grains.torque` for the current positions and advances
/// the contact history. Fails when an overlap exceeds the limit.
pub fn compute<D: Dim>(w: &mut World<D>) -> Result<(), BlowUp> {
    let n = w.grains.len();
    let block = w.force_block.max(1);
    let nb = n.div_ceil(block);
    let first = &w.nlist.first;
    let np = w.nlist.partner.len();
    assert!(first.len() == n + 1 && w.nlist.history.len() == np && w.nlist.live.len() == np);
    assert!(first[n] as usize == np);
    // The near pairs are taken afresh from the whole list when stale; with the thin skin
    // off, every step filters the whole list.
    let near = if w.near.skin <= 0.0 {
        Near::Off
    } else if w.state.near_stale || w.blocks.len() != nb {
        Near::Rebuild {
            skin: w.near.skin,
            margin: w.nlist.base_margin,
        }
    } else {
        Near::Use
    };
    w.blocks.resize_with(nb, BlockScratch::default);
    let (history, live) = (
        Disjoint::new(&mut w.nlist.history),
        Disjoint::new(&mut w.nlist.live),
    );
    // A near build records the positions it was taken at, and how far the free grains
    // had moved since the Verlet build, block by block.
    let verlet_at = w.nlist.build_positions(n);
    let rebuilding = matches!(near, Near::Rebuild { .. });
    let near_at = Disjoint::new(if rebuilding {
        w.near.positions_for_build(n)
    } else {
        &mut []
    });
    // The shares kept aside are added by each block for its grains when the blocks run
    // in parallel, which needs them grouped by block; on one thread, in one pass. The
    // sums are the same either way.
    let group_asides = super::shares_blocks(nb);
    let sweep = Sweep {
        group_asides,
        reset: std::mem::take(&mut w.state.forces_reset),
        near,
        n_static: w.grains.n_static,
        home: &w.grains.home,
        dt: w.dt,
        law: w.law,
        gravity: w.gravity,
        n,
        block,
        first,
        partner: &w.nlist.partner,
        pos: &w.grains.pos,
        vel: &w.grains.vel,
        omega: &w.grains.omega,
        radius: &w.grains.radius,
        mass: &w.grains.mass,
        near_at,
        verlet_at,
        history,
        live,
        force: Disjoint::new(&mut w.grains.force),
        torque: Disjoint::new(&mut w.grains.torque),
    };
    let pick = |a: BlockOut, b: BlockOut| {
        let worst = if b.worst.0 > a.worst.0 || (b.worst.0 == a.worst.0 && b.worst.1 < a.worst.1) {
            b.worst
        } else {
            a.worst
        };
        BlockOut {
            worst,
            drift2: a.drift2.max(b.drift2),
        }
    };
    let none = BlockOut {
        worst: (0.0, usize::MAX),
        drift2: 0.0,
    };
    let blocks = &mut w.blocks[..nb];
    let verlet_known = verlet_at.is_some();
    let scratch = Disjoint::new(blocks);
    let out = super::over_force_blocks(
        nb,
        &mut w.costs.force,
        // SAFETY: block b takes scratch b only, and each block runs once.
        |b| sweep.block(b, unsafe { scratch.at(b) }),
        none,
        pick,
    );
    // The shares kept aside, per grain in block order and, within a block, pair order;
    // each block gathers the shares for its grains from the later blocks. Then the
    // forces on the base are whole, and the base's power on the grains (its grains'
    // forces, less their own weight, against their velocity) is summed block by block
    // for the energy balance of the checks.
    let (force, torque) = (
        Disjoint::new(&mut w.grains.force),
        Disjoint::new(&mut w.grains.torque),
    );
    let (n0, gravity) = (w.grains.n_static, w.gravity);
    let (mass, vel) = (&w.grains.mass, &w.grains.vel);
    let blocks = &w.blocks[..nb];
    let add = |a: &Aside<D>| {
        // SAFETY: a share is for a grain of an earlier block, which only the task of
        // that block writes (or the only task, on one thread).
        unsafe {
            *force.at(a.j as usize) -= a.force;
            *torque.at(a.j as usize) += a.torque;
        }
    };
    let kind = &w.grains.static_kind;
    let power = |c: usize| {
        let mut p = 0.0;
        for i in c * block..((c + 1) * block).min(n0) {
            // Only the base moves: a fixed grain's velocity is zero, and a ghost's (a
            // decomposed world's copy of another rank's grain) is not the base's.
            if kind[i] != Kind::Base {
                continue;
            }
            // SAFETY: block c's grains, which no other task writes now.
            p -= (unsafe { *force.at(i) } - gravity * mass[i]).dot(&vel[i]);
        }
        p
    };
    w.state.base_power_now = if group_asides {
        super::over_force_blocks(
            nb,
            &mut w.costs.gather,
            |c| {
                for out in &blocks[c + 1..] {
                    let r = out.aside_first[c] as usize..out.aside_first[c + 1] as usize;
                    out.aside[r].iter().for_each(add);
                }
                power(c)
            },
            0.0,
            |a, b| a + b,
        )
    } else {
        blocks.iter().flat_map(|out| &out.aside).for_each(add);
        (0..nb).map(power).fold(0.0, |a, b| a + b)
    };
    if rebuilding {
        let stamp = super::neighbour::near_stamp(w);
        w.near.built(stamp, verlet_known.then_some(out.drift2));
        w.state.near_stale = false;
    }
    finish(w, out.worst.0, out.worst.1)
}

/// Re-indexes the blocks' near pairs after the neighbour list dropped the grains flagged
/// in `remove` (and their pairs), and re-splits them over the blocks of the smaller
/// store: they stay current.
pub(crate) fn near_after_removal<D: Dim>(w: &mut World<D>, remove: &[bool]) {
    let maps = w.nlist.removal_maps();
    let block = w.force_block.max(1);
    // Blocks before the first moved row keep their pairs as they are; the later ones are
    // re-indexed and re-split (a kept grain's new index is at least that row).
    let fb = maps.first_row / block;
    let mut all = std::mem::take(&mut w.near_scratch);
    all.clear();
    for b in w.blocks.iter().skip(fb) {
        for &(i, k) in &b.near {
            let k = maps.pair(k);
            // A kept pair has both grains kept.
            if k != u32::MAX {
                all.push((maps.grain(i), k));
            }
        }
    }
    let nb = w.grains.len().div_ceil(block);
    w.blocks.resize_with(nb, BlockScratch::default);
    for b in w.blocks.iter_mut().skip(fb) {
        b.near.clear();
    }
    for &(i, k) in &all {
        w.blocks[i as usize / block].near.push((i, k));
    }
    w.near_scratch = all;
    let stamp = super::neighbour::near_stamp(w);
    w.near.after_removal(remove, stamp);
}

/// Asks the cache for the line holding `*p` (a hint: no effect on results).
#[inline(always)]
fn prefetch<T>(p: *const T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch never faults, whatever the address.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(p.cast());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// Pairs per batch of the contact law.
const LANES: usize = 8;

/// How a block finds the pairs to look at.
#[derive(Clone, Copy)]
enum Near {
    /// Every pair of the list.
    Off,
    /// The block's near pairs, still current.
    Use,
    /// Every pair, keeping those within `skin` [d] as the new near pairs (`margin` [d]:
    /// the drive's reach, added for static partners, which are measured from their rest
    /// positions).
    Rebuild { skin: f64, margin: f64 },
}

/// What every block reads, and the arrays whose own ranges it writes.
struct Sweep<'a, D: Dim> {
    /// The forces already stand at gravity and the torques at zero (the half-step left
    /// them so).
    reset: bool,
    /// Group the shares kept aside by the partner's block (see `compute`).
    group_asides: bool,
    near: Near,
    n_static: usize,
    home: &'a [D::V],
    dt: f64,
    law: crate::dem::contact::ContactLaw,
    gravity: D::V,
    n: usize,
    block: usize,
    first: &'a [u32],
    partner: &'a [u32],
    pos: &'a [D::V],
    vel: &'a [D::V],
    omega: &'a [D::W],
    radius: &'a [f64],
    mass: &'a [f64],
    history: Disjoint<D::V>,
    live: Disjoint<u8>,
    force: Disjoint<D::V>,
    torque: Disjoint<D::W>,
    /// Where a near build records the positions it is taken at (empty otherwise).
    near_at: Disjoint<D::V>,
    /// The Verlet list's build positions, when they match the store.
    verlet_at: Option<&'a [D::V]>,
}

/// What a block reports.
#[derive(Clone, Copy)]
struct BlockOut {
    /// The largest overlap [d] and its pair.
    worst: (f64, usize),
    /// On a near build, the largest squared displacement of a free grain of the block
    /// since the Verlet build [d^2].
    drift2: f64,
}

// SAFETY: see `Disjoint`; the shared slices are only read.
unsafe impl<D: Dim> Sync for Sweep<'_, D> {}

impl<D: Dim> Sweep<'_, D> {
    /// Block `b`: gravity, then its pairs in list order. Per grain the sum runs:
    /// gravity, the pairs of the block in list order (as the row's grain or as the
    /// partner), then the shares of later blocks. Returns the largest overlap and its
    /// pair.
    ///
    /// The pairs are swept twice: first without branches, for those that touch or still
    /// carry history (a few in ten; a branch per pair would be mispredicted at random),
    /// then the contact law for those only, back to back.
    fn block(&self, b: usize, scratch: &mut BlockScratch<D>) -> BlockOut {
        let (b0, b1) = (b * self.block, ((b + 1) * self.block).min(self.n));
        let (pos, vel, omega, radius) = (self.pos, self.vel, self.omega, self.radius);
        let (force, torque) = (self.force.base(), self.torque.base());
        let (history, live) = (self.history.base(), self.live.base());
        let (p0, p1) = (self.first[b0] as usize, self.first[b1] as usize);
        let BlockScratch {
            aside,
            aside_first,
            aside_unsorted,
            cand,
            near,
        } = scratch;
        let unsorted = aside_unsorted;
        unsorted.clear();
        if cand.len() < p1 - p0 {
            cand.resize(p1 - p0, (0, 0));
        }
        if let Near::Rebuild { .. } = self.near
            && near.len() < p1 - p0
        {
            near.resize(p1 - p0, (0, 0));
        }
        let mut worst = (0.0f64, usize::MAX);
        let mut drift2 = 0.0f64;
        // SAFETY (all raw accesses below): force and torque are written at indices
        // b0..b1 only (i in the block; j < i < b1 in a half list, and checked against
        // b0), the near build's positions (n long when rebuilding) at b0..b1 only,
        // history and live at the block's pairs p0..p1 only, cand and near below
        // their length p1 - p0; the list is built over this store (checked in
        // `compute`), so every j < n, and home is read below n_static only.
        unsafe {
            if !self.reset {
                for i in b0..b1 {
                    *force.add(i) = self.gravity * self.mass[i];
                    *torque.add(i) = D::W::zero();
                }
            }
            let nc = match self.near {
                // The whole list as it stands: static partners where they are.
                Near::Off => filter_rows(self, b0..b1, 0.0, 0.0, pos, cand),
                Near::Rebuild { skin, margin } => {
                    let nn = filter_rows(self, b0..b1, skin, margin, self.home, near);
                    near.truncate(nn);
                    self.near_at.slice(b0..b1).copy_from_slice(&pos[b0..b1]);
                    if let Some(at) = self.verlet_at {
                        let free = b0.max(self.n_static)..b1.max(self.n_static);
                        drift2 = max_moved2(&pos[free.clone()], &at[free]);
                    }
                    touching(self, near, cand)
                }
                Near::Use => touching(self, near, cand),
            };
            // The law runs over batches of LANES pairs (see `evaluate_lanes`); the
            // results are then added in candidate order, as one pair at a time would.
            let cands = cand.get_unchecked(..nc);
            for (bi, batch) in cands.chunks(LANES).enumerate() {
                // The history and the partners' state of the next batch are scattered
                // over arrays larger than the cache; asking for them now overlaps
                // their fetch with this batch's law.
                let next = ((bi + 1) * LANES).min(nc);
                for &(_, k) in cands.get_unchecked(next..(next + LANES).min(nc)) {
                    let j = *self.partner.get_unchecked(k as usize) as usize;
                    prefetch(history.add(k as usize));
                    prefetch(vel.as_ptr().add(j));
                    prefetch(omega.as_ptr().add(j));
                }
                let mut input = [PairIn::<D>::apart(); LANES];
                let mut u = [D::V::zero(); LANES];
                let mut js = [0usize; LANES];
                for (l, &(i, k)) in batch.iter().enumerate() {
                    let (i, k) = (i as usize, k as usize);
                    let j = *self.partner.get_unchecked(k) as usize;
                    debug_assert!(j < self.n);
                    js[l] = j;
                    input[l] = PairIn {
                        dx: pos[i] - *pos.get_unchecked(j),
                        dv: vel[i] - *vel.get_unchecked(j),
                        ri: radius[i],
                        rj: *radius.get_unchecked(j),
                        wi: omega[i],
                        wj: *omega.get_unchecked(j),
                    };
                    u[l] = *history.add(k);
                }
                let out = evaluate_lanes::<D, LANES>(&self.law, &input, &mut u, self.dt);
                for (l, &(i, k)) in batch.iter().enumerate() {
                    let (i, k, j) = (i as usize, k as usize, js[l]);
                    let pf: &PairForce<D> = &out[l];
                    *history.add(k) = u[l];
                    *live.add(k) = u8::from(pf.touching);
                    if pf.touching {
                        *force.add(i) += pf.force;
                        *torque.add(i) += pf.torque_i;
                        if j >= b0 {
                            *force.add(j) -= pf.force;
                            *torque.add(j) += pf.torque_j;
                        } else {
                            unsorted.push(Aside {
                                j: j as u32,
                                force: pf.force,
                                torque: pf.torque_j,
                            });
                        }
                        if pf.overlap > worst.0 {
                            worst = (pf.overlap, k);
                        }
                    }
                }
            }
        }
        if self.group_asides {
            group_by_block(unsorted, self.block, b, aside, aside_first);
        } else {
            std::mem::swap(aside, unsorted);
        }
        BlockOut { worst, drift2 }
    }
}

/// Groups the shares `from` (for grains of blocks `0..b` of `block` grains) by block
/// into `to`, keeping their order within a block; `first` gets the groups' bounds.
fn group_by_block<D: Dim>(
    from: &[Aside<D>],
    block: usize,
    b: usize,
    to: &mut Vec<Aside<D>>,
    first: &mut Vec<u32>,
) {
    first.clear();
    first.resize(b + 2, 0);
    for a in from {
        first[a.j as usize / block + 2] += 1;
    }
    for c in 2..first.len() {
        first[c] += first[c - 1];
    }
    // first[c + 1] is now where block c's group starts; filling moves it to the end.
    to.clear();
    to.resize(
        from.len(),
        from.first().copied().unwrap_or(Aside {
            j: 0,
            force: D::V::zero(),
            torque: D::W::zero(),
        }),
    );
    for a in from {
        let c = a.j as usize / block + 1;
        to[first[c] as usize] = *a;
        first[c] += 1;
    }
    first.truncate(b + 1);
}

/// Keeps the pairs of rows `rows` whose gap is below `gap` [d], or that may carry
/// history, in `out` from index 0: their count. A static partner is measured from
/// `statics` with `margin` [d] added: from the base's rest position with the drive's
/// reach when taking the near pairs (the base moves every step, by at most its reach, so
/// that only the free grains' moves then count), from where it is otherwise. The grain
/// is kept with the pair: finding it again from the pair is a data-dependent loop (2D
/// bench: forces 1.72 s against 1.22 s).
///
/// SAFETY: the rows are rows of the sweep's list, `out` holds at least their pairs,
/// `statics` at least the static grains.
#[inline(always)]
unsafe fn filter_rows<D: Dim>(
    s: &Sweep<'_, D>,
    rows: std::ops::Range<usize>,
    gap: f64,
    margin: f64,
    statics: &[D::V],
    out: &mut [(u32, u32)],
) -> usize {
    let (pos, radius, live) = (s.pos, s.radius, s.live.base());
    let mut n = 0usize;
    for i in rows {
        let (pi, ri) = (pos[i], radius[i] + gap);
        for k in s.first[i] as usize..s.first[i + 1] as usize {
            // SAFETY: as the caller promises.
            unsafe {
                let j = *s.partner.get_unchecked(k) as usize;
                let fixed = j < s.n_static;
                let pj = if fixed {
                    *statics.get_unchecked(j)
                } else {
                    *pos.get_unchecked(j)
                };
                let rs = ri + *radius.get_unchecked(j) + if fixed { margin } else { 0.0 };
                let d2 = (pi - pj).norm2();
                let look = (d2 < rs * rs) | (*live.add(k) != 0);
                *out.get_unchecked_mut(n) = (i as u32, k as u32);
                n += usize::from(look);
            }
        }
    }
    n
}

/// Keeps the pairs of `from` that touch or may carry history, in `out` from index 0:
/// their count.
///
/// SAFETY: every pair of `from` is a pair of the sweep's list, `out` is at least as long.
#[inline(always)]
unsafe fn touching<D: Dim>(s: &Sweep<'_, D>, from: &[(u32, u32)], out: &mut [(u32, u32)]) -> usize {
    let (pos, radius, live) = (s.pos, s.radius, s.live.base());
    let mut n = 0usize;
    for &(i, k) in from {
        // SAFETY: as the caller promises.
        unsafe {
            let j = *s.partner.get_unchecked(k as usize) as usize;
            let i = i as usize;
            let rs = *radius.get_unchecked(i) + *radius.get_unchecked(j);
            let d2 = (*pos.get_unchecked(i) - *pos.get_unchecked(j)).norm2();
            let look = (d2 < rs * rs) | (*live.add(k as usize) != 0);
            *out.get_unchecked_mut(n) = (i as u32, k);
            n += usize::from(look);
        }
    }
    n
}

/// Records the largest overlap and stops the run when it exceeds the limit.
fn finish<D: Dim>(w: &mut World<D>, max_overlap: f64, worst: usize) -> Result<(), BlowUp> {
    w.last_max_overlap = max_overlap;
    if max_overlap > w.limits.max_overlap {
        let k = worst;
        let i = w.nlist.first.partition_point(|&f| f as usize <= k) - 1;
        let j = w.nlist.partner[k] as usize;
        // Name the free grain (the base cannot be at fault for moving as told).
        let (a, b) = if i < w.grains.n_static {
            (j, i)
        } else {
            (i, j)
        };
        return Err(BlowUp {
            step: w.steps,
            time: w.time,
            grain: Some(w.grains.id[a]),
            position: Some(D::xyz(&w.grains.pos[a])),
            kind: BlowUpKind::Overlap {
                overlap: max_overlap,
                other: w.grains.id[b],
            },
        });
    }
    Ok(())
}
