//! The step pipeline, one file per stage, in LAMMPS's order:
//! integrate half-step -> neighbour check/rebuild -> contact forces -> boundary ->
//! integrate second half -> checks. Outputs are taken by the caller between steps.
//!
//! The stages are free functions over a [`World`]; the pipeline keeps no state of its
//! own, so a checkpoint of the world is a checkpoint of the run (taken with the
//! velocities whole: [`World::sync_kick`]). Their parallel loops run over the blocks of
//! the force stage on the calling thread's team ([`crate::par::team`]).

pub mod boundary;
pub mod checks;
pub mod force;
pub mod integrate;
pub mod neighbour;

use super::dim::Dim;
use super::domain::Slabs;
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

/// Below this many force blocks the per-block stages run on one thread (the blocks, and
/// so the results, are the same for any thread count). One block is not worth a second
/// thread. Two are: on the 2D bench pile (3 393 disks, two blocks) 2 threads ran at
/// 1.31-1.56 times 1 thread's speed with 2, against 1.03 times with the earlier 4
/// (`bench launch_configs/bench_2d.yaml --steps 20000 --after-ramp`, an idle 2-vCPU AMD
/// EPYC, docs/performance.md); an older build had measured 0.73 times on two blocks.
pub const PARALLEL_BLOCKS: usize = 2;

/// Whether the per-block stages share `nb` force blocks between threads.
pub(crate) fn shares_blocks(nb: usize) -> bool {
    nb >= PARALLEL_BLOCKS && rayon::current_num_threads() > 1
}

/// Folds `f` over the `nb` force blocks in block order: over the team, its runs cut by
/// this stage's `costs`, from [`PARALLEL_BLOCKS`] blocks on; on this thread below.
#[inline(always)]
pub(crate) fn over_force_blocks<T: Send>(
    nb: usize,
    costs: &mut crate::par::team::Costs,
    f: impl Fn(usize) -> T + Sync,
    identity: T,
    reduce: impl Fn(T, T) -> T,
) -> T {
    if nb < PARALLEL_BLOCKS {
        (0..nb).map(f).fold(identity, reduce)
    } else {
        crate::par::team::fold_blocks_costed(nb, costs, f, identity, reduce)
    }
}

/// Makes the forces of the current state available (before the first step, after a
/// load); the first half-step needs them. With a decomposition, its ranks agree on the
/// result.
pub fn prime<D: Dim>(w: &mut World<D>, dom: Option<&mut Slabs<D>>) -> Result<(), BlowUp> {
    timed!(w, neighbours, neighbour::update(w, false));
    let r = timed!(w, forces, force::compute(w));
    agree(dom, r)?;
    w.state.primed = true;
    Ok(())
}

/// `r` as every rank of `dom` sees it (the blow-up of the lowest rank that had one).
fn agree<D: Dim>(dom: Option<&mut Slabs<D>>, r: Result<(), BlowUp>) -> Result<(), BlowUp> {
    match dom {
        Some(d) => d.agree(r),
        None => r,
    }
}

/// One velocity-Verlet step of `w.dt`. `defer`: leave the final half-step to the next
/// step's first (see [`World::step_deferring_kick`]), unless the energy balance is
/// checked at the end of this one. `dom`: this rank's share of a decomposed world
/// ([`Slabs`]), whose ghosts are refreshed after the drift; `None`: the whole world.
pub fn run<D: Dim>(
    w: &mut World<D>,
    defer: bool,
    mut dom: Option<&mut Slabs<D>>,
) -> Result<(), BlowUp> {
    if !w.state.primed {
        prime(w, dom.as_deref_mut())?;
    }
    timed!(w, integrate, integrate::half_step(w));
    if let Some(d) = dom.as_deref_mut() {
        timed!(w, exchange, d.after_drift(w));
    }
    timed!(w, neighbours, neighbour::update(w, true));
    let local = local_stages(w, defer);
    agree(dom.as_deref_mut(), local)?;
    timed!(w, checks, checks::balance(w, dom))
}

/// The stages of a step that need no other rank: forces, boundary, final kick and the
/// checks of the velocities.
fn local_stages<D: Dim>(w: &mut World<D>, defer: bool) -> Result<(), BlowUp> {
    timed!(w, forces, force::compute(w))?;
    timed!(w, boundary, boundary::apply(w));
    if defer && !checks::energy_due(w, w.steps + 1) {
        w.state.kick_pending = true;
    } else {
        timed!(w, integrate, integrate::final_step(w));
    }
    w.steps += 1;
    timed!(w, checks, checks::velocities(w))
}
