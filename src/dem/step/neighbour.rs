//! Stage 2: neighbour check and, when a grain has moved more than skin/2 or the store
//! changed, a rebuild of the Verlet list. On the steps of the sorting schedule the free
//! grains are first put back into spatial order ([`crate::dem::layout`]), which
//! rebuilds the list. Then the near list's check: the force stage takes its pairs afresh
//! when the list was rebuilt or a grain moved more than half the thin skin.

use crate::dem::dim::Dim;
use crate::dem::layout;
use crate::dem::neighbours::NearStamp;
use crate::dem::world::World;

/// Checks displacements (those the half-step measured, when it could) and rebuilds the
/// list when needed. `sort`: re-sort the store if the schedule says so (not when only
/// priming the forces, so that a loaded state and a running one sort at the same steps).
pub fn update<D: Dim>(w: &mut World<D>, sort: bool) {
    let near_moved = w.state.near_moved2.take();
    let mut measured = w
        .state
        .moved2
        .take()
        .or_else(|| near_moved.and_then(|m| w.near.verlet_bound2(w.nlist.builds, m)));
    if sort
        && w.sort_every > 0
        && w.steps.is_multiple_of(w.sort_every)
        && let Some(order) = layout::spatial_order(&w.grains, w.edge)
    {
        // The history is saved by id before the indices change.
        w.nlist.invalidate(&w.grains);
        w.grains.permute_free(&order);
        measured = None;
    }
    w.nlist.update(&w.grains, w.par.grains_per_task, measured);
    let moved = near_moved.or_else(|| w.near.max_displacement2(&w.grains));
    w.state.near_stale = !w.near.current(near_stamp(w), moved);
}

/// What the near pairs depend on besides positions (see [`crate::dem::neighbours::NearList`]).
pub(crate) fn near_stamp<D: Dim>(w: &World<D>) -> NearStamp {
    (
        w.nlist.builds,
        w.grains.layout,
        w.grains.len(),
        w.force_block,
    )
}
