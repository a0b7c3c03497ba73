//! Least-squares fits of the nonlinear diffusion transport (NDT) model, the paper's
//! Eq. (1) (depth-averaged velocity, c) and Eq. (16) (surface velocity, c_0, same form):
//!
//!   v = (c v_vib / mu^2) s / (1 - (s / mu)^2),   s = |grad h|.
//!
//! Unweighted least squares on v. For a given mu the model is linear in c, so c is
//! eliminated in closed form (variable projection) and the residual sum RSS(mu) is
//! minimised over mu alone:
//! - [`MuMode::Fixed`]: c only (the laboratory convention mu = tan theta_c); points with
//!   s >= mu lie where the model diverges and are left out by the caller (see
//!   [`super::NdtAccumulator`]); here they are an error.
//! - [`MuMode::Free`]: mu is searched on mu = s_max + exp(u), so it always stays above the
//!   largest slope used (the model diverges at s = mu): a scan of u over
//!   [ln(1e-4 s_max), ln(19 s_max)], then a golden-section refinement. A minimum on
//!   either end of the range is no fit (the data show no divergence, or demand one at
//!   their own largest slope) and is reported as an error.
//!
//! Standard errors come from the Jacobian at the optimum: cov = sigma^2 (J^T J)^-1 with
//! sigma^2 = RSS / (n - p), p the number of parameters fitted.

use nalgebra::{Matrix2, Vector2};

/// How mu is treated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MuMode {
    /// mu held at this value [1]; only c is fitted.
    Fixed(f64),
    /// mu fitted with c.
    Free,
}

/// A fitted model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NdtParams {
    /// [1] conversion efficiency (c or c_0).
    pub c: f64,
    /// [1] standard error of c.
    pub c_err: f64,
    /// [1] friction coefficient (fitted, or the fixed value).
    pub mu: f64,
    /// [1] its standard error (0 when fixed).
    pub mu_err: f64,
    /// [1] points used.
    pub n: usize,
    /// [m^2/s^2] residual sum of squares.
    pub rss: f64,
}

/// Why a fit was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum NdtFitError {
    #[error("{n} points, need at least {need}")]
    TooFewPoints { n: usize, need: usize },
    #[error("point {index}: {why}")]
    BadPoint { index: usize, why: String },
    #[error("{0}")]
    Degenerate(String),
}

/// [m/s] Eq. (1)/(16) at slope `s` [1]; NaN for s >= mu.
pub fn ndt_velocity(s: f64, c: f64, mu: f64, v_vib: f64) -> f64 {
    if s.abs() >= mu {
        return f64::NAN;
    }
    c * v_vib * s / (mu * mu - s * s)
}

/// Fits (s, v) pairs (s > 0, finite v [m/s]) with `v_vib` [m/s].
pub fn fit_ndt(points: &[(f64, f64)], v_vib: f64, mode: MuMode) -> Result<NdtParams, NdtFitError> {
    if !(v_vib.is_finite() && v_vib > 0.0) {
        return Err(NdtFitError::Degenerate(format!(
            "v_vib = {v_vib} m/s is not a positive velocity"
        )));
    }
    for (index, &(s, v)) in points.iter().enumerate() {
        if !(s.is_finite() && s > 0.0 && v.is_finite()) {
            return Err(NdtFitError::BadPoint {
                index,
                why: format!("(s, v) = ({s}, {v}): need s > 0 and a finite v"),
            });
        }
    }
    let n = points.len();
    match mode {
        MuMode::Fixed(mu) => {
            if !(mu.is_finite() && mu > 0.0) {
                return Err(NdtFitError::Degenerate(format!(
                    "fixed mu = {mu} is not positive"
                )));
            }
            if n < 2 {
                return Err(NdtFitError::TooFewPoints { n, need: 2 });
            }
            if let Some(index) = points.iter().position(|p| p.0 >= mu) {
                return Err(NdtFitError::BadPoint {
                    index,
                    why: format!(
                        "slope {} >= fixed mu {mu}: the model diverges",
                        points[index].0
                    ),
                });
            }
            let p = project(points, v_vib, mu);
            let sigma2 = p.rss / (n - 1) as f64;
            Ok(NdtParams {
                c: p.c,
                c_err: (sigma2 / p.sgg).sqrt(),
                mu,
                mu_err: 0.0,
                n,
                rss: p.rss,
            })
        }
        MuMode::Free => {
            if n < 3 {
                return Err(NdtFitError::TooFewPoints { n, need: 3 });
            }
            let s_max = points.iter().map(|p| p.0).fold(0.0, f64::max);
            let s_min = points.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
            if s_max - s_min <= 1e-9 * s_max {
                return Err(NdtFitError::Degenerate(
                    "all slopes equal: c and mu cannot be told apart".into(),
                ));
            }
            let mu_of = |u: f64| s_max + u.exp();
            let rss = |u: f64| project(points, v_vib, mu_of(u)).rss;
            let (u_lo, u_hi) = ((1e-4 * s_max).ln(), (19.0 * s_max).ln());
            const STEPS: usize = 120;
            let us: Vec<f64> = (0..=STEPS)
                .map(|k| u_lo + (u_hi - u_lo) * k as f64 / STEPS as f64)
                .collect();
            let vals: Vec<f64> = us.iter().map(|&u| rss(u)).collect();
            let k = (0..vals.len())
                .min_by(|&a, &b| vals[a].total_cmp(&vals[b]))
                .unwrap_or(0);
            if k == 0 || k == STEPS {
                return Err(NdtFitError::Degenerate(format!(
                    "least squares want mu {} the slopes used ({:.4}..{:.4}): no divergence to fit",
                    if k == 0 {
                        "at the largest of"
                    } else {
                        "far above"
                    },
                    s_min,
                    s_max
                )));
            }
            let u = golden(&rss, us[k - 1], us[k + 1]);
            let mu = mu_of(u);
            let p = project(points, v_vib, mu);
            // Jacobian in (c, mu): dv/dc = g, dv/dmu = -2 c v_vib s mu / (mu^2 - s^2)^2.
            let mut jtj = Matrix2::zeros();
            for &(s, _) in points {
                let d = mu * mu - s * s;
                let j = Vector2::new(v_vib * s / d, -2.0 * p.c * v_vib * s * mu / (d * d));
                jtj += j * j.transpose();
            }
            let cov = jtj.try_inverse().ok_or_else(|| {
                NdtFitError::Degenerate("singular normal matrix at the optimum".into())
            })? * (p.rss / (n - 2) as f64);
            Ok(NdtParams {
                c: p.c,
                c_err: cov[(0, 0)].max(0.0).sqrt(),
                mu,
                mu_err: cov[(1, 1)].max(0.0).sqrt(),
                n,
                rss: p.rss,
            })
        }
    }
}

struct Projection {
    c: f64,
    rss: f64,
    /// sum of g^2, g = dv/dc.
    sgg: f64,
}

/// The best c for a given mu, in closed form, and its residual sum.
fn project(points: &[(f64, f64)], v_vib: f64, mu: f64) -> Projection {
    let (mut sgg, mut sgv) = (0.0, 0.0);
    for &(s, v) in points {
        let g = v_vib * s / (mu * mu - s * s);
        sgg += g * g;
        sgv += g * v;
    }
    let c = sgv / sgg;
    let rss = points
        .iter()
        .map(|&(s, v)| {
            let r = v - c * v_vib * s / (mu * mu - s * s);
            r * r
        })
        .sum();
    Projection { c, rss, sgg }
}

/// Minimum of `f` on [a, b] by golden-section search (to a relative width of 1e-12).
fn golden(f: &impl Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let mut x1 = b - g * (b - a);
    let mut x2 = a + g * (b - a);
    let (mut f1, mut f2) = (f(x1), f(x2));
    for _ in 0..200 {
        if (b - a).abs() <= 1e-12 * (1.0 + a.abs()) {
            break;
        }
        if f1 <= f2 {
            b = x2;
            x2 = x1;
            f2 = f1;
            x1 = b - g * (b - a);
            f1 = f(x1);
        } else {
            a = x1;
            x1 = x2;
            f1 = f2;
            x2 = a + g * (b - a);
            f2 = f(x2);
        }
    }
    0.5 * (a + b)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn exact(c: f64, mu: f64, v_vib: f64, s_max: f64) -> Vec<(f64, f64)> {
        (1..=60)
            .map(|k| {
                let s = s_max * k as f64 / 60.0;
                (s, ndt_velocity(s, c, mu, v_vib))
            })
            .collect()
    }

    #[test]
    fn an_exact_model_is_recovered_free_and_fixed() {
        let pts = exact(0.068, 0.35, 0.05, 0.32);
        let f = fit_ndt(&pts, 0.05, MuMode::Free).unwrap();
        assert!((f.c / 0.068 - 1.0).abs() < 1e-6, "{f:?}");
        assert!((f.mu / 0.35 - 1.0).abs() < 1e-7, "{f:?}");
        assert!(f.c_err < 1e-8 && f.mu_err < 1e-8 && f.n == 60, "{f:?}");
        let f = fit_ndt(&pts, 0.05, MuMode::Fixed(0.35)).unwrap();
        assert!(
            (f.c / 0.068 - 1.0).abs() < 1e-12 && f.mu_err == 0.0,
            "{f:?}"
        );
    }

    #[test]
    fn errors_scale_with_the_scatter() {
        // Alternating +-5 % on v: the fit stays near the truth, with errors of that order.
        let pts: Vec<(f64, f64)> = exact(0.068, 0.35, 0.05, 0.32)
            .into_iter()
            .enumerate()
            .map(|(k, (s, v))| (s, v * if k % 2 == 0 { 1.05 } else { 0.95 }))
            .collect();
        let f = fit_ndt(&pts, 0.05, MuMode::Free).unwrap();
        assert!(
            (f.c / 0.068 - 1.0).abs() < 0.1 && (f.mu / 0.35 - 1.0).abs() < 0.02,
            "{f:?}"
        );
        assert!(
            f.c_err > 1e-4 && f.c_err < 0.02 && f.mu_err > 1e-4 && f.mu_err < 0.02,
            "{f:?}"
        );
    }

    #[test]
    fn bad_inputs_are_refused_with_reasons() {
        let pts = exact(0.068, 0.35, 0.05, 0.32);
        assert!(matches!(
            fit_ndt(&pts, 0.05, MuMode::Fixed(0.3)),
            Err(NdtFitError::BadPoint { .. })
        ));
        assert!(matches!(
            fit_ndt(&pts[..2], 0.05, MuMode::Free),
            Err(NdtFitError::TooFewPoints { n: 2, need: 3 })
        ));
        // A straight line: no divergence, mu runs to the top of its range.
        let line: Vec<(f64, f64)> = (1..20)
            .map(|k| (k as f64 * 0.01, k as f64 * 1e-3))
            .collect();
        assert!(matches!(
            fit_ndt(&line, 0.05, MuMode::Free),
            Err(NdtFitError::Degenerate(_))
        ));
        assert!(matches!(
            fit_ndt(&[(0.0, 1.0), (0.1, 1.0)], 0.05, MuMode::Fixed(0.3)),
            Err(NdtFitError::BadPoint { index: 0, .. })
        ));
    }

    #[test]
    fn thousands_of_points_recover_mu() {
        let pts: Vec<(f64, f64)> = (0..5000)
            .map(|k| {
                let s = 0.05 + 0.27 * (k as f64 / 5000.0);
                (
                    s,
                    ndt_velocity(s, 0.068, 0.35, 0.05)
                        * (1.0 + 0.02 * ((k * 7919 % 13) as f64 - 6.0) / 6.0),
                )
            })
            .collect();
        // No clock here: benches/kernels.rs (ndt_fit) measures the speed.
        let f = fit_ndt(&pts, 0.05, MuMode::Free).unwrap();
        assert!((f.mu / 0.35 - 1.0).abs() < 0.01, "{f:?}");
    }
}
