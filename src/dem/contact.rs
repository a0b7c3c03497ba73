//! The contact law of the paper, Eq. (2)-(8), written once for 2D and 3D.
//!
//! Normal: linear spring-dashpot, f_n = (k_n delta - eta_n v_n) n, only while the grains
//! overlap (delta > 0). Tangential: a linear spring on the tangential displacement u,
//! integrated while sticking and kept in the tangent plane, truncated at the Coulomb
//! limit |f_t| <= mu |f_n| (no tangential dashpot). Units: d = m = g = 1.

use super::dim::{Dim, Quantity};

/// Contact constants, dimensionless.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactLaw {
    /// Normal spring constant k_n [m g / d].
    pub kn: f64,
    /// Tangential spring constant k_t [m g / d].
    pub kt: f64,
    /// Normal viscous constant eta_n [m sqrt(g/d)], the same for every pair (Eq. 4).
    pub eta_n: f64,
    /// Microscopic friction coefficient mu_m.
    pub mu: f64,
}

/// eta_n that gives the restitution coefficient `e` to a pair of two largest grains
/// (reduced mass m/2), Eq. (11)-(12): eta^2 = ln(e)^2 (2 k_n / m) / (pi^2 + ln(e)^2).
pub fn eta_for_restitution(kn: f64, e: f64) -> f64 {
    let l2 = e.ln().powi(2);
    (l2 * 2.0 * kn / (std::f64::consts::PI.powi(2) + l2)).sqrt()
}

/// Duration of a collision between two grains of reduced mass `m_eff` [m] under the
/// linear spring-dashpot: pi / sqrt(k_n/m_eff - (eta_n / (2 m_eff))^2); Eq. (12) is the
/// case m_eff = 1/2. `None` when the pair is overdamped (no rebound).
pub fn collision_time(kn: f64, eta_n: f64, m_eff: f64) -> Option<f64> {
    let w2 = kn / m_eff - (eta_n / (2.0 * m_eff)).powi(2);
    (w2 > 0.0).then(|| std::f64::consts::PI / w2.sqrt())
}

/// Restitution coefficient of a pair of reduced mass `m_eff` (None when overdamped).
pub fn restitution(kn: f64, eta_n: f64, m_eff: f64) -> Option<f64> {
    collision_time(kn, eta_n, m_eff).map(|t| (-eta_n / (2.0 * m_eff) * t).exp())
}

/// Result of one contact evaluation, the force and torques it adds.
#[derive(Clone, Copy, Debug)]
pub struct PairForce<D: Dim> {
    /// Force on grain i (grain j receives the opposite) [m g].
    pub force: D::V,
    /// Torque on grain i [m g d].
    pub torque_i: D::W,
    /// Torque on grain j [m g d].
    pub torque_j: D::W,
    /// Overlap delta [d] (0 when not touching).
    pub overlap: f64,
    /// The grains touch (centre distance below the sum of the radii).
    pub touching: bool,
}

impl<D: Dim> PairForce<D> {
    /// No contact.
    #[inline(always)]
    pub fn none() -> Self {
        PairForce {
            force: D::V::zero(),
            torque_i: D::W::zero(),
            torque_j: D::W::zero(),
            overlap: 0.0,
            touching: false,
        }
    }
}

/// Evaluates the contact between grain i and grain j and advances its tangential
/// displacement `u` (the history, oriented as i relative to j) by one step `dt`.
///
/// `dx = r_i - r_j`, `dv = v_i - v_j`. When the grains do not overlap the history is
/// cleared: it lives exactly as long as the contact.
///
/// Without a branch on the data: every case (touching or not, first touch, sticking or
/// sliding) is computed and the right one selected. The force stage calls it only for
/// the pairs that touch or still carry history (a few in ten), one after another; with
/// no mispredicted branch between them the processor overlaps their long chains of
/// square roots and divisions.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub fn evaluate<D: Dim>(
    law: &ContactLaw,
    dx: D::V,
    dv: D::V,
    ri: f64,
    rj: f64,
    wi: D::W,
    wj: D::W,
    u: &mut D::V,
    dt: f64,
) -> PairForce<D> {
    let rsum = ri + rj;
    let dist2 = dx.norm2();
    let touching = dist2 < rsum * rsum;
    let dist = dist2.sqrt();
    // Coincident centres have no defined normal; the overlap check reports them.
    let inv = 1.0 / dist;
    let n = if dist > 0.0 { dx * inv } else { D::up() };
    let delta = rsum - dist;
    let vn = dv.dot(&n);
    let fn_mag = law.kn * delta - law.eta_n * vn;
    if law.mu == 0.0 {
        // Frictionless: no tangential force, so no history and no torque (and the
        // integrator leaves rotation out).
        *u = D::V::zero();
        return PairForce {
            force: if touching { n * fn_mag } else { D::V::zero() },
            torque_i: D::W::zero(),
            torque_j: D::W::zero(),
            overlap: if touching { delta } else { 0.0 },
            touching,
        };
    }

    // Relative velocity of the contact points, tangential part (Eq. 7).
    let vt = dv - n * vn - D::cross_wv(wi * ri + wj * rj, n);

    // Keep u in the current tangent plane (Eq. 6), preserving its length so that the
    // stored elastic energy does not leak as the contact rolls.
    let u0 = *u;
    let u_len2 = u0.norm2();
    let proj = u0 - n * u0.dot(&n);
    let p2 = proj.norm2();
    let kept = if p2 > 0.0 {
        proj * (u_len2 / p2).sqrt()
    } else {
        D::V::zero()
    };
    let u1 = if u_len2 > 0.0 { kept } else { u0 } + vt * dt;

    let ft0 = u1 * (-law.kt);
    let limit = law.mu * fn_mag.abs();
    let ft2 = ft0.norm2();
    // Sliding: the force sits on the Coulomb cone and the spring is reset to match.
    let sliding = ft2 > limit * limit;
    let ft = if sliding {
        ft0 * (limit / ft2.sqrt())
    } else {
        ft0
    };
    let u2 = if sliding && law.kt > 0.0 {
        ft * (-1.0 / law.kt)
    } else if sliding {
        D::V::zero()
    } else {
        u1
    };
    *u = if touching { u2 } else { D::V::zero() };
    if !touching {
        return PairForce::none();
    }
    let force = n * fn_mag + ft;
    let nxft = D::cross_vv(n, ft);
    PairForce {
        force,
        torque_i: nxft * (-ri),
        torque_j: nxft * (-rj),
        overlap: delta,
        touching: true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_values_for_e_08() {
        let eta = eta_for_restitution(1e4, 0.8);
        assert!((eta - 10.0197).abs() < 1e-3, "eta = {eta}");
        let t = collision_time(1e4, eta, 0.5).unwrap();
        assert!((t - 0.022270).abs() < 1e-5, "t_col = {t}");
        let e = restitution(1e4, eta, 0.5).unwrap();
        assert!((e - 0.8).abs() < 1e-12);
    }
}
