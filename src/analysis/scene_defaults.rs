//! The analysis settings of a heapflow scene: the paper's positions and windows, made for
//! its R = 40 mm disk, carried over to the scene's disk. One source for the offline
//! `heapflow analyze`, the campaigns, the trade-off sweep and the live analysis node.

use super::flux::{FluxForm, Geometry};
use super::slope::{HALF_WINDOW_M, PAPER_RADIUS_M};
use super::stream::FlowConfig;
use crate::scene::Scene;

/// The factor [1] a heapflow scene's analysis windows are scaled by: R / 40 mm, at most
/// 1 (the paper's windows are for R = 40 mm; a larger disk keeps them). The positions
/// scale with R on every disk ([`scene_positions`]).
pub fn analysis_scale(scene: &Scene) -> f64 {
    (scene.base.radius_mm * 1e-3 / PAPER_RADIUS_M).min(1.0)
}

/// [m] the analysis positions of a heapflow run of `scene`: those of its velocity
/// profiles, the paper's r = 10, 20, 30 mm x R / 40 mm, as the paper measures at 20,
/// 40, 60 mm on its R = 80 mm disk (Sec. IV C).
pub fn scene_positions(scene: &Scene) -> Vec<f64> {
    crate::instruments::velocity::velocity_profile_positions(scene)
}

/// The analysis settings for a heapflow run of `scene` with no options given:
/// [`scene_positions`], the paper's windows scaled by [`analysis_scale`], planar flux in
/// 2D, axisymmetric in 3D, the signed (mass-conserving) flux.
pub fn scene_flow_config(scene: &Scene) -> FlowConfig {
    let scale = analysis_scale(scene);
    let mut cfg = FlowConfig {
        geometry: Geometry::from_dimension(scene.dimension).unwrap_or_default(),
        flux_form: FluxForm::Signed,
        ..FlowConfig::default()
    };
    cfg.positions = scene_positions(scene);
    cfg.half_window = HALF_WINDOW_M * scale;
    cfg.surface_half_window *= scale;
    cfg
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene_of_radius(radius_mm: f64) -> Scene {
        let mut s = Scene::default();
        s.base.radius_mm = radius_mm;
        s
    }

    /// Regression: at R = 80 mm the flux positions stayed at r = 10, 20, 30 mm while the
    /// velocity profiles (and the paper, Sec. IV C) are at 20, 40, 60 mm. The positions
    /// now scale with R on every disk; the windows only shrink, on smaller disks.
    #[test]
    fn the_positions_scale_with_the_disk_on_larger_disks_too() {
        for (r_mm, want_mm, window_mm) in [
            (80.0, [20.0, 40.0, 60.0], 5.0),
            (40.0, [10.0, 20.0, 30.0], 5.0),
            (10.0, [2.5, 5.0, 7.5], 1.25),
        ] {
            let scene = scene_of_radius(r_mm);
            let cfg = scene_flow_config(&scene);
            let got: Vec<f64> = cfg.positions.iter().map(|r| r * 1e3).collect();
            for (g, w) in got.iter().zip(want_mm) {
                assert!((g - w).abs() < 1e-9, "R = {r_mm} mm: {got:?}");
            }
            assert_eq!(
                cfg.positions,
                crate::instruments::velocity::velocity_profile_positions(&scene),
                "the flux and the velocity profiles at the same r"
            );
            assert!(
                (cfg.half_window * 1e3 - window_mm).abs() < 1e-9,
                "R = {r_mm}"
            );
        }
    }
}
