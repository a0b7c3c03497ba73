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
    let dt = w.dt;
    let law = w.law;
    let n = w.grains.len();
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
    let (max_overlap, worst) = w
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

    // Pass 2: gather per grain.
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
            for o in &pair_out[first[i] as usize..first[i + 1] as usize] {
                fi += o.force;
                ti += o.ti;
            }
            for &k in &rev_pair[rev_first[i] as usize..rev_first[i + 1] as usize] {
                let o = &pair_out[k as usize];
                fi -= o.force;
                ti += o.tj;
            }
            *f = fi;
            *t = ti;
        });
    debug_assert_eq!(force.len(), n);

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
