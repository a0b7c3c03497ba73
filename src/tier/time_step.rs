//! The contact law and the time step a scene gets: the shortest collision time of its
//! grains, and dt = dt_over_tcol · t_col, refused above t_col/20 unless the scene
//! allows it (paper Sec. II B 1).

use crate::dem::contact::{ContactLaw, collision_time, eta_for_restitution};
use crate::scene::{Scene, SceneError};
use crate::units::Units;
use std::f64::consts::PI;

/// The time step refused without `integrator.allow_large_dt`: t_col / 20 (paper
/// Sec. II B 1).
pub const MAX_DT_OVER_TCOL: f64 = 0.05;

/// Collision times and the time step chosen for a scene, dimensionless.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimeStep {
    /// The contact law.
    pub law: ContactLaw,
    /// Shortest collision time in the scene [sqrt(d/g)].
    pub t_col_min: f64,
    /// Reduced mass of the pair that has it [m].
    pub m_eff_min: f64,
    /// Collision time of two largest grains, Eq. (12) [sqrt(d/g)].
    pub t_col_largest: f64,
    /// The step before alignment to the output period [sqrt(d/g)].
    pub dt: f64,
}

/// Masses of the free grains a scene starts with (or will have, for a pile) and
/// whether it has static grains: what the shortest collision time depends on.
fn collision_partners(scene: &Scene, dim_exp: i32) -> (Vec<f64>, bool) {
    let d = scene.grain.diameter_mm;
    match &scene.grains {
        Some(list) => {
            let mut free: Vec<f64> = list
                .iter()
                .filter(|g| !g.fixed)
                .map(|g| (g.diameter_mm / d).powi(dim_exp))
                .collect();
            free.sort_by(f64::total_cmp);
            (free, scene.base.enabled || list.iter().any(|g| g.fixed))
        }
        None => {
            let m = scene.grain.size_ratio.powi(dim_exp);
            (vec![m, m], scene.base.enabled)
        }
    }
}

/// The contact law and the time step of a scene; refuses a step above t_col/20 unless
/// the scene allows it, and says why.
pub fn time_step(scene: &Scene) -> Result<TimeStep, SceneError> {
    let c = &scene.contact;
    let kn = c.k_n;
    let law = ContactLaw {
        kn,
        kt: c.kt_over_kn * kn,
        eta_n: eta_for_restitution(kn, c.restitution),
        mu: c.friction,
        variant: scene.law_variant(),
    };
    let exp = if scene.dimension == 2 && scene.grain.body_2d != "sphere" {
        2
    } else {
        3
    };
    let (free, has_static) = collision_partners(scene, exp);
    // Candidate pairs: the two lightest free grains, and the lightest against a static
    // grain (infinite mass: the reduced mass is its own).
    let mut pairs = Vec::new();
    if free.len() >= 2 {
        pairs.push(free[0] * free[1] / (free[0] + free[1]));
    }
    if has_static && !free.is_empty() {
        pairs.push(free[0]);
    }
    if pairs.is_empty() {
        // Nothing can collide; keep the time scale of two such grains anyway.
        pairs.push(free.first().copied().unwrap_or(1.0) / 2.0);
    }
    let mut best = (f64::INFINITY, 0.5);
    for &m in &pairs {
        // An overdamped pair has no rebound; its stiffness still sets the time scale.
        let t = collision_time(kn, law.eta_n, m).unwrap_or(PI * (m / kn).sqrt());
        if t < best.0 {
            best = (t, m);
        }
    }
    let t_col_largest = collision_time(kn, law.eta_n, 0.5).unwrap_or(PI * (0.5 / kn).sqrt());
    let ratio = scene.integrator.dt_over_tcol;
    let units = Units::of(scene);
    if ratio > MAX_DT_OVER_TCOL && !scene.integrator.allow_large_dt {
        return Err(SceneError {
            key: Some("integrator.dt_over_tcol".into()),
            message: format!(
                "{ratio} gives dt = {:.3e} s, above t_col/20 = {:.3e} s: the shortest \
                 collision time in this scene is t_col = {:.3e} s (reduced mass {:.3} m, \
                 k_n = {kn}, e = {}), and the paper's results hold only for dt < t_col/20. \
                 Use a value <= 0.05, or set integrator.allow_large_dt: true to run anyway",
                ratio * best.0 * units.time_s,
                MAX_DT_OVER_TCOL * best.0 * units.time_s,
                best.0 * units.time_s,
                best.1,
                c.restitution
            ),
            origin: "scene".into(),
        });
    }
    Ok(TimeStep {
        law,
        t_col_min: best.0,
        m_eff_min: best.1,
        t_col_largest,
        dt: ratio * best.0,
    })
}
