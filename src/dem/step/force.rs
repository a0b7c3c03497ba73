//! Stage 3: contact forces. Pass 1 evaluates every listed pair in parallel, each writing
//! only its own slot (force, two torques, history); pass 2 gathers, per grain and in a
//! fixed order, gravity plus the pairs it belongs to. No atomics, no locks, and the sums
//! are the same for any number of threads.

use crate::dem::contact::{PairForce, evaluate};
use crate::dem::dim::{Dim, Quantity};
use crate::dem::world::{BlowUp, BlowUpKind, PairOut, World};
use rayon::prelude::*;

/// Pairs per chunk; fixed, so the reduction order is fixed too.
const PAIR_CHUNK: usize = 2048;

/// Computes `grains.force` and `grains.torque` for the current positions and advances
/// the contact history. Fails when an overlap exceeds the limit.
pub fn compute<D: Dim>(w: &mut World<D>) -> Result<(), BlowUp> {
    let np = w.nlist.partner.len();
    // One task's worth of pairs, or one thread: the fused pass (no scratch, one sweep)
    // gives the same sums in the same order as the two-pass parallel form.
    let (max_overlap, worst) =
        if rayon::current_num_threads() == 1 || np <= PAIR_CHUNK * w.par.pair_chunks_per_task {
            fused(w)
        } else {
            two_pass(w)
        };
    finish(w, max_overlap, worst)
}

/// The per-grain order of summation both forms share, so that results are the same for
/// any thread count: gravity, then minus the force of every pair in which the grain is
/// the partner (increasing pair index), then plus the force of its own pairs (increasing
/// pair index). The serial sweep over pairs produces exactly this order.
fn fused<D: Dim>(w: &mut World<D>) -> (f64, usize) {
    let dt = w.dt;
    let law = w.law;
    let gravity = w.gravity;
    let g = &mut w.grains;
    let n = g.len();
    let first = &w.nlist.first;
    let partner = &w.nlist.partner;
    let hist = &mut w.nlist.history;
    assert!(first.len() == n + 1 && hist.len() == partner.len());
    assert!(first[n] as usize == partner.len());
    for i in 0..n {
        g.force[i] = gravity * g.mass[i];
        g.torque[i] = D::W::zero();
    }
    let (pos, vel, omega, radius) = (&g.pos, &g.vel, &g.omega, &g.radius);
    let (force, torque) = (&mut g.force, &mut g.torque);
    let mut worst = (0.0f64, usize::MAX);
    for i in 0..n {
        let (k0, k1) = (first[i] as usize, first[i + 1] as usize);
        if k0 == k1 {
            continue;
        }
        let (pi, vi, wi, ri) = (pos[i], vel[i], omega[i], radius[i]);
        let mut fi = force[i];
        let mut ti = torque[i];
        for (off, &j) in partner[k0..k1].iter().enumerate() {
            let (k, j) = (k0 + off, j as usize);
            // SAFETY: the list is built over this store (`first` has n + 1 monotone
            // entries ending at partner.len(), asserted above) and every partner is a
            // grain index j < n, which the build guarantees; removals invalidate the
            // list, so it is rebuilt before any stale index can be read.
            debug_assert!(j < n);
            let (pj, vj, wj, rj) = unsafe {
                (
                    *pos.get_unchecked(j),
                    *vel.get_unchecked(j),
                    *omega.get_unchecked(j),
                    *radius.get_unchecked(j),
                )
            };
            let u = unsafe { hist.get_unchecked_mut(k) };
            let pf: PairForce<D> = evaluate::<D>(&law, pi - pj, vi - vj, ri, rj, wi, wj, u, dt);
            if pf.touching {
                fi += pf.force;
                ti += pf.torque_i;
                unsafe {
                    *force.get_unchecked_mut(j) -= pf.force;
                    *torque.get_unchecked_mut(j) += pf.torque_j;
                }
                if pf.overlap > worst.0 {
                    worst = (pf.overlap, k);
                }
            }
        }
        force[i] = fi;
        torque[i] = ti;
    }
    worst
}

/// The parallel form: pass 1 evaluates every listed pair, each writing only its own
/// slot; pass 2 gathers per grain in the order [`fused`] documents.
fn two_pass<D: Dim>(w: &mut World<D>) -> (f64, usize) {
    let np = w.nlist.partner.len();
    let dt = w.dt;
    let law = w.law;
    w.pair_out.resize(
        np,
        PairOut {
            force: D::V::zero(),
            ti: D::W::zero(),
            tj: D::W::zero(),
        },
    );
    let g = &w.grains;
    let first = &w.nlist.first;
    let partner = &w.nlist.partner;

    // Pass 1: pairs. Each chunk finds the row of its first pair, then walks the rows.
    let worst = w
        .nlist
        .history
        .par_chunks_mut(PAIR_CHUNK)
        .zip(w.pair_out.par_chunks_mut(PAIR_CHUNK))
        .enumerate()
        .with_min_len(w.par.pair_chunks_per_task)
        .map(|(c, (hist, out))| {
            let k0 = c * PAIR_CHUNK;
            let mut i = first.partition_point(|&f| f as usize <= k0) - 1;
            let mut worst = (0.0f64, usize::MAX);
            for (off, (u, o)) in hist.iter_mut().zip(out.iter_mut()).enumerate() {
                let k = k0 + off;
                while first[i + 1] as usize <= k {
                    i += 1;
                }
                let j = partner[k] as usize;
                let pf: PairForce<D> = evaluate::<D>(
                    &law,
                    g.pos[i] - g.pos[j],
                    g.vel[i] - g.vel[j],
                    g.radius[i],
                    g.radius[j],
                    g.omega[i],
                    g.omega[j],
                    u,
                    dt,
                );
                o.force = pf.force;
                o.ti = pf.torque_i;
                o.tj = pf.torque_j;
                if pf.overlap > worst.0 {
                    worst = (pf.overlap, k);
                }
            }
            worst
        })
        .reduce(
            || (0.0, usize::MAX),
            |a, b| {
                if b.0 > a.0 || (b.0 == a.0 && b.1 < a.1) {
                    b
                } else {
                    a
                }
            },
        );

    // Pass 2: gather per grain. A pair out of contact adds zeros, which leaves every sum
    // as the fused pass (that skips it) has it: the sums start at +0.0 or a non-zero
    // value, so none is ever -0.0.
    let pair_out = &w.pair_out;
    let rev_first = &w.nlist.rev_first;
    let rev_pair = &w.nlist.rev_pair;
    let gravity = w.gravity;
    let mass = &w.grains.mass;
    let (force, torque) = (&mut w.grains.force, &mut w.grains.torque);
    force
        .par_iter_mut()
        .zip(torque.par_iter_mut())
        .enumerate()
        .with_min_len(w.par.grains_per_task)
        .for_each(|(i, (f, t))| {
            let mut fi = gravity * mass[i];
            let mut ti = D::W::zero();
            for &k in &rev_pair[rev_first[i] as usize..rev_first[i + 1] as usize] {
                let o = &pair_out[k as usize];
                fi -= o.force;
                ti += o.tj;
            }
            for o in &pair_out[first[i] as usize..first[i + 1] as usize] {
                fi += o.force;
                ti += o.ti;
            }
            *f = fi;
            *t = ti;
        });
    worst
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
