//! Volume flux q(r, t) across r per unit length, the paper's Eq. (15), and the
//! depth-averaged velocity v_mean = q / h.
//!
//! Two forms are offered ([`FluxForm`]):
//! - `Absolute`, the paper's: q = 1/(r dt) int_0^r |h(r', t2) - h(r', t1)| r' dr'
//!   (axisymmetric; planar: q = 1/dt int_0^x |dh| dx'). It equals the true flux only where
//!   h falls everywhere inside r; where the pile's foot rises (an axisymmetric cone
//!   outside r = h0/(2 s) at first, most of a planar heap) it overestimates. Noise makes
//!   |dh| biased upward (the mean of |noise difference| is positive), a bias that grows
//!   with r and with 1/dt.
//! - `Signed`, from mass conservation: q = -1/(r dt) int_0^r dh r' dr'. Exact for any
//!   relaxation and unbiased by zero-mean noise; its noise averages down with r.
//!
//! Noise and dropouts are handled the same way for both, before differencing:
//! 1. dropouts (NaN) are bridged by linear interpolation when the run of missing pixels
//!    spans at most `max_gap` [m]; a run at either end of the line is held at the
//!    nearest return under the same limit; a longer run stays NaN, and a flux whose
//!    integral [0, r] meets a NaN is not valid (never a silently shortened integral);
//! 2. each profile is smoothed by a centred boxcar of full width `smooth` [m] (1 mm by
//!    default, a grain diameter: the grain texture carries no flux information);
//! 3. the two profiles are `flux_lag` apart (0.08 s by default, four scans: real |dh|
//!    then dominates the noise of the smoothed difference), centred on the analysed
//!    scan by default ([`FluxStencil::Centred`], t +- 0.04 s) so that q is taken at the
//!    same time as the slope and height it is paired with. `FlowEstimate.flux_lag`
//!    carries the stamp difference of the two scans actually used.
//!
//! Measured on synthetic NDT piles (tests/bags/analysis_synthetic.rs): with these settings the
//! |noise| excess of the absolute form is +0.1 % of q at 20 µm and +0.2 % (3D) to +0.7 %
//! (2D) at 50 µm; the signed form shows none.
//!
//! The integral starts at r = 0; a line whose first pixel lies beyond the centre holds
//! the first pixel's difference over [0, x_min], allowed under the same `max_gap` rule.

use super::{AnalysisError, Grid};
use std::str::FromStr;

/// Shape of the pile, which decides the weight of Eq. (15).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Geometry {
    /// 2D pile: q(x) = 1/dt int_0^x |dh| dx'.
    Planar,
    /// 3D pile or laboratory: q(r) = 1/(r dt) int_0^r |dh| r' dr'.
    #[default]
    Axisymmetric,
}

impl Geometry {
    /// The geometry of a scene of `dimension` 2 (planar) or 3 (axisymmetric).
    pub fn from_dimension(dimension: u8) -> Option<Geometry> {
        match dimension {
            2 => Some(Geometry::Planar),
            3 => Some(Geometry::Axisymmetric),
            _ => None,
        }
    }

    /// The `geometry` code of `FlowEstimate`.
    pub fn code(self) -> u8 {
        match self {
            Geometry::Planar => crate::io::msgs::FlowEstimate::GEOMETRY_PLANAR,
            Geometry::Axisymmetric => crate::io::msgs::FlowEstimate::GEOMETRY_AXISYMMETRIC,
        }
    }
}

impl FromStr for Geometry {
    type Err = AnalysisError;
    fn from_str(s: &str) -> Result<Geometry, AnalysisError> {
        match s {
            "planar" => Ok(Geometry::Planar),
            "axisymmetric" => Ok(Geometry::Axisymmetric),
            _ => Err(AnalysisError::Unknown {
                what: "geometry",
                text: s.to_string(),
                known: "planar, axisymmetric",
            }),
        }
    }
}

/// Which integrand gives the flux (see the module header).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FluxForm {
    /// The paper's Eq. (15), |dh|.
    #[default]
    Absolute,
    /// Mass conservation, -dh: unbiased by noise, exact where the foot rises.
    Signed,
}

impl FromStr for FluxForm {
    type Err = AnalysisError;
    fn from_str(s: &str) -> Result<FluxForm, AnalysisError> {
        match s {
            "absolute" => Ok(FluxForm::Absolute),
            "signed" => Ok(FluxForm::Signed),
            _ => Err(AnalysisError::Unknown {
                what: "flux form",
                text: s.to_string(),
                known: "absolute, signed",
            }),
        }
    }
}

/// Which two profiles are differenced for the flux at time t.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FluxStencil {
    /// t - lag/2 and t + lag/2: q at the time of the slope and height it is paired with.
    #[default]
    Centred,
    /// t and t + lag, as the paper writes Eq. (15).
    Forward,
}

/// Bridges dropout runs of at most `max_gap_px` pixels by linear interpolation (runs at
/// either end: held at the nearest return); longer runs stay NaN.
pub fn fill_gaps(h: &[f32], max_gap_px: usize) -> Vec<f64> {
    let mut out: Vec<f64> = h.iter().map(|&v| v as f64).collect();
    let n = out.len();
    let mut p = 0;
    while p < n {
        if out[p].is_finite() {
            p += 1;
            continue;
        }
        let start = p;
        while p < n && !out[p].is_finite() {
            p += 1;
        }
        let len = p - start;
        if len > max_gap_px {
            continue;
        }
        match (start.checked_sub(1), (p < n).then_some(p)) {
            (Some(a), Some(b)) => {
                let (ha, hb) = (out[a], out[b]);
                for (k, v) in out[start..p].iter_mut().enumerate() {
                    let w = (k + 1) as f64 / (len + 1) as f64;
                    *v = ha + w * (hb - ha);
                }
            }
            (Some(a), None) => {
                let ha = out[a];
                out[start..p].fill(ha);
            }
            (None, Some(b)) => {
                let hb = out[b];
                out[start..p].fill(hb);
            }
            (None, None) => {}
        }
    }
    out
}

/// Centred boxcar mean over `width_px` pixels (made odd); the window shrinks
/// symmetrically at the ends of the line, and any NaN inside makes the output NaN.
pub fn smooth(h: &[f64], width_px: usize) -> Vec<f64> {
    let half = width_px / 2;
    if half == 0 {
        return h.to_vec();
    }
    let n = h.len();
    // Prefix sums of values and of NaN counts: O(n) whatever the width.
    let mut sum = vec![0.0; n + 1];
    let mut nan = vec![0usize; n + 1];
    for (i, &v) in h.iter().enumerate() {
        sum[i + 1] = sum[i] + if v.is_finite() { v } else { 0.0 };
        nan[i + 1] = nan[i] + usize::from(!v.is_finite());
    }
    (0..n)
        .map(|i| {
            let k = half.min(i).min(n - 1 - i);
            let (a, b) = (i - k, i + k + 1);
            if nan[b] > nan[a] {
                f64::NAN
            } else {
                (sum[b] - sum[a]) / (b - a) as f64
            }
        })
        .collect()
}

/// Prepares one profile for differencing: [`fill_gaps`] then [`smooth`].
pub fn prepare(h: &[f32], grid: Grid, max_gap: f64, smooth_width: f64) -> Vec<f64> {
    let gap_px = (max_gap / grid.dx + 1e-6).floor() as usize;
    let width_px = (smooth_width / grid.dx).round() as usize;
    smooth(&fill_gaps(h, gap_px), width_px | 1)
}

/// [m^2/s] the flux at `r` [m] between two prepared profiles `dt` [s] apart (`before`
/// at the earlier time). `None` where the integral [0, r] meets a NaN, r lies outside
/// the line or the centre gap exceeds `max_gap` [m]; q > 0 is outward.
#[allow(clippy::too_many_arguments)]
pub fn flux(
    grid: Grid,
    before: &[f64],
    after: &[f64],
    dt: f64,
    r: f64,
    max_gap: f64,
    geometry: Geometry,
    form: FluxForm,
) -> Option<f64> {
    if !(r > 0.0 && dt > 0.0) || before.len() != grid.n || after.len() != grid.n {
        return None;
    }
    let last = grid.x(grid.n - 1);
    if r > last + 1e-9 {
        return None;
    }
    let f = |p: usize| {
        let d = after[p] - before[p];
        match form {
            FluxForm::Absolute => d.abs(),
            FluxForm::Signed => -d,
        }
    };
    let w = |x: f64| match geometry {
        Geometry::Planar => 1.0,
        Geometry::Axisymmetric => x,
    };
    let mut integral = 0.0;
    // First pixel at or beyond the centre.
    let first = if grid.x0 >= 0.0 {
        0
    } else {
        ((-grid.x0) / grid.dx).ceil() as usize
    };
    let x_first = grid.x(first);
    if first >= grid.n || x_first > r {
        // r falls before the first pixel at or beyond 0: one interval (or the centre gap).
        if first == 0 {
            if x_first > max_gap + 1e-12 {
                return None;
            }
            let v = f(0);
            return v
                .is_finite()
                .then(|| v * integrate_w(0.0, r, geometry) / norm(r, dt, geometry));
        }
        let (a, b) = (first - 1, first.min(grid.n - 1));
        let (fa, fb) = (f(a), f(b));
        if !(fa.is_finite() && fb.is_finite()) {
            return None;
        }
        return Some(trapezoid(0.0, r, grid.x(a), grid.x(b), fa, fb, &w) / norm(r, dt, geometry));
    }
    if first == 0 && x_first > 0.0 {
        if x_first > max_gap + 1e-12 {
            return None;
        }
        let v = f(0);
        if !v.is_finite() {
            return None;
        }
        integral += v * integrate_w(0.0, x_first, geometry);
    } else if first > 0 {
        // The pixel interval that straddles the centre: its part from 0.
        let (a, b) = (first - 1, first);
        let (fa, fb) = (f(a), f(b));
        if !(fa.is_finite() && fb.is_finite()) {
            return None;
        }
        integral += trapezoid(0.0, x_first, grid.x(a), grid.x(b), fa, fb, &w);
    }
    let mut p = first;
    while p + 1 < grid.n && grid.x(p + 1) <= r + 1e-12 {
        let (fa, fb) = (f(p), f(p + 1));
        if !(fa.is_finite() && fb.is_finite()) {
            return None;
        }
        let (xa, xb) = (grid.x(p), grid.x(p + 1));
        integral += trapezoid(xa, xb, xa, xb, fa, fb, &w);
        p += 1;
    }
    let xp = grid.x(p);
    if r > xp + 1e-12 && p + 1 < grid.n {
        let (fa, fb) = (f(p), f(p + 1));
        if !(fa.is_finite() && fb.is_finite()) {
            return None;
        }
        integral += trapezoid(xp, r, xp, grid.x(p + 1), fa, fb, &w);
    }
    Some(integral / norm(r, dt, geometry))
}

fn norm(r: f64, dt: f64, geometry: Geometry) -> f64 {
    match geometry {
        Geometry::Planar => dt,
        Geometry::Axisymmetric => r * dt,
    }
}

/// int_a^b w(x) dx for a constant integrand.
fn integrate_w(a: f64, b: f64, geometry: Geometry) -> f64 {
    match geometry {
        Geometry::Planar => b - a,
        Geometry::Axisymmetric => 0.5 * (b * b - a * a),
    }
}

/// int_a^b w(x) f(x) dx with f linear between (xa, fa) and (xb, fb), by the trapezoid
/// rule on w f (exact for the planar weight; second order for the axisymmetric one).
fn trapezoid(a: f64, b: f64, xa: f64, xb: f64, fa: f64, fb: f64, w: &impl Fn(f64) -> f64) -> f64 {
    let lerp = |x: f64| fa + (fb - fa) * (x - xa) / (xb - xa);
    0.5 * (b - a) * (w(a) * lerp(a) + w(b) * lerp(b))
}

#[cfg(test)]
mod tests {
    use super::*;

    const GRID: Grid = Grid::KEYENCE;

    #[test]
    fn a_uniform_drop_gives_the_known_flux_in_both_geometries() {
        // h falls by d everywhere over dt: planar q = d x / dt, axisymmetric q = d r / (2 dt).
        let before = vec![0.01; 800];
        let after = vec![0.01 - 1e-4; 800];
        for form in [FluxForm::Absolute, FluxForm::Signed] {
            let q = flux(
                GRID,
                &before,
                &after,
                0.1,
                0.02,
                1e-3,
                Geometry::Planar,
                form,
            )
            .unwrap();
            assert!((q - 1e-4 * 0.02 / 0.1).abs() < 1e-12, "{q}");
            let q = flux(
                GRID,
                &before,
                &after,
                0.1,
                0.02,
                1e-3,
                Geometry::Axisymmetric,
                form,
            )
            .unwrap();
            assert!((q - 1e-4 * 0.01 / 0.1).abs() < 1e-10, "{q}");
        }
        // Between pixels too.
        let q = flux(
            GRID,
            &before,
            &after,
            0.1,
            0.020025,
            1e-3,
            Geometry::Planar,
            FluxForm::Signed,
        )
        .unwrap();
        assert!((q - 1e-4 * 0.020025 / 0.1).abs() < 1e-12, "{q}");
    }

    #[test]
    fn a_rising_foot_separates_the_absolute_from_the_signed_form() {
        // Falls by d inside 10 mm, rises by d outside: at 20 mm the signed planar flux is
        // 0 (what left the core is in the foot), the absolute one 2 d 10 mm / dt.
        let before = vec![0.01; 800];
        let after: Vec<f64> = (0..800)
            .map(|p| {
                if GRID.x(p) < 0.01 {
                    0.01 - 1e-4
                } else {
                    0.01 + 1e-4
                }
            })
            .collect();
        let s = flux(
            GRID,
            &before,
            &after,
            0.1,
            0.02,
            1e-3,
            Geometry::Planar,
            FluxForm::Signed,
        )
        .unwrap();
        let a = flux(
            GRID,
            &before,
            &after,
            0.1,
            0.02,
            1e-3,
            Geometry::Planar,
            FluxForm::Absolute,
        )
        .unwrap();
        // The trapezoid across the jump costs half a pixel either way.
        assert!(s.abs() < 1e-4 * 50e-6 / 0.1 * 1.01, "{s}");
        assert!((a - 1e-4 * 0.02 / 0.1).abs() < 1e-12, "{a}");
    }

    #[test]
    fn the_axisymmetric_weight_is_integrated_exactly_enough() {
        // dh = -k r' (a cone flattening): q = k r^2 / (3 dt).
        let k = 1e-3;
        let before = vec![0.0; 800];
        let after: Vec<f64> = (0..800).map(|p| -k * GRID.x(p)).collect();
        let q = flux(
            GRID,
            &before,
            &after,
            0.05,
            0.03,
            1e-3,
            Geometry::Axisymmetric,
            FluxForm::Signed,
        )
        .unwrap();
        let want = k * 0.03 * 0.03 / (3.0 * 0.05);
        assert!((q / want - 1.0).abs() < 1e-5, "{q} vs {want}");
    }

    #[test]
    fn gaps_are_bridged_up_to_the_limit_and_long_ones_invalidate() {
        let mut h = vec![1.0f32; 20];
        h[3] = f32::NAN;
        h[4] = f32::NAN;
        h[5] = 4.0;
        let f = fill_gaps(&h, 2);
        assert!(
            (f[3] - 2.0).abs() < 1e-12 && (f[4] - 3.0).abs() < 1e-12,
            "{f:?}"
        );
        h[10..14].fill(f32::NAN);
        let f = fill_gaps(&h, 2);
        assert!(f[10..14].iter().all(|v| v.is_nan()));
        let before = vec![0.0; 800];
        let mut after = vec![-1e-4; 800];
        after[100] = f64::NAN;
        // NaN at 5 mm: the flux inside is fine, beyond it is invalid.
        assert!(
            flux(
                GRID,
                &before,
                &after,
                0.1,
                0.004,
                1e-3,
                Geometry::Planar,
                FluxForm::Signed
            )
            .is_some()
        );
        assert!(
            flux(
                GRID,
                &before,
                &after,
                0.1,
                0.006,
                1e-3,
                Geometry::Planar,
                FluxForm::Signed
            )
            .is_none()
        );
        // Beyond the line, or r = 0.
        assert!(
            flux(
                GRID,
                &before,
                &before,
                0.1,
                0.05,
                1e-3,
                Geometry::Planar,
                FluxForm::Signed
            )
            .is_none()
        );
        assert!(
            flux(
                GRID,
                &before,
                &before,
                0.1,
                0.0,
                1e-3,
                Geometry::Planar,
                FluxForm::Signed
            )
            .is_none()
        );
    }

    #[test]
    fn smoothing_keeps_lines_and_spreads_nan() {
        let h: Vec<f64> = (0..50).map(|i| 2.0 * i as f64).collect();
        let s = smooth(&h, 5);
        for (a, b) in h.iter().zip(&s) {
            assert!((a - b).abs() < 1e-12);
        }
        let mut h = h;
        h[20] = f64::NAN;
        let s = smooth(&h, 5);
        assert!(s[18..23].iter().all(|v| v.is_nan()) && s[17].is_finite() && s[23].is_finite());
    }

    #[test]
    fn geometry_and_form_parse() {
        assert_eq!("planar".parse::<Geometry>(), Ok(Geometry::Planar));
        assert_eq!(
            "axisymmetric".parse::<Geometry>(),
            Ok(Geometry::Axisymmetric)
        );
        assert!(
            "3d".parse::<Geometry>()
                .unwrap_err()
                .to_string()
                .contains("planar")
        );
        assert_eq!("signed".parse::<FluxForm>(), Ok(FluxForm::Signed));
        assert!("abs".parse::<FluxForm>().is_err());
        assert_eq!(Geometry::Axisymmetric.code(), 1);
    }
}
