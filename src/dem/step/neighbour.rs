//! Stage 2: neighbour check and, when a grain has moved more than skin/2 or the store
//! changed, a rebuild of the Verlet list. On the steps of the sorting schedule the free
//! grains are first put back into spatial order ([`crate::dem::layout`]), which
//! rebuilds the list.

use crate::dem::dim::Dim;
use crate::dem::layout;
use crate::dem::world::World;

/// Checks displacements (those the half-step measured, when it could) and rebuilds the
/// list when needed. `sort`: re-sort the store if the schedule says so (not when only
/// priming the forces, so that a loaded state and a running one sort at the same steps).
pub fn update<D: Dim>(w: &mut World<D>, sort: bool) {
    let mut measured = w.moved2.take();
    if sort
        && w.sort_every > 0
        && w.steps.is_multiple_of(w.sort_every)
        && let Some(order) = layout::spatial_order(&w.grains)
    {
        // The history is saved by id before the indices change.
        w.nlist.invalidate(&w.grains);
        w.grains.permute_free(&order);
        measured = None;
    }
    w.nlist.update(&w.grains, w.par.grains_per_task, measured);
}
