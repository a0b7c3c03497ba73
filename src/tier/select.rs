//! The one place that picks a scene's tier: the DEM in 2D or 3D, or the continuum
//! (`model: ndt`). Callers write what they do as a [`TierJob`], generic over the DEM's
//! dimension, and [`tier_for`] runs the right branch.

use crate::dem::dim::{Dim, Dim2, Dim3};
use crate::scene::{Model, Scene};

/// Work that depends on which tier a scene runs on.
pub trait TierJob {
    /// What the job returns.
    type Output;
    /// The job on the DEM tier in dimension `D`.
    fn dem<D: Dim>(self) -> Self::Output;
    /// The job on the continuum tier.
    fn ndt(self) -> Self::Output;
}

/// Runs `job` on `scene`'s tier (a validated scene has dimension 2 or 3).
pub fn tier_for<J: TierJob>(scene: &Scene, job: J) -> J::Output {
    match (scene.model(), scene.dimension) {
        (Model::Ndt, _) => job.ndt(),
        (Model::Dem, 2) => job.dem::<Dim2>(),
        (Model::Dem, _) => job.dem::<Dim3>(),
    }
}
