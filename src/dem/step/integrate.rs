//! Stage 1 and 5: velocity-Verlet integration (as LAMMPS's nve/sphere). The first half
//! kicks velocities by half a step and drifts positions by a whole one, and moves the
//! base to its prescribed position at the new time; the second half completes the kick
//! with the new forces. When nothing reads the velocities between two steps, the second
//! half is left to the next step's first sweep, which gives both kicks of the same
//! forces one after the other (`World::step_deferring_kick`): one sweep over the grains
//! less per step, the same numbers.
//!
//! Both halves sweep the grains in the force stage's blocks, over the team (so that a
//! thread moves the grains whose forces it computed), each block a plain loop over
//! slices that the compiler can keep in registers; the side results (largest
//! displacement, first grain past the edge, the suspect flags) are maxima, minima and
//! `or`s, which no order of reduction can change.

use crate::dem::dim::{Dim, Quantity};
use crate::dem::grains::Kind;
use crate::dem::neighbours::max_moved2;
use crate::dem::world::World;
use crate::par::team;
use crate::par::team::Disjoint;

/// Folds `f` with `reduce` over the grains `0..n` in the force stage's blocks of `block`
/// grains (block b: grains `b * block..(b + 1) * block`), over the team
/// ([`super::over_force_blocks`]), in block order. With the force stage's blocks, a thread of
/// the team mostly moves the grains whose forces it has just computed, still in its
/// cache. `costs`: this stage's block costs.
fn over_blocks<T: Send + Copy + Sync>(
    n: usize,
    block: usize,
    costs: &mut team::Costs,
    f: impl Fn(std::ops::Range<usize>) -> T + Sync,
    reduce: impl Fn(T, T) -> T + Sync + Send,
    identity: T,
) -> T {
    let block = block.max(1);
    super::over_force_blocks(
        n.div_ceil(block),
        costs,
        |b| f(b * block..((b + 1) * block).min(n)),
        identity,
        reduce,
    )
}

/// The static grains `0..n0` of `r` and its free grains.
fn split(
    r: &std::ops::Range<usize>,
    n0: usize,
) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
    (
        r.start.min(n0)..r.end.min(n0),
        r.start.max(n0)..r.end.max(n0),
    )
}

/// v += dt/2 F/m, x += dt v, w += dt/2 T/I; base grains to z_b(t + dt). Advances time.
/// Leaves every grain's force at gravity and its torque at zero, the force stage's start
/// (`World::forces_reset`).
/// Measures the largest displacement since the neighbour list's build and since the near
/// list's, for their checks,
/// and flags the world when a grain has left over the edge, for the boundary stage.
pub fn half_step<D: Dim>(w: &mut World<D>) {
    let dt = w.dt;
    let h = 0.5 * dt;
    let block = w.force_block;
    let pending = w.state.kick_pending;
    let vmax2 = w.limits.max_speed * w.limits.max_speed;
    // Without friction no torque acts (the contact law gives none), so rotation stays
    // as it is and is not integrated.
    let rotation = w.law.mu != 0.0;
    // No edge: nothing is ever past it.
    let limits = super::boundary::exits(w).unwrap_or((f64::INFINITY, f64::NEG_INFINITY));
    let gravity = w.gravity;
    let g = &mut w.grains;
    let n0 = g.n_static;
    let t_new = w.time + dt;
    let zb = w.drive.displacement(t_new);
    let vb = w.drive.velocity(t_new);
    let n = g.len();
    let (pos, vel, omega) = (
        Disjoint::new(&mut g.pos),
        Disjoint::new(&mut g.vel),
        Disjoint::new(&mut g.omega),
    );
    let (force, torque) = (Disjoint::new(&mut g.force), Disjoint::new(&mut g.torque));
    let (im, ii, mass) = (&g.inv_mass[..], &g.inv_inertia[..], &g.mass[..]);
    let (home, kind) = (&g.home[..], &g.static_kind[..]);
    // While the near positions were taken after the Verlet build, the Verlet check is
    // bounded from the near displacement alone (see `NearList::verlet_bound2`).
    let at_build = if w.near.bounds_verlet(w.nlist.builds) {
        None
    } else {
        w.nlist.build_positions(n)
    };
    let at_near = w.near.build_positions(n);
    let (moved2, near_moved2, leaving, lost, synced_bad) = over_blocks(
        n,
        block,
        &mut w.costs.half,
        |r| {
            let (st, r) = split(&r, n0);
            // SAFETY: blocks are disjoint ranges of 0..n.
            let (x, v, f, t) = unsafe {
                (
                    pos.slice(st.clone()),
                    vel.slice(st.clone()),
                    force.slice(st.clone()),
                    torque.slice(st.clone()),
                )
            };
            for (k, i) in st.clone().enumerate() {
                if kind[i] == Kind::Base {
                    x[k] = home[i] + D::up() * zb;
                    v[k] = D::up() * vb;
                }
                f[k] = gravity * mass[i];
                t[k] = D::W::zero();
            }
            // SAFETY: as above.
            let (x, v, om, f, t) = unsafe {
                (
                    pos.slice(r.clone()),
                    vel.slice(r.clone()),
                    omega.slice(r.clone()),
                    force.slice(r.clone()),
                    torque.slice(r.clone()),
                )
            };
            let (im, ii, m) = (&im[r.clone()], &ii[r.clone()], &mass[r.clone()]);
            // Separate plain loops: each vectorises over the grains, which one sweep
            // doing all of it did not (2D bench: integration 0.44 s against 0.35 s).
            // The force, once used, is reset to gravity here, where its line is in
            // cache, for the force stage to add the contacts to.
            // With the last step's final kick deferred (`World::kick_pending`), it is
            // done here first, with the same forces and the same arithmetic as the
            // final half-step would have done: (v + dv) + dv, not v + 2 dv, and with
            // its check.
            let mut bad = false;
            if pending {
                for k in 0..x.len() {
                    let dv = f[k] * (h * im[k]);
                    let synced = v[k] + dv;
                    let v2 = synced.norm2();
                    bad |= v2.is_nan() | (v2 > vmax2);
                    v[k] = synced + dv;
                    x[k] += v[k] * dt;
                    f[k] = gravity * m[k];
                }
            } else {
                for k in 0..x.len() {
                    v[k] += f[k] * (h * im[k]);
                    x[k] += v[k] * dt;
                    f[k] = gravity * m[k];
                }
            }
            if rotation && pending {
                for k in 0..x.len() {
                    let dw = t[k] * (h * ii[k]);
                    let synced = om[k] + dw;
                    bad |= !synced.is_finite();
                    om[k] = synced + dw;
                    t[k] = D::W::zero();
                }
            } else if rotation {
                for k in 0..x.len() {
                    om[k] += t[k] * (h * ii[k]);
                    t[k] = D::W::zero();
                }
            } else {
                t.fill(D::W::zero());
            }
            let (mut gone, mut lost) = (usize::MAX, false);
            for (k, p) in x.iter().enumerate() {
                let past = super::boundary::past::<D>(p, limits);
                gone = gone.min(if past { r.start + k } else { usize::MAX });
                lost |= !p.is_finite();
            }
            let moved_from = |at: Option<&[D::V]>| at.map_or(0.0, |p| max_moved2(x, &p[r.clone()]));
            (moved_from(at_build), moved_from(at_near), gone, lost, bad)
        },
        |a, b| {
            (
                a.0.max(b.0),
                a.1.max(b.1),
                a.2.min(b.2),
                a.3 | b.3,
                a.4 | b.4,
            )
        },
        (0.0, 0.0, usize::MAX, false, false),
    );
    // The positions are final for the step: the final half-step adds to this.
    w.state.kick_pending = false;
    w.state.synced_bad = synced_bad;
    w.state.suspect = lost | synced_bad;
    w.state.forces_reset = true;
    w.state.moved2 = at_build.is_some().then_some(moved2);
    w.state.near_moved2 = at_near.is_some().then_some(near_moved2);
    w.state.leaving = (leaving != usize::MAX).then_some(leaving);
    w.time = t_new;
}

/// v += dt/2 F/m, w += dt/2 T/I with the forces of the new positions. Flags the world
/// as suspect when a grain ends the step non-finite or faster than the speed limit, for
/// the checks stage to find and report it (the half-step flagged non-finite positions).
pub fn final_step<D: Dim>(w: &mut World<D>) {
    let h = 0.5 * w.dt;
    let block = w.force_block;
    let vmax2 = w.limits.max_speed * w.limits.max_speed;
    let rotation = w.law.mu != 0.0;
    let g = &mut w.grains;
    let n0 = g.n_static;
    let n = g.len();
    let (vel, omega) = (Disjoint::new(&mut g.vel), Disjoint::new(&mut g.omega));
    let (force, torque) = (&g.force[..], &g.torque[..]);
    let (im, ii) = (&g.inv_mass[..], &g.inv_inertia[..]);
    let bad = over_blocks(
        n,
        block,
        &mut w.costs.final_kick,
        |r| {
            let (_, r) = split(&r, n0);
            // SAFETY: blocks are disjoint ranges of 0..n.
            let (v, om) = unsafe { (vel.slice(r.clone()), omega.slice(r.clone())) };
            let (f, t, im, ii) = (
                &force[r.clone()],
                &torque[r.clone()],
                &im[r.clone()],
                &ii[r],
            );
            let mut bad = false;
            for k in 0..v.len() {
                v[k] += f[k] * (h * im[k]);
                let v2 = v[k].norm2();
                bad |= v2.is_nan() | (v2 > vmax2);
            }
            if rotation {
                for k in 0..v.len() {
                    om[k] += t[k] * (h * ii[k]);
                    bad |= !om[k].is_finite();
                }
            }
            bad
        },
        |a, b| a | b,
        false,
    );
    w.state.suspect |= bad;
}
