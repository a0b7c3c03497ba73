//! The contact law of the paper, Eq. (2)-(8), written once for 2D and 3D.
//!
//! Normal: linear spring-dashpot, f_n = (k_n delta - eta_n v_n) n, only while the grains
//! overlap (delta > 0). Tangential: a linear spring on the tangential displacement u,
//! integrated while sticking and kept in the tangent plane, truncated at the Coulomb
//! limit |f_t| <= mu |f_n| (no tangential dashpot). Units: d = m = g = 1.
//!
//! Where the paper's text leaves a detail open, [`LawVariant`] names the readings, so
//! that a scene can test one against another (docs/reproduction.md); the default is the
//! reading heapflow has always used.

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
    /// Which reading of the paper's open details.
    pub variant: LawVariant,
}

/// The readings of the contact law where the paper's text allows more than one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LawVariant {
    /// What u does while the contact slips, Eq. (6).
    pub slip: SlipRule,
    /// Which normal force sets the Coulomb limit mu |f_n|.
    pub coulomb: CoulombNormal,
    /// Whether the dashpot may pull the grains together at the end of a contact
    /// (Eq. 4 as written: k_n delta - eta_n v_n < 0 is kept), or f_n is clamped at 0.
    pub no_attraction: bool,
}

/// The tangential spring while the contact slips.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SlipRule {
    /// u is reset each step to the length that puts f_t on the Coulomb limit (Cundall
    /// and Strack's rule; LAMMPS's gran/hooke/history does the same).
    #[default]
    Rescale,
    /// u is not integrated while k_t |u| >= mu |f_n| (Eq. 6 read literally: the integral
    /// runs "only when" the contact sticks) and f_t = -mu |f_n| u/|u|.
    Freeze,
}

/// The normal force in the Coulomb limit mu |f_n|.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CoulombNormal {
    /// The whole normal force, spring and dashpot: |k_n delta - eta_n v_n|.
    #[default]
    Total,
    /// The spring alone: k_n delta.
    Elastic,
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

/// One pair's input to the law: `dx = r_i - r_j` [d], `dv = v_i - v_j` [sqrt(g d)],
/// the radii [d] and angular velocities [sqrt(g/d)] of the two grains.
#[derive(Clone, Copy, Debug)]
pub struct PairIn<D: Dim> {
    /// r_i - r_j [d].
    pub dx: D::V,
    /// v_i - v_j [sqrt(g d)].
    pub dv: D::V,
    /// Radius of grain i [d].
    pub ri: f64,
    /// Radius of grain j [d].
    pub rj: f64,
    /// Angular velocity of grain i [sqrt(g/d)].
    pub wi: D::W,
    /// Angular velocity of grain j [sqrt(g/d)].
    pub wj: D::W,
}

impl<D: Dim> PairIn<D> {
    /// A pair far apart (padding for a short batch; its result is not used).
    #[inline(always)]
    pub fn apart() -> Self {
        PairIn {
            dx: D::up() * 4.0,
            dv: D::V::zero(),
            ri: 0.5,
            rj: 0.5,
            wi: D::W::zero(),
            wj: D::W::zero(),
        }
    }
}

/// Evaluates the contact between grain i and grain j and advances its tangential
/// displacement `u` (the history, oriented as i relative to j) by one step `dt`.
/// The law for one pair: [`evaluate_lanes`] with one lane.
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
    let mut us = [*u];
    let [pf] = evaluate_lanes::<D, 1>(
        law,
        &[PairIn {
            dx,
            dv,
            ri,
            rj,
            wi,
            wj,
        }],
        &mut us,
        dt,
    );
    *u = us[0];
    pf
}

/// The contact law for `L` independent pairs at once: pair `l` is `input[l]` with
/// history `u[l]` (oriented as i relative to j), advanced by one step `dt`. When the
/// grains do not overlap the history is cleared: it lives exactly as long as the
/// contact.
///
/// Without a branch on the data: every case (touching or not, first touch, sticking or
/// sliding) is computed and the right one selected. Each stage runs over all `L` pairs
/// before the next, so the long chains of square roots and divisions of different pairs
/// are independent neighbours in the instruction stream, which the processor overlaps
/// (one pair at a time, the law waits on them: 49 ns a pair in the 3D bench). The
/// arithmetic of each pair is the same for any `L`, so are its bits.
#[inline(always)]
pub fn evaluate_lanes<D: Dim, const L: usize>(
    law: &ContactLaw,
    input: &[PairIn<D>; L],
    u: &mut [D::V; L],
    dt: f64,
) -> [PairForce<D>; L] {
    let mut touching = [false; L];
    let mut n = [D::V::zero(); L];
    let mut delta = [0.0f64; L];
    let mut vn = [0.0f64; L];
    let mut fn_mag = [0.0f64; L];
    for l in 0..L {
        let p = &input[l];
        let rsum = p.ri + p.rj;
        let dist2 = p.dx.norm2();
        touching[l] = dist2 < rsum * rsum;
        let dist = dist2.sqrt();
        // Coincident centres have no defined normal; the overlap check reports them.
        let inv = 1.0 / dist;
        n[l] = if dist > 0.0 { p.dx * inv } else { D::up() };
        delta[l] = rsum - dist;
        vn[l] = p.dv.dot(&n[l]);
        let f = law.kn * delta[l] - law.eta_n * vn[l];
        fn_mag[l] = if law.variant.no_attraction {
            f.max(0.0)
        } else {
            f
        };
    }
    let mut out = [PairForce::none(); L];
    if law.mu == 0.0 {
        // Frictionless: no tangential force, so no history and no torque (and the
        // integrator leaves rotation out).
        for l in 0..L {
            u[l] = D::V::zero();
            out[l] = PairForce {
                force: if touching[l] {
                    n[l] * fn_mag[l]
                } else {
                    D::V::zero()
                },
                torque_i: D::W::zero(),
                torque_j: D::W::zero(),
                overlap: if touching[l] { delta[l] } else { 0.0 },
                touching: touching[l],
            };
        }
        return out;
    }

    let mut u1 = [D::V::zero(); L];
    for l in 0..L {
        let p = &input[l];
        // Relative velocity of the contact points, tangential part (Eq. 7).
        let vt = p.dv - n[l] * vn[l] - D::cross_wv(p.wi * p.ri + p.wj * p.rj, n[l]);
        // Keep u in the current tangent plane (Eq. 6), preserving its length so that
        // the stored elastic energy does not leak as the contact rolls.
        let u0 = u[l];
        let u_len2 = u0.norm2();
        let proj = u0 - n[l] * u0.dot(&n[l]);
        let p2 = proj.norm2();
        let kept = if p2 > 0.0 {
            proj * (u_len2 / p2).sqrt()
        } else {
            D::V::zero()
        };
        let u0 = if u_len2 > 0.0 { kept } else { u0 };
        u1[l] = match law.variant.slip {
            SlipRule::Rescale => u0 + vt * dt,
            // Integrated only while the spring is inside the limit, tested on the u
            // the step starts from; the limit is set below.
            SlipRule::Freeze => u0,
        };
        if law.variant.slip == SlipRule::Freeze {
            let limit = law.mu * coulomb_normal(law, fn_mag[l], delta[l]);
            if (u0 * law.kt).norm2() < limit * limit {
                u1[l] = u0 + vt * dt;
            }
        }
    }
    for l in 0..L {
        let p = &input[l];
        let ft0 = u1[l] * (-law.kt);
        let limit = law.mu * coulomb_normal(law, fn_mag[l], delta[l]);
        let ft2 = ft0.norm2();
        // Sliding: the force sits on the Coulomb cone and (Rescale) the spring is reset
        // to match, or (Freeze) keeps its length.
        let sliding = ft2 > limit * limit;
        let ft = if sliding {
            ft0 * (limit / ft2.sqrt())
        } else {
            ft0
        };
        let u2 = if law.variant.slip == SlipRule::Freeze || !sliding {
            u1[l]
        } else if law.kt > 0.0 {
            ft * (-1.0 / law.kt)
        } else {
            D::V::zero()
        };
        u[l] = if touching[l] { u2 } else { D::V::zero() };
        if touching[l] {
            let nxft = D::cross_vv(n[l], ft);
            out[l] = PairForce {
                force: n[l] * fn_mag[l] + ft,
                torque_i: nxft * (-p.ri),
                torque_j: nxft * (-p.rj),
                overlap: delta[l],
                touching: true,
            };
        }
    }
    out
}

/// |f_n| of the Coulomb limit [m g]: `f` = the normal force (spring and dashpot),
/// `delta` [d] the overlap.
#[inline(always)]
fn coulomb_normal(law: &ContactLaw, f: f64, delta: f64) -> f64 {
    match law.variant.coulomb {
        CoulombNormal::Total => f.abs(),
        CoulombNormal::Elastic => (law.kn * delta).max(0.0),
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

    use crate::dem::dim::Dim2;

    fn law(variant: LawVariant) -> ContactLaw {
        ContactLaw {
            kn: 1e4,
            kt: 1e4 * 2.0 / 7.0,
            eta_n: eta_for_restitution(1e4, 0.8),
            mu: 0.5,
            variant,
        }
    }

    /// Grain i above j, overlapping by `delta` [d], i moving at (vx, vz) relative to j.
    fn pair(
        l: &ContactLaw,
        delta: f64,
        vx: f64,
        vz: f64,
        u: &mut nalgebra::Vector2<f64>,
    ) -> PairForce<Dim2> {
        let dx = Dim2::vec(0.0, 0.0, 1.0 - delta);
        evaluate::<Dim2>(l, dx, Dim2::vec(vx, 0.0, vz), 0.5, 0.5, 0.0, 0.0, u, 1e-4)
    }

    #[test]
    fn eq4_attraction_is_kept_by_default_and_clamped_on_request() {
        // Separating fast at a small overlap: k_n delta - eta_n v_n < 0.
        let mut u = nalgebra::Vector2::zeros();
        let kept = pair(&law(LawVariant::default()), 1e-4, 0.0, 1.0, &mut u);
        assert!(kept.force.y < 0.0, "{:?}", kept.force);
        let clamped = law(LawVariant {
            no_attraction: true,
            ..Default::default()
        });
        let f = pair(&clamped, 1e-4, 0.0, 1.0, &mut u);
        assert_eq!(f.force.y, 0.0);
    }

    #[test]
    fn the_coulomb_limit_takes_the_dashpot_or_only_the_spring() {
        // Sliding sideways while approaching: the dashpot adds to the normal force.
        let (delta, vz) = (1e-3, -0.5);
        for (coulomb, fnorm) in [
            (
                CoulombNormal::Total,
                1e4 * delta - eta_for_restitution(1e4, 0.8) * vz,
            ),
            (CoulombNormal::Elastic, 1e4 * delta),
        ] {
            let l = law(LawVariant {
                coulomb,
                ..Default::default()
            });
            // A spring stretched far past the limit.
            let mut u = nalgebra::Vector2::new(1.0, 0.0);
            let f = pair(&l, delta, 0.0, vz, &mut u);
            assert!(
                (f.force.x.abs() - 0.5 * fnorm).abs() < 1e-9 * fnorm,
                "{coulomb:?}: {f:?}"
            );
        }
    }

    #[test]
    fn a_slipping_spring_is_rescaled_or_frozen() {
        let u0 = nalgebra::Vector2::new(0.01, 0.0);
        let limit_u = 0.5 * 1e4 * 1e-3 / (1e4 * 2.0 / 7.0);
        assert!(u0.x > limit_u);
        let mut u = u0;
        pair(&law(LawVariant::default()), 1e-3, 0.3, 0.0, &mut u);
        assert!(
            (u.x - limit_u).abs() < 1e-12,
            "rescaled to the limit: {u:?}"
        );
        let frozen = law(LawVariant {
            slip: SlipRule::Freeze,
            ..Default::default()
        });
        let mut u = u0;
        let f = pair(&frozen, 1e-3, 0.3, 0.0, &mut u);
        assert_eq!(u, u0, "not integrated while slipping");
        assert!((f.force.x.abs() - 0.5 * 1e4 * 1e-3).abs() < 1e-9, "{f:?}");
        // Inside the limit the spring integrates the sliding velocity, as Rescale does.
        let mut u = nalgebra::Vector2::zeros();
        pair(&frozen, 1e-3, 0.3, 0.0, &mut u);
        assert!((u.x - 0.3 * 1e-4).abs() < 1e-15, "{u:?}");
    }

    /// Why Eq. (6) read literally stops the paper's pile (docs/reproduction.md): a spring
    /// frozen while slipping is not unloaded when the slip reverses, so friction keeps
    /// pushing the grain the way it now moves. Slide past the limit, reverse, and add up
    /// the work of the tangential force on the relative motion: the rescaled spring gives
    /// back at most the elastic energy it holds at the limit, the frozen one far more.
    #[test]
    fn reversed_slip_gets_back_at_most_the_spring_energy_unless_frozen() {
        let (delta, v, dt) = (1e-3, 0.3, 1e-4);
        let base = law(LawVariant::default());
        let f_lim = base.mu * base.kn * delta;
        let e_lim = 0.5 * f_lim * f_lim / base.kt;
        let mut work = Vec::new();
        for slip in [SlipRule::Rescale, SlipRule::Freeze] {
            let l = law(LawVariant {
                slip,
                ..Default::default()
            });
            let mut u = nalgebra::Vector2::zeros();
            for _ in 0..200 {
                pair(&l, delta, v, 0.0, &mut u);
            }
            let w: f64 = (0..200)
                .map(|_| pair(&l, delta, -v, 0.0, &mut u).force.x * -v * dt)
                .sum();
            work.push(w);
        }
        let (rescaled, frozen) = (work[0], work[1]);
        assert!(rescaled <= e_lim * (1.0 + 1e-9), "{rescaled} > {e_lim}");
        // Frozen: the full Coulomb force along the reversed slip, 200 steps long.
        let pushed = f_lim * v * 200.0 * dt;
        assert!(
            (frozen - pushed).abs() < 1e-9 * pushed,
            "{frozen} against {pushed}"
        );
        assert!(frozen > 6.0 * e_lim, "{frozen} against {e_lim}");
    }
}
