//! The step pipeline, one file per stage, in LAMMPS's order:
//! integrate half-step -> neighbour check/rebuild -> contact forces -> boundary ->
//! integrate second half -> checks. Outputs are taken by the caller between steps.
//!
//! The stages are free functions over a [`World`]; the pipeline keeps no state of its
//! own, so a checkpoint of the world is a checkpoint of the run.

pub mod boundary;
pub mod checks;
pub mod force;
pub mod integrate;
pub mod neighbour;

use super::dim::Dim;
use super::world::{BlowUp, World};
use std::time::Instant;

/// Runs the stage `f` and adds its wall time to `timers.$field`.
macro_rules! timed {
    ($w:expr, $field:ident, $f:expr) => {{
        let t0 = Instant::now();
        let r = $f;
        $w.timers.$field += t0.elapsed();
        r
    }};
}

/// The work of force block `b` (of `block` grains, over a store of `n` grains whose first
/// `n0` are static) in the per-block stages, for cutting the team's runs
/// ([`crate::dem::team::for_blocks_by`]): a free grain is integrated and has its
/// contacts computed; a static grain is only moved with the base, and has no row.
pub(crate) fn block_work(n0: usize, n: usize, block: usize) -> impl Fn(usize) -> usize {
    move |b| {
        let (lo, hi) = ((b * block).min(n), ((b + 1) * block).min(n));
        let statics = hi.min(n0) - lo.min(n0);
        (hi - lo - statics) * 8 + statics
    }
}

/// Makes the forces of the current state available (before the first step, after a
/// load); the first half-step needs them.
pub fn prime<D: Dim>(w: &mut World<D>) -> Result<(), BlowUp> {
    timed!(w, neighbours, neighbour::update(w, false));
    timed!(w, forces, force::compute(w))?;
    w.primed = true;
    Ok(())
}

/// One velocity-Verlet step of `w.dt`.
pub fn run<D: Dim>(w: &mut World<D>) -> Result<(), BlowUp> {
    if !w.primed {
        prime(w)?;
    }
    timed!(w, integrate, integrate::half_step(w));
    timed!(w, neighbours, neighbour::update(w, true));
    timed!(w, forces, force::compute(w))?;
    timed!(w, boundary, boundary::apply(w));
    timed!(w, integrate, integrate::final_step(w));
    w.steps += 1;
    timed!(w, checks, checks::after_step(w))
}
