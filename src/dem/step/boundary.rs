//! Stage 4: the disk's edge. A free grain whose centre is farther than R from the axis
//! has left the disk: it falls into the catch container, is removed from the simulation
//! and recorded (its id and the time), as the experiment counts the outflow. So is a
//! grain that has dropped below the base (through the jagged rim of a 3D base): it can
//! only be falling into the container too.

use crate::dem::dim::{Dim, Quantity};
use crate::dem::world::World;

/// Where a free grain has left: (squared edge radius [d^2], floor height [d]).
/// `None` when the scene has no edge.
pub(crate) fn exits<D: Dim>(w: &World<D>) -> Option<(f64, f64)> {
    w.edge.map(|edge| (edge * edge, floor(w.drive.reach())))
}

/// Height below which a free grain has left [d], for a drive that reaches `reach` [d]:
/// one d below the bottom of the base grains (centres at -1/2, radius 1/2) at their
/// lowest.
pub(crate) fn floor(reach: f64) -> f64 {
    -1.0 - reach - 1.0
}

/// Whether a free grain at `p` has left, for the edge and floor of [`exits`]. Without
/// branches: the half-step folds it over every grain.
#[inline(always)]
pub(crate) fn past<D: Dim>(p: &D::V, (edge2, floor): (f64, f64)) -> bool {
    (D::radial2(p) > edge2) | (D::z(p) < floor)
}

/// Removes the grains past the edge, which the half-step flagged it saw. The neighbour
/// list and the near pairs drop theirs and stay valid (no rebuild for a removal).
pub fn apply<D: Dim>(w: &mut World<D>) {
    let Some(limits) = exits(w) else {
        return;
    };
    let Some(from) = w.state.leaving.take() else {
        return;
    };
    let g = &w.grains;
    let mut flags = vec![false; g.len()];
    for (f, p) in flags[from..].iter_mut().zip(&g.pos[from..]) {
        *f = past::<D>(p, limits);
    }
    for (i, &f) in flags.iter().enumerate() {
        if f {
            w.removed.push((g.id[i], w.time));
            // The energy balance: what leaves with the grain is no longer in the pile.
            w.energy_input -= g.kinetic_energy_of(i) - g.mass[i] * g.pos[i].dot(&w.gravity);
        }
    }
    let near_current = w.near.stamp() == Some(super::neighbour::near_stamp(w));
    let compacted = w.nlist.remove_flagged(&w.grains, &flags);
    w.grains.remove_flagged(&flags);
    if near_current && compacted {
        // A grain leaves every few steps in 3D: the near pairs follow the list instead
        // of being taken afresh each time.
        super::force::near_after_removal(w, &flags);
    }
}
