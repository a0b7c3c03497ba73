//! Stage 1 and 5: velocity-Verlet integration (as LAMMPS's nve/sphere). The first half
//! kicks velocities by half a step and drifts positions by a whole one, and moves the
//! base to its prescribed position at the new time; the second half completes the kick
//! with the new forces.

use crate::dem::dim::Dim;
use crate::dem::grains::Kind;
use crate::dem::world::World;
use rayon::prelude::*;

/// v += dt/2 F/m, x += dt v, w += dt/2 T/I; base grains to z_b(t + dt). Advances time.
pub fn half_step<D: Dim>(w: &mut World<D>) {
    let dt = w.dt;
    let h = 0.5 * dt;
    let min_len = w.par.grains_per_task;
    let g = &mut w.grains;
    let n0 = g.n_static;
    let t_new = w.time + dt;
    let zb = w.drive.displacement(t_new);
    let vb = w.drive.velocity(t_new);
    for i in 0..n0 {
        if g.static_kind[i] == Kind::Base {
            g.pos[i] = g.home[i] + D::up() * zb;
            g.vel[i] = D::up() * vb;
        }
    }
    let (pos, vel, omega) = (&mut g.pos[n0..], &mut g.vel[n0..], &mut g.omega[n0..]);
    let (force, torque) = (&g.force[n0..], &g.torque[n0..]);
    let (im, ii) = (&g.inv_mass[n0..], &g.inv_inertia[n0..]);
    pos.par_iter_mut()
        .zip(vel.par_iter_mut())
        .zip(omega.par_iter_mut())
        .enumerate()
        .with_min_len(min_len)
        .for_each(|(k, ((x, v), om))| {
            *v += force[k] * (h * im[k]);
            *x += *v * dt;
            *om += torque[k] * (h * ii[k]);
        });
    w.time = t_new;
}

/// v += dt/2 F/m, w += dt/2 T/I with the forces of the new positions.
pub fn final_step<D: Dim>(w: &mut World<D>) {
    let h = 0.5 * w.dt;
    let min_len = w.par.grains_per_task;
    let g = &mut w.grains;
    let n0 = g.n_static;
    let (vel, omega) = (&mut g.vel[n0..], &mut g.omega[n0..]);
    let (force, torque) = (&g.force[n0..], &g.torque[n0..]);
    let (im, ii) = (&g.inv_mass[n0..], &g.inv_inertia[n0..]);
    vel.par_iter_mut()
        .zip(omega.par_iter_mut())
        .enumerate()
        .with_min_len(min_len)
        .for_each(|(k, (v, om))| {
            *v += force[k] * (h * im[k]);
            *om += torque[k] * (h * ii[k]);
        });
}
