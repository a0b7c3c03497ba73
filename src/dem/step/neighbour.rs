//! Stage 2: neighbour check and, when a grain has moved more than skin/2 or the store
//! changed, a rebuild of the Verlet list.

use crate::dem::dim::Dim;
use crate::dem::world::World;

/// Checks displacements (those the half-step measured, when it could) and rebuilds the
/// list when needed.
pub fn update<D: Dim>(w: &mut World<D>) {
    let measured = w.moved2.take();
    w.nlist.update(&w.grains, w.par.grains_per_task, measured);
}
