//! Stage 3: contact forces, in fixed blocks of consecutive grains run in parallel.
//!
//! The store is in spatial order ([`crate::dem::layout`]), so a block of consecutive
//! grains is a compact region and most of its pairs lie inside it. Each block sweeps the
//! pairs of its grains' rows twice: a branch-free filter for those that touch or still
//! carry history, then the contact law on those, adding each force to both grains when
//! both are in the block; the share of a partner in a later block is kept aside, and
//! added afterwards, block by block in pair order. A block writes only its own grains,
//! pairs, candidates and aside list: no atomics, no locks, no per-pair force scratch.
//! The blocks are fixed by the store (`World::force_block` grains each), not by the
//! threads, so the sums are the same for any number of threads.

use crate::dem::contact::{PairForce, evaluate};
use crate::dem::dim::{Dim, Quantity};
use crate::dem::world::{Aside, BlockScratch, BlowUp, BlowUpKind, World};
use rayon::prelude::*;

/// Raw view of an array whose disjoint ranges the blocks write.
#[derive(Clone, Copy)]
struct Ptr<T>(*mut T);
// SAFETY: each block dereferences only the indices of its own grains and pairs, which
// no other block touches, and the arrays outlive the sweep.
unsafe impl<T> Send for Ptr<T> {}
unsafe impl<T> Sync for Ptr<T> {}

/// Computes `grains.force` and `grains.torque` for the current positions and advances
/// the contact history. Fails when an overlap exceeds the limit.
pub fn compute<D: Dim>(w: &mut World<D>) -> Result<(), BlowUp> {
    let n = w.grains.len();
    let block = w.force_block.max(1);
    let nb = n.div_ceil(block);
    w.blocks.resize_with(nb, BlockScratch::default);
    let first = &w.nlist.first;
    let np = w.nlist.partner.len();
    assert!(first.len() == n + 1 && w.nlist.history.len() == np && w.nlist.live.len() == np);
    assert!(first[n] as usize == np);
    let sweep = Sweep {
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
        history: Ptr(w.nlist.history.as_mut_ptr()),
        live: Ptr(w.nlist.live.as_mut_ptr()),
        force: Ptr(w.grains.force.as_mut_ptr()),
        torque: Ptr(w.grains.torque.as_mut_ptr()),
    };
    let pick = |a: (f64, usize), b: (f64, usize)| {
        if b.0 > a.0 || (b.0 == a.0 && b.1 < a.1) {
            b
        } else {
            a
        }
    };
    let blocks = &mut w.blocks[..nb];
    let worst = if nb < PARALLEL_BLOCKS || rayon::current_num_threads() == 1 {
        blocks
            .iter_mut()
            .enumerate()
            .map(|(b, out)| sweep.block(b, out))
            .fold((0.0, usize::MAX), pick)
    } else {
        blocks
            .par_iter_mut()
            .enumerate()
            .map(|(b, out)| sweep.block(b, out))
            .reduce(|| (0.0, usize::MAX), pick)
    };
    // The shares kept aside, in block order and, within a block, pair order.
    let (force, torque) = (&mut w.grains.force, &mut w.grains.torque);
    for out in blocks.iter() {
        for a in &out.aside {
            force[a.j as usize] -= a.force;
            torque[a.j as usize] += a.torque;
        }
    }
    finish(w, worst.0, worst.1)
}

/// Below this many blocks the stage runs on one thread (the blocks, and so the results,
/// are the same; two small blocks are not worth waking a second thread).
const PARALLEL_BLOCKS: usize = 4;

/// What every block reads, and the arrays whose own ranges it writes.
struct Sweep<'a, D: Dim> {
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
    history: Ptr<D::V>,
    live: Ptr<u8>,
    force: Ptr<D::V>,
    torque: Ptr<D::W>,
}

// SAFETY: see `Ptr`; the shared slices are only read.
unsafe impl<D: Dim> Sync for Sweep<'_, D> {}

impl<D: Dim> Sweep<'_, D> {
    /// Block `b`: gravity, then its pairs in list order. Per grain the sum runs:
    /// gravity, the pairs of the block in list order (as the row's grain or as the
    /// partner), then the shares of earlier blocks. Returns the largest overlap and its
    /// pair.
    ///
    /// The pairs are swept twice: first without branches, for those that touch or still
    /// carry history (a few in ten; a branch per pair would be mispredicted at random),
    /// then the contact law for those only, back to back.
    fn block(&self, b: usize, scratch: &mut BlockScratch<D>) -> (f64, usize) {
        let (b0, b1) = (b * self.block, ((b + 1) * self.block).min(self.n));
        let (pos, vel, omega, radius) = (self.pos, self.vel, self.omega, self.radius);
        let (force, torque) = (self.force.0, self.torque.0);
        let (history, live) = (self.history.0, self.live.0);
        let (p0, p1) = (self.first[b0] as usize, self.first[b1] as usize);
        let BlockScratch { aside, cand } = scratch;
        aside.clear();
        if cand.len() < p1 - p0 {
            cand.resize(p1 - p0, (0, 0));
        }
        let mut worst = (0.0f64, usize::MAX);
        // SAFETY (all raw accesses below): force and torque are written at indices
        // b0..b1 only (i in the block; j > i >= b0 in a half list, and checked against
        // b1), history and live at the
        // block's pairs p0..p1 only, cand below its length p1 - p0; the list is built
        // over this store (checked in `compute`), so every j < n.
        unsafe {
            for i in b0..b1 {
                *force.add(i) = self.gravity * self.mass[i];
                *torque.add(i) = D::W::zero();
            }
            let mut nc = 0usize;
            for i in b0..b1 {
                let (k0, k1) = (self.first[i] as usize, self.first[i + 1] as usize);
                let (pi, ri) = (pos[i], radius[i]);
                for k in k0..k1 {
                    let j = *self.partner.get_unchecked(k) as usize;
                    let rs = ri + *radius.get_unchecked(j);
                    let d2 = (pi - *pos.get_unchecked(j)).norm2();
                    let look = (d2 < rs * rs) | (*live.add(k) != 0);
                    // The grain is kept with the pair: finding it again from the
                    // pair is a data-dependent loop (2D bench: forces 1.72 s against
                    // 1.22 s).
                    *cand.get_unchecked_mut(nc) = (i as u32, k as u32);
                    nc += usize::from(look);
                }
            }
            for &(i, k) in cand.get_unchecked(..nc) {
                let (i, k) = (i as usize, k as usize);
                let j = *self.partner.get_unchecked(k) as usize;
                debug_assert!(j < self.n);
                let pf: PairForce<D> = evaluate::<D>(
                    &self.law,
                    pos[i] - *pos.get_unchecked(j),
                    vel[i] - *vel.get_unchecked(j),
                    radius[i],
                    *radius.get_unchecked(j),
                    omega[i],
                    *omega.get_unchecked(j),
                    &mut *history.add(k),
                    self.dt,
                );
                *live.add(k) = u8::from(pf.touching);
                if pf.touching {
                    *force.add(i) += pf.force;
                    *torque.add(i) += pf.torque_i;
                    if j < b1 {
                        *force.add(j) -= pf.force;
                        *torque.add(j) += pf.torque_j;
                    } else {
                        aside.push(Aside {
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
        worst
    }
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
