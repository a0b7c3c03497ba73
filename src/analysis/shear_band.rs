//! The shear band structure of a DEM pile (paper Sec. IV B): Eq. (18)
//! v_t = v_t0 exp(-z'/h_s) fitted to the upper half (0 <= z' < h/2, [`FitWindow`]) of each
//! time-averaged velocity profile (`heapflow_msgs/msg/VelocityProfile`) with h > 5 d,
//! and Eq. (19) h_s / h = a |grad h| through the origin over all fitted profiles. A
//! library module (no ROS): the analysis node feeds it the profiles and the slopes it
//! measures on `/profile`, and publishes the `heapflow_msgs/msg/ShearBand` it returns.
//!
//! Fit of Eq. (18): weighted nonlinear least squares (Levenberg-Marquardt) in
//! (v_t0, k = 1/h_s), started from a log-linear fit of the positive bins. Nonlinear
//! rather than log-linear because deep bins hold velocities near zero whose noise makes
//! ln v_t meaningless (and undefined where v_t <= 0): in the nonlinear fit such bins are
//! ordinary data points that pull the curve towards zero, as they should. Bins used:
//! depth centre 0 <= z' < h/2 (the bins above the surface line hold only the grains that
//! protrude above it, where Eq. (18) does not apply), a finite mean velocity (empty bins
//! are NaN in the message and are skipped) and a non-zero occupancy. Weights: the bin's
//! occupancy (grain samples per step), since a bin mean over N samples has a variance
//! ~ 1/N; the partly filled bins just below the surface count less. Standard errors come
//! from the covariance s^2 (J^T W J)^-1 with s^2 the weighted residual variance, so they
//! do not depend on the weights' scale; that of h_s = 1/k is sigma_k / k^2.
//!
//! Fit of Eq. (19): ordinary least squares through the origin over the points
//! (|grad h|, h_s/h) of every valid profile whose slope is known, as the paper's "linear
//! least-squares method"; a = sum(x y) / sum(x^2), its standard error
//! sqrt(sum (y - a x)^2 / (n - 1) / sum(x^2)).

use crate::io::msgs::{ShearBand, VelocityProfile};

/// Profiles thinner than this many grain diameters are not fitted (paper: h > 5 d).
pub const MIN_THICKNESS_D: f64 = 5.0;
/// Fewest bins an Eq. (18) fit uses (two parameters and a residual).
pub const MIN_BINS: usize = 3;

/// Why an Eq. (18) fit gave nothing.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// Too few usable points.
    #[error("{n} usable bins, at least {MIN_BINS} are needed")]
    TooFewPoints {
        /// Usable points.
        n: usize,
    },
    /// Fewer than two bins with v_t > 0: no decay to start from.
    #[error("{n} bins with a positive velocity, at least 2 are needed")]
    TooFewPositive {
        /// Points with v > 0.
        n: usize,
    },
    /// The best fit does not decay with depth (k <= 0) or has v_t0 <= 0.
    #[error("the best fit does not decay with depth: v_t0 = {v_t0:e}, 1/h_s = {k:e}")]
    NoDecay {
        /// Fitted v_t0.
        v_t0: f64,
        /// Fitted 1/h_s.
        k: f64,
    },
    /// The iteration did not converge or the normal matrix is singular.
    #[error("the fit did not converge")]
    NotConverged,
}

/// Result of an Eq. (18) fit, in the units of the data.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExpFit {
    /// Surface velocity v_t0.
    pub v_t0: f64,
    /// Its standard error.
    pub v_t0_err: f64,
    /// Characteristic thickness h_s.
    pub h_s: f64,
    /// Its standard error.
    pub h_s_err: f64,
    /// Points used.
    pub n_points: usize,
    /// Weighted rms residual, in the units of v.
    pub rms: f64,
}

/// Weighted nonlinear least-squares fit of v = v_t0 exp(-z / h_s) to `points`
/// (z, v, weight); points with a non-finite value or a weight <= 0 are skipped.
pub fn fit_exponential(points: &[(f64, f64, f64)]) -> Result<ExpFit, FitError> {
    let pts: Vec<(f64, f64, f64)> = points
        .iter()
        .copied()
        .filter(|&(z, v, w)| z.is_finite() && v.is_finite() && w.is_finite() && w > 0.0)
        .collect();
    let n = pts.len();
    if n < MIN_BINS {
        return Err(FitError::TooFewPoints { n });
    }
    // Start: ln v = ln v_t0 - k z over the positive points, weighted by w v^2 (the
    // variance of ln v is that of v over v^2).
    let positive: Vec<(f64, f64, f64)> = pts.iter().copied().filter(|p| p.1 > 0.0).collect();
    if positive.len() < 2 {
        return Err(FitError::TooFewPositive { n: positive.len() });
    }
    let (mut sw, mut sz, mut sy, mut szz, mut szy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for &(z, v, w) in &positive {
        let ww = w * v * v;
        let y = v.ln();
        sw += ww;
        sz += ww * z;
        sy += ww * y;
        szz += ww * z * z;
        szy += ww * z * y;
    }
    let vzz = szz - sz * sz / sw;
    let z_span = pts
        .iter()
        .map(|p| p.0.abs())
        .fold(0.0, f64::max)
        .max(1e-300);
    let mut k = if vzz > 0.0 {
        -(szy - sz * sy / sw) / vzz
    } else {
        1.0 / z_span
    };
    if !(k.is_finite() && k > 0.0) {
        k = 1.0 / z_span;
    }
    // For a fixed k the best v_t0 is linear: start there.
    let best_v0 = |k: f64| {
        let (mut num, mut den) = (0.0, 0.0);
        for &(z, v, w) in &pts {
            let e = (-k * z).exp();
            num += w * v * e;
            den += w * e * e;
        }
        num / den
    };
    let mut v0 = best_v0(k);
    let cost = |v0: f64, k: f64| -> f64 {
        pts.iter()
            .map(|&(z, v, w)| {
                let r = v - v0 * (-k * z).exp();
                w * r * r
            })
            .sum()
    };
    let normal = |v0: f64, k: f64| -> ([f64; 3], [f64; 2]) {
        // A = J^T W J (a00, a01, a11), g = J^T W r.
        let (mut a00, mut a01, mut a11, mut g0, mut g1) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for &(z, v, w) in &pts {
            let e = (-k * z).exp();
            let (j0, j1) = (e, -z * v0 * e);
            let r = v - v0 * e;
            a00 += w * j0 * j0;
            a01 += w * j0 * j1;
            a11 += w * j1 * j1;
            g0 += w * j0 * r;
            g1 += w * j1 * r;
        }
        ([a00, a01, a11], [g0, g1])
    };
    let mut s = cost(v0, k);
    let mut lambda = 1e-3;
    let mut converged = false;
    for _ in 0..500 {
        let ([a00, a01, a11], [g0, g1]) = normal(v0, k);
        let (d00, d11) = (a00 * (1.0 + lambda), a11 * (1.0 + lambda));
        let det = d00 * d11 - a01 * a01;
        if !(det.is_finite() && det > 0.0) {
            break;
        }
        let dv = (d11 * g0 - a01 * g1) / det;
        let dk = (d00 * g1 - a01 * g0) / det;
        let (nv, nk) = (v0 + dv, k + dk);
        let ns = cost(nv, nk);
        if ns.is_finite() && ns <= s {
            let small =
                dv.abs() <= 1e-12 * v0.abs().max(1e-300) && dk.abs() <= 1e-12 * k.abs().max(1e-300);
            let flat = s - ns <= 1e-15 * s;
            v0 = nv;
            k = nk;
            s = ns;
            lambda = (lambda * 0.1).max(1e-12);
            if small || (flat && lambda <= 1e-6) || s == 0.0 {
                converged = true;
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e12 {
                // No step lowers the cost: at the minimum to within round-off.
                converged = true;
                break;
            }
        }
    }
    if !(converged && v0.is_finite() && k.is_finite()) {
        return Err(FitError::NotConverged);
    }
    if k <= 0.0 || v0 <= 0.0 {
        return Err(FitError::NoDecay { v_t0: v0, k });
    }
    let ([a00, a01, a11], _) = normal(v0, k);
    let det = a00 * a11 - a01 * a01;
    if !(det.is_finite() && det > 0.0) {
        return Err(FitError::NotConverged);
    }
    let sw: f64 = pts.iter().map(|p| p.2).sum();
    // Residual variance per unit weight, n - 2 degrees of freedom.
    let s2 = s / (n - 2) as f64;
    let var_v0 = s2 * a11 / det;
    let var_k = s2 * a00 / det;
    Ok(ExpFit {
        v_t0: v0,
        v_t0_err: var_v0.max(0.0).sqrt(),
        h_s: 1.0 / k,
        h_s_err: var_k.max(0.0).sqrt() / (k * k),
        n_points: n,
        rms: (s / sw).sqrt(),
    })
}

/// Result of a least-squares fit y = a x through the origin.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OriginFit {
    /// Slope a.
    pub a: f64,
    /// Its standard error (NaN with a single point).
    pub a_err: f64,
    /// Points used.
    pub n: usize,
}

/// Least squares y = a x over the finite points; `None` without a point with x != 0.
pub fn fit_through_origin(points: impl Iterator<Item = (f64, f64)>) -> Option<OriginFit> {
    let pts: Vec<(f64, f64)> = points
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .collect();
    let sxx: f64 = pts.iter().map(|p| p.0 * p.0).sum();
    if pts.is_empty() || sxx <= 0.0 {
        return None;
    }
    let a = pts.iter().map(|p| p.0 * p.1).sum::<f64>() / sxx;
    let n = pts.len();
    let a_err = if n > 1 {
        let ss: f64 = pts.iter().map(|p| (p.1 - a * p.0).powi(2)).sum();
        (ss / (n - 1) as f64 / sxx).sqrt()
    } else {
        f64::NAN
    };
    Some(OriginFit { a, a_err, n })
}

/// Eq. (18) for one position of a profile message, SI units.
#[derive(Clone, Debug, PartialEq)]
pub struct ProfileFit {
    /// [m] analysis position.
    pub r: f64,
    /// [m] h of the profile.
    pub height: f64,
    /// The fit, or why there is none (`Err` also for a profile thinner than 5 d).
    pub fit: Result<ExpFit, ProfileFitError>,
}

/// Why a profile was not fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProfileFitError {
    /// h <= 5 d (or not finite).
    #[error("h = {h:e} m is not above 5 d = {min:e} m")]
    TooThin {
        /// [m] h.
        h: f64,
        /// [m] 5 d.
        min: f64,
    },
    /// The fit failed.
    #[error(transparent)]
    Fit(#[from] FitError),
}

/// A message whose arrays do not fit together, or a caller's slopes that do not fit it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("VelocityProfile stamped {stamp_s} s: {what}")]
pub struct ShearBandError {
    /// [s] stamp of the message.
    pub stamp_s: f64,
    /// What is wrong.
    pub what: String,
}

/// Checks the array lengths of `vp` against its `r` and `n_bins`.
fn check_profile(vp: &VelocityProfile) -> Result<(), ShearBandError> {
    let err = |what: String| ShearBandError {
        stamp_s: vp.header.stamp.as_secs_f64(),
        what,
    };
    let m = vp.r.len();
    let n = vp.n_bins as usize;
    if vp.height.len() != m {
        return Err(err(format!(
            "`height` has {} entries for {m} positions in `r`",
            vp.height.len()
        )));
    }
    for (name, len) in [
        ("depth", vp.depth.len()),
        ("v_t", vp.v_t.len()),
        ("occupancy", vp.occupancy.len()),
    ] {
        if len != m * n {
            return Err(err(format!(
                "`{name}` has {len} entries, {m} positions x n_bins {n} = {} expected",
                m * n
            )));
        }
    }
    Ok(())
}

/// Eq. (18) for position `k` of `vp`, for grains of diameter `grain_diameter` [m],
/// over the depths of `window`. `vp` must have consistent array lengths (see
/// [`ShearBandAnalysis::add`]).
pub fn fit_profile(
    vp: &VelocityProfile,
    k: usize,
    grain_diameter: f64,
    window: FitWindow,
) -> ProfileFit {
    let n = vp.n_bins as usize;
    let h = vp.height[k] as f64;
    let r = vp.r[k] as f64;
    let min = MIN_THICKNESS_D * grain_diameter;
    if !h.is_finite() || h <= min {
        return ProfileFit {
            r,
            height: h,
            fit: Err(ProfileFitError::TooThin { h, min }),
        };
    }
    let pts: Vec<(f64, f64, f64)> = (k * n..(k + 1) * n)
        .map(|i| (vp.depth[i] as f64, vp.v_t[i] as f64, vp.occupancy[i] as f64))
        .filter(|&(z, _, _)| z >= 0.0 && z < window.limit(h, grain_diameter))
        .collect();
    ProfileFit {
        r,
        height: h,
        fit: fit_exponential(&pts).map_err(ProfileFitError::from),
    }
}

/// The depths of a profile that Eq. (18) is fitted on.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum FitWindow {
    /// 0 <= z' < h/2: the half nearest the surface, the paper's "upper halves".
    #[default]
    UpperHalf,
    /// 0 <= z' < this many grain diameters [d] (at most h), whatever the profile's
    /// thickness: to see whether h_s's dependence on h comes from a window that grows
    /// with h.
    Depth(f64),
}

impl FitWindow {
    /// A fixed window of `z` grain diameters, refused unless `z` is a positive number:
    /// the one check of the CLI flag, the campaign key and [`ShearBandAnalysis::with_window`].
    pub fn depth(z: f64) -> Result<FitWindow, String> {
        if z.is_finite() && z > 0.0 {
            Ok(FitWindow::Depth(z))
        } else {
            Err(format!(
                "the fit depth must be a positive number of grain diameters, got {z} d"
            ))
        }
    }

    /// [m] the depth above which bins of a profile `h` [m] thick, of grains of
    /// diameter `d` [m], are fitted.
    pub fn limit(self, h: f64, d: f64) -> f64 {
        match self {
            FitWindow::UpperHalf => 0.5 * h,
            FitWindow::Depth(z) => (z * d).min(h),
        }
    }
}

/// [1] Largest relative standard error of h_s for a profile to enter Eq. (19).
pub const MAX_REL_ERR_H_S: f64 = 0.5;

/// One point of Eq. (19) (Fig. 4f-4h).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScalingPoint {
    /// [s] stamp of the profile.
    pub t: f64,
    /// [m] analysis position.
    pub r: f64,
    /// [1] |grad h|.
    pub slope: f64,
    /// [m] h.
    pub height: f64,
    /// [m/s] v_t0.
    pub v_t0: f64,
    /// [m] h_s.
    pub h_s: f64,
    /// [1] h_s / h.
    pub h_s_over_h: f64,
}

/// One bin of a fitted profile scaled by its fit (Fig. 4e).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CollapsedPoint {
    /// [1] z' / h_s.
    pub depth: f64,
    /// [1] v_t / v_t0.
    pub velocity: f64,
    /// The bin was in the fitted range ([`FitWindow`], e.g. 0 <= z' < h/2).
    pub fitted: bool,
}

/// Fits every profile it is given and keeps the Eq. (19) data of all of them.
#[derive(Clone, Debug)]
pub struct ShearBandAnalysis {
    grain_diameter: f64,
    window: FitWindow,
    scaling: Vec<ScalingPoint>,
    collapsed: Vec<CollapsedPoint>,
}

impl ShearBandAnalysis {
    /// An empty analysis for grains of diameter `grain_diameter` [m] (the scene's d,
    /// which sets the h > 5 d rule).
    pub fn new(grain_diameter: f64) -> Result<ShearBandAnalysis, String> {
        if !(grain_diameter.is_finite() && grain_diameter > 0.0) {
            return Err(format!(
                "shear band analysis: the grain diameter must be a positive length, got {grain_diameter} m"
            ));
        }
        Ok(ShearBandAnalysis {
            grain_diameter,
            window: FitWindow::UpperHalf,
            scaling: Vec::new(),
            collapsed: Vec::new(),
        })
    }

    /// The same analysis fitting Eq. (18) over `window` (default: the upper half).
    /// A fixed depth must be a positive number of grain diameters.
    pub fn with_window(mut self, window: FitWindow) -> Result<ShearBandAnalysis, String> {
        if let FitWindow::Depth(z) = window {
            FitWindow::depth(z).map_err(|e| format!("shear band analysis: {e}"))?;
        }
        self.window = window;
        Ok(self)
    }

    /// Fits Eq. (18) at every position of `vp`, adds the valid ones with a finite slope
    /// to Eq. (19), and returns the `/shear_band` message. `slopes` are dh/dr (or
    /// |grad h|; the magnitude is used) at `vp.r`, one per position, NaN where unknown
    /// (such a profile is fitted but left out of Eq. 19).
    pub fn add(
        &mut self,
        vp: &VelocityProfile,
        slopes: &[f64],
    ) -> Result<ShearBand, ShearBandError> {
        check_profile(vp)?;
        if slopes.len() != vp.r.len() {
            return Err(ShearBandError {
                stamp_s: vp.header.stamp.as_secs_f64(),
                what: format!("{} slopes given for {} positions", slopes.len(), vp.r.len()),
            });
        }
        let t = vp.header.stamp.as_secs_f64();
        let n = vp.n_bins as usize;
        let mut msg = ShearBand {
            header: vp.header.clone(),
            r: vp.r.clone(),
            slope: slopes.iter().map(|s| s.abs() as f32).collect(),
            height: vp.height.clone(),
            ..Default::default()
        };
        for (k, &slope) in slopes.iter().enumerate() {
            let pf = fit_profile(vp, k, self.grain_diameter, self.window);
            match pf.fit {
                Ok(f) => {
                    msg.v_t0.push(f.v_t0 as f32);
                    msg.h_s.push(f.h_s as f32);
                    msg.h_s_over_h.push((f.h_s / pf.height) as f32);
                    msg.valid.push(true);
                    // A profile whose decay the upper half cannot resolve (h_s far
                    // above h, or h_s known to no better than half its value) would
                    // dominate the least-squares line of Eq. (19); it is fitted and
                    // published, but kept out of a.
                    let resolved = f.h_s < pf.height && f.h_s_err < MAX_REL_ERR_H_S * f.h_s;
                    if slope.is_finite() && resolved {
                        self.scaling.push(ScalingPoint {
                            t,
                            r: pf.r,
                            slope: slope.abs(),
                            height: pf.height,
                            v_t0: f.v_t0,
                            h_s: f.h_s,
                            h_s_over_h: f.h_s / pf.height,
                        });
                    }
                    for i in k * n..(k + 1) * n {
                        let (z, v) = (vp.depth[i] as f64, vp.v_t[i] as f64);
                        if z >= 0.0 && v.is_finite() {
                            self.collapsed.push(CollapsedPoint {
                                depth: z / f.h_s,
                                velocity: v / f.v_t0,
                                fitted: z < self.window.limit(pf.height, self.grain_diameter)
                                    && vp.occupancy[i] > 0.0,
                            });
                        }
                    }
                }
                Err(_) => {
                    msg.v_t0.push(f32::NAN);
                    msg.h_s.push(f32::NAN);
                    msg.h_s_over_h.push(f32::NAN);
                    msg.valid.push(false);
                }
            }
        }
        match self.eq19() {
            Some(f) => {
                msg.a = f.a;
                msg.a_err = f.a_err;
                msg.n_points = f.n as u32;
            }
            None => {
                msg.a = f64::NAN;
                msg.a_err = f64::NAN;
                msg.n_points = 0;
            }
        }
        Ok(msg)
    }

    /// Eq. (19) over every valid profile so far; `None` before the first.
    pub fn eq19(&self) -> Option<OriginFit> {
        fit_through_origin(self.scaling.iter().map(|p| (p.slope, p.h_s_over_h)))
    }

    /// The (|grad h|, h_s / h) points, with v_t0 (Fig. 4f-4h).
    pub fn scaling_points(&self) -> &[ScalingPoint] {
        &self.scaling
    }

    /// Every bin (z' >= 0, finite velocity) of every fitted profile scaled by its fit
    /// (Fig. 4e).
    pub fn collapsed(&self) -> &[CollapsedPoint] {
        &self.collapsed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::msgs::{Header, Time};
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    use rand_pcg::Pcg64;

    const D: f64 = 5e-4;

    fn exact(v0: f64, hs: f64, bin: f64, n: usize) -> Vec<(f64, f64, f64)> {
        (0..n)
            .map(|j| {
                let z = (j as f64 + 0.5) * bin;
                (z, v0 * (-z / hs).exp(), 1.0)
            })
            .collect()
    }

    #[test]
    fn exact_exponentials_are_recovered() {
        for &(v0, hs) in &[(5e-3, 4e-3), (1e-2, 1e-3), (2e-4, 2e-2), (3e-3, 2.5e-4)] {
            let f = fit_exponential(&exact(v0, hs, 2.5e-4, 30)).unwrap();
            assert!((f.v_t0 / v0 - 1.0).abs() < 1e-6, "{f:?}");
            assert!((f.h_s / hs - 1.0).abs() < 1e-6, "{f:?}");
            assert!(f.v_t0_err < 1e-6 * v0 && f.h_s_err < 1e-6 * hs, "{f:?}");
            assert_eq!(f.n_points, 30);
        }
    }

    /// Gaussian noise of 5 % of v_t0 on every bin, and negative velocities in the deep
    /// bins: the recovered values lie within 3 of their own standard errors, and those
    /// errors match the scatter over many realisations.
    #[test]
    fn noisy_profiles_are_recovered_within_their_errors() {
        let (v0, hs) = (5e-3, 3e-3);
        let base = exact(v0, hs, 2.5e-4, 40);
        let noise = Normal::new(0.0, 0.05 * v0).unwrap();
        let mut rng = Pcg64::seed_from_u64(7);
        let (mut pulls_v, mut pulls_h) = (Vec::new(), Vec::new());
        let mut negatives = 0;
        for _ in 0..200 {
            let pts: Vec<(f64, f64, f64)> = base
                .iter()
                .map(|&(z, v, w)| (z, v + noise.sample(&mut rng), w))
                .collect();
            negatives += pts.iter().filter(|p| p.1 <= 0.0).count();
            let f = fit_exponential(&pts).unwrap();
            assert!((f.v_t0 - v0).abs() < 4.0 * f.v_t0_err, "{f:?}");
            assert!((f.h_s - hs).abs() < 4.0 * f.h_s_err, "{f:?}");
            pulls_v.push((f.v_t0 - v0) / f.v_t0_err);
            pulls_h.push((f.h_s - hs) / f.h_s_err);
        }
        assert!(
            negatives > 100,
            "the deep bins must go negative: {negatives}"
        );
        for pulls in [pulls_v, pulls_h] {
            let n = pulls.len() as f64;
            let mean = pulls.iter().sum::<f64>() / n;
            let sd = (pulls.iter().map(|p| (p - mean).powi(2)).sum::<f64>() / n).sqrt();
            assert!(mean.abs() < 0.3 && (0.8..1.25).contains(&sd), "{mean} {sd}");
        }
    }

    #[test]
    fn unfittable_data_says_why() {
        assert_eq!(
            fit_exponential(&exact(1.0, 1.0, 0.1, 2)),
            Err(FitError::TooFewPoints { n: 2 })
        );
        // NaN (empty bins) and zero weights do not count as points.
        let mut p = exact(1.0, 1.0, 0.1, 4);
        p[1].1 = f64::NAN;
        p[2].2 = 0.0;
        assert_eq!(fit_exponential(&p), Err(FitError::TooFewPoints { n: 2 }));
        let p = vec![(0.1, 1.0, 1.0), (0.2, -1.0, 1.0), (0.3, -0.5, 1.0)];
        assert_eq!(fit_exponential(&p), Err(FitError::TooFewPositive { n: 1 }));
        // Growing with depth.
        let p: Vec<(f64, f64, f64)> = (0..6).map(|j| (j as f64, 1.0 + j as f64, 1.0)).collect();
        assert!(
            matches!(fit_exponential(&p), Err(FitError::NoDecay { .. })),
            "{:?}",
            fit_exponential(&p)
        );
    }

    #[test]
    fn through_the_origin() {
        let f = fit_through_origin([(0.1, 0.241), (0.2, 0.482), (0.3, 0.723)].into_iter()).unwrap();
        assert!((f.a - 2.41).abs() < 1e-12 && f.a_err < 1e-12 && f.n == 3);
        let f = fit_through_origin([(1.0, 2.0), (f64::NAN, 1.0)].into_iter()).unwrap();
        assert_eq!((f.a, f.n), (2.0, 1));
        assert!(f.a_err.is_nan());
        assert!(fit_through_origin([(0.0, 1.0)].into_iter()).is_none());
        // Scatter: the error is the textbook one.
        let pts = [(1.0, 1.0), (2.0, 3.0)];
        let f = fit_through_origin(pts.into_iter()).unwrap();
        let a: f64 = 7.0 / 5.0;
        let ss = (1.0 - a).powi(2) + (3.0 - 2.0 * a).powi(2);
        assert!((f.a - a).abs() < 1e-12 && (f.a_err - (ss / 5.0).sqrt()).abs() < 1e-12);
    }

    /// A message as the simulation makes it: bins of 0.5 d from 1 d above the surface,
    /// the profile v_t0 exp(-z'/h_s) wherever 0 <= z' < h (grains), NaN elsewhere.
    fn message(heights_d: &[f64], v0: &[f64], hs_d: &[f64]) -> VelocityProfile {
        let bin = 0.5;
        let n = ((heights_d.iter().cloned().fold(0.0, f64::max) + 1.0) / bin).ceil() as usize;
        let mut m = VelocityProfile {
            header: Header {
                stamp: Time::from_secs_f64(1.5).unwrap(),
                frame_id: "disk".into(),
            },
            r: (0..heights_d.len())
                .map(|k| (0.01 * (k + 1) as f64) as f32)
                .collect(),
            height: heights_d.iter().map(|h| (h * D) as f32).collect(),
            half_width: (2.5 * D) as f32,
            bin_size: (bin * D) as f32,
            n_bins: n as u32,
            interval: 0.02,
            steps: 2500,
            ..Default::default()
        };
        for k in 0..heights_d.len() {
            for j in 0..n {
                let z = (j as f64 + 0.5 - 2.0) * bin;
                m.depth.push((z * D) as f32);
                let inside = z < heights_d[k] && z > -1.0;
                let v = v0[k] * (-z / hs_d[k]).exp();
                // Above the surface line: a few protruding grains, moving fast.
                m.v_t.push(if inside { v as f32 } else { f32::NAN });
                m.occupancy.push(if inside { 4.0 } else { 0.0 });
            }
        }
        m
    }

    #[test]
    fn the_accumulator_fits_each_position_and_eq19_over_all() {
        let a = 2.41;
        let mut sb = ShearBandAnalysis::new(D).unwrap();
        let mut total = 0;
        // Three frames, three positions each, slopes 0.1..0.3; the third position of
        // the first frame is too thin.
        for (frame, slopes) in [[0.30, 0.25, 0.2], [0.22, 0.18, 0.12], [0.15, 0.1, 0.05]]
            .iter()
            .enumerate()
        {
            let h = [30.0, 20.0, if frame == 0 { 4.0 } else { 12.0 }];
            let hs: Vec<f64> = (0..3).map(|k| a * slopes[k] * h[k]).collect();
            let v0 = [8e-3, 5e-3, 2e-3];
            let m = message(&h, &v0, &hs);
            // Signed slopes (dh/dr < 0 on a heap): the magnitude is used.
            let signed: Vec<f64> = slopes.iter().map(|s| -s).collect();
            let out = sb.add(&m, &signed).unwrap();
            assert_eq!(out.header, m.header);
            assert_eq!(out.r, m.r);
            assert_eq!(out.height, m.height);
            for k in 0..3 {
                assert!((out.slope[k] as f64 - slopes[k]).abs() < 1e-7);
                if frame == 0 && k == 2 {
                    assert!(!out.valid[k] && out.v_t0[k].is_nan() && out.h_s[k].is_nan());
                    assert!(out.h_s_over_h[k].is_nan());
                    continue;
                }
                total += 1;
                assert!(out.valid[k], "frame {frame} position {k}");
                assert!((out.v_t0[k] as f64 / v0[k] - 1.0).abs() < 1e-4, "{out:?}");
                assert!(
                    (out.h_s[k] as f64 / (hs[k] * D) - 1.0).abs() < 1e-4,
                    "{out:?}"
                );
                assert!((out.h_s_over_h[k] as f64 / (a * slopes[k]) - 1.0).abs() < 1e-4);
            }
            assert_eq!(out.n_points, total);
            assert!((out.a / a - 1.0).abs() < 1e-4, "a = {}", out.a);
            if total > 1 {
                assert!(out.a_err < 1e-3 * a, "{}", out.a_err);
            }
        }
        assert_eq!(sb.scaling_points().len(), 8);
        // The collapse: every bin of a fitted profile on exp(-x), fitted or not.
        assert!(!sb.collapsed().is_empty());
        for p in sb.collapsed() {
            assert!((p.velocity - (-p.depth).exp()).abs() < 1e-4, "{p:?}");
        }
        assert!(sb.collapsed().iter().any(|p| !p.fitted));
        let eq19 = sb.eq19().unwrap();
        assert!((eq19.a / a - 1.0).abs() < 0.01);
    }

    #[test]
    fn only_the_upper_half_is_fitted() {
        // Exponential in the upper half, then a linear drop to 0 at the base: the fit
        // of the upper half recovers the exponential exactly.
        let (h, hs, v0) = (30.0, 6.0, 4e-3);
        let mut m = message(&[h], &[v0], &[hs]);
        for j in 0..m.n_bins as usize {
            let z = m.depth[j] as f64 / D;
            if z >= 0.5 * h && m.v_t[j].is_finite() {
                m.v_t[j] = (v0 * (-0.5 * h / hs).exp() * (h - z) / (0.5 * h)) as f32 * 0.3;
            }
        }
        let f = fit_profile(&m, 0, D, FitWindow::UpperHalf).fit.unwrap();
        assert!((f.h_s / (hs * D) - 1.0).abs() < 1e-4 && (f.v_t0 / v0 - 1.0).abs() < 1e-4);
        // 0 <= z' < 15 d in 0.5 d bins.
        assert_eq!(f.n_points, 30);
    }

    /// The paper's "upper halves (z' > h/2)" read as the half nearest the surface,
    /// z' < h/2 (z' is the depth): on a profile whose decay length is 4 d in the upper
    /// half and 12 d in the lower (continuous at h/2), the fit gives 4 d, and a fit of
    /// the lower half would give 12 d.
    #[test]
    fn the_half_nearest_the_surface_is_fitted_not_the_deep_half() {
        let (h, v0) = (24.0, 5e-3);
        let (upper, lower) = (4.0, 12.0);
        let mut m = message(&[h], &[v0], &[upper]);
        let at_half = v0 * (-0.5 * h / upper).exp();
        let mut deep = Vec::new();
        for j in 0..m.n_bins as usize {
            let z = m.depth[j] as f64 / D;
            if z >= 0.5 * h && m.v_t[j].is_finite() {
                let v = at_half * (-(z - 0.5 * h) / lower).exp();
                m.v_t[j] = v as f32;
                deep.push((z * D, v, m.occupancy[j] as f64));
            }
        }
        let f = fit_profile(&m, 0, D, FitWindow::UpperHalf).fit.unwrap();
        assert!((f.h_s / (upper * D) - 1.0).abs() < 1e-4, "{f:?}");
        assert_eq!(f.n_points, 24, "0 <= z' < 12 d in 0.5 d bins");
        // What the other reading would give: the lower half's own decay.
        let g = fit_exponential(&deep).unwrap();
        assert!((g.h_s / (lower * D) - 1.0).abs() < 1e-3, "{g:?}");
        // Through the accumulator as `analyze` uses it: h_s / h = 4 / 24.
        let mut sb = ShearBandAnalysis::new(D).unwrap();
        let out = sb.add(&m, &[-0.2]).unwrap();
        assert!(
            (out.h_s_over_h[0] as f64 - upper / h).abs() < 1e-4,
            "{out:?}"
        );
    }

    /// A fixed window fits the same depths whatever h: on profiles of 24 d and 40 d
    /// whose decay is 4 d down to 6 d and 12 d below, a 6 d window gives 4 d for both,
    /// where the upper half mixes in the deeper decay more the thicker the profile.
    #[test]
    fn a_fixed_depth_window_fits_the_same_depths_whatever_h() {
        let (v0, upper, lower, knee) = (5e-3, 4.0, 12.0, 6.0);
        let mut sb = ShearBandAnalysis::new(D)
            .unwrap()
            .with_window(FitWindow::Depth(knee))
            .unwrap();
        let mut halves = Vec::new();
        for h in [24.0, 40.0] {
            let mut m = message(&[h], &[v0], &[upper]);
            let at_knee = v0 * (-knee / upper).exp();
            for j in 0..m.n_bins as usize {
                let z = m.depth[j] as f64 / D;
                if z >= knee && m.v_t[j].is_finite() {
                    m.v_t[j] = (at_knee * (-(z - knee) / lower).exp()) as f32;
                }
            }
            let f = fit_profile(&m, 0, D, FitWindow::Depth(knee)).fit.unwrap();
            assert!((f.h_s / (upper * D) - 1.0).abs() < 1e-4, "h = {h} d: {f:?}");
            assert_eq!(f.n_points, 12, "0 <= z' < 6 d in 0.5 d bins");
            let out = sb.add(&m, &[-0.2]).unwrap();
            assert!(
                (out.h_s[0] as f64 / (upper * D) - 1.0).abs() < 1e-4,
                "{out:?}"
            );
            halves.push(fit_profile(&m, 0, D, FitWindow::UpperHalf).fit.unwrap().h_s / D);
        }
        assert!(
            halves[0] > upper * 1.05 && halves[1] > halves[0],
            "{halves:?}"
        );
        // The window is capped at h, and must be a length.
        assert_eq!(FitWindow::Depth(100.0).limit(0.01, D), 0.01);
        assert_eq!(FitWindow::Depth(6.0).limit(0.01, D), 6.0 * D);
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = ShearBandAnalysis::new(D)
                .unwrap()
                .with_window(FitWindow::Depth(bad))
                .unwrap_err();
            assert!(e.contains("fit depth"), "{e}");
        }
    }

    #[test]
    fn inconsistent_inputs_are_errors_naming_the_field() {
        let mut sb = ShearBandAnalysis::new(D).unwrap();
        let m = message(&[20.0, 20.0], &[1e-3, 1e-3], &[5.0, 5.0]);
        let e = sb.add(&m, &[0.2]).unwrap_err().to_string();
        assert!(
            e.contains("1 slopes given for 2 positions") && e.contains("1.5 s"),
            "{e}"
        );
        let mut bad = m.clone();
        bad.v_t.pop();
        let e = sb.add(&bad, &[0.2, 0.2]).unwrap_err().to_string();
        assert!(e.contains("`v_t`"), "{e}");
        let mut bad = m.clone();
        bad.height.push(0.0);
        assert!(
            sb.add(&bad, &[0.2, 0.2])
                .unwrap_err()
                .to_string()
                .contains("`height`")
        );
        assert!(ShearBandAnalysis::new(0.0).is_err());
        // A NaN slope: fitted, but not in Eq. (19).
        let out = sb.add(&m, &[f64::NAN, 0.2]).unwrap();
        assert!(out.valid[0] && out.valid[1]);
        assert_eq!(out.n_points, 1);
        assert!(out.a_err.is_nan());
    }
}
