//! What a user is warned of before a scene runs: Γ outside the paper's range, a step
//! above t_col/20 let through, and impacts the springs cannot take.

use crate::scene::Scene;
use crate::tier::time_step::MAX_DT_OVER_TCOL;
use crate::tier::time_step::TimeStep;
use crate::units::Units;
use crate::units::{gamma, v_vib_m_s};

/// Γ = A(2πf)²/g above which a scene gets the granular-gas warning: the top of the
/// paper's range Γ = 2–10 (Sec. II A, V), above which it expects the transition to a
/// granular gas, where the NDT model no longer holds.
pub const GAS_GAMMA: f64 = 10.0;

/// Γ below which a scene gets the weak-drive warning: the bottom of the paper's range
/// (fluidisation sets in somewhere in 1 < Γ_c < 2, depending on f).
pub const FLUID_GAMMA: f64 = 2.0;

/// What a user should know about a scene's drive, in words, when Γ lies outside the
/// paper's range 2–10 (none for an undriven scene). Checked at prepare time and after
/// a live change of the amplitude or frequency.
pub fn gamma_warning(scene: &Scene) -> Option<String> {
    let v = &scene.vibration;
    if v.amplitude_mm <= 0.0 {
        return None;
    }
    let g = gamma(scene);
    let v_vib = v_vib_m_s(scene) * 1e3; // mm/s
    let drive = format!(
        "Γ = A(2πf)²/g = {g:.3} (A = {} mm, f = {} Hz, v_vib = {v_vib:.1} mm/s)",
        v.amplitude_mm, v.frequency_hz
    );
    if g > GAS_GAMMA {
        // A grain leaving the base at v_vib rises v_vib²/2g; the base's repeated kicks
        // (each up to (1 + e) v_vib) throw the top grains higher still.
        let rise_mm = v_vib * v_vib / (2.0 * scene.gravity_m_s2 * 1e3);
        Some(format!(
            "{drive} is far above the paper's range Γ = 2–10: the base accelerates at \
                 {g:.1} g, grains will be thrown off it (each kick alone lifts a grain about \
                 {rise_mm:.2} mm, repeated kicks far higher), and the pile fluidises into a \
                 granular gas; the NDT analysis assumes a dense flow and does not describe it"
        ))
    } else if g < 1.0 {
        Some(format!(
            "{drive} is below 1: the base never accelerates downwards faster than gravity, \
                 so no grain ever leaves it; the pile does not fluidise and will barely flow \
                 (the paper uses Γ = 2–10)"
        ))
    } else if g < FLUID_GAMMA {
        Some(format!(
            "{drive} is below the paper's range Γ = 2–10: fluidisation sets in somewhere in \
                 1 < Γ < 2 depending on f, so the pile may fluidise only partly or not at all, \
                 and the NDT analysis (a fluidised pile) may not apply"
        ))
    } else {
        None
    }
}

/// Everything a user should be warned of before a scene runs: a step beyond t_col/20
/// let through by `integrator.allow_large_dt`, Γ outside the paper's range, and a drive
/// whose impacts the springs cannot take.
pub fn scene_warnings(scene: &Scene, step: &TimeStep) -> Vec<String> {
    let mut out = Vec::new();
    let ratio = scene.integrator.dt_over_tcol;
    if ratio > MAX_DT_OVER_TCOL {
        let tau = Units::of(scene).time_s;
        out.push(format!(
            "integrator.dt_over_tcol = {ratio} is above the paper's 0.05 (let through by \
                 integrator.allow_large_dt): dt = {:.3e} s resolves the shortest collision \
                 (t_col = {:.3e} s) in only {:.1} steps, so restitution and friction come out \
                 wrong, and hard impacts may overlap grains too far and stop the run",
            step.dt * tau,
            step.t_col_min * tau,
            1.0 / ratio
        ));
        if ratio > UNSTABLE_DT_OVER_TCOL {
            out.push(format!(
                "integrator.dt_over_tcol = {ratio} is above {UNSTABLE_DT_OVER_TCOL}: in a dense \
                 packing a grain presses on several neighbours at once and vibrates faster \
                 than a lone pair collides, so the integrator can go unstable and create \
                 energy; the energy balance then stops the run"
            ));
        }
    }
    out.extend(gamma_warning(scene));
    out.extend(impact_warning(scene));
    out
}

/// Warns when the drive is too violent for the springs: a grain falling at v_vib onto
/// the base rising at v_vib meets it at 2 v_vib, and an undamped spring stops a grain of
/// mass m (a largest grain, on the base) within an overlap of v sqrt(m / k_n). Above
/// the blow-up limit of 10 % of d the run will likely stop.
pub fn impact_warning(scene: &Scene) -> Option<String> {
    let units = Units::of(scene);
    let v_vib = v_vib_m_s(scene) / units.velocity_m_s();
    let limit = crate::dem::world::CheckLimits::default().max_overlap;
    let overlap = 2.0 * v_vib / scene.contact.k_n.sqrt();
    (overlap > limit).then(|| {
        // k_n that brings the estimate to half the limit.
        let kn_needed = (2.0 * v_vib / (0.5 * limit)).powi(2);
        format!(
            "contact.k_n = {} is too soft for this drive: impacts on the base at up to \
             2 v_vib = {:.0} mm/s would overlap grains by about {:.0} % of d, beyond the {:.0} % \
             at which the run stops with a blow-up; raise contact.k_n to about {kn_needed:.1e} \
             (overlaps shrink as 1/sqrt(k_n)) or lower the amplitude",
            scene.contact.k_n,
            2.0 * v_vib * units.velocity_m_s() * 1e3,
            overlap * 100.0,
            limit * 100.0
        )
    })
}

/// dt / t_col above which a dense packing can make the integrator unstable: a hex
/// packed 2D heap (up to 6 contacts a grain) gains energy at 0.35 (tests/physics/extremes.rs).
pub const UNSTABLE_DT_OVER_TCOL: f64 = 0.3;
