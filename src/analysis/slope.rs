//! Local slope and height of a profile at the analysis positions (paper Sec. III A), by
//! linear least squares over r +- 5 mm. The slope-only [`flow_estimate`] predates the
//! streaming [`super::FlowAnalyzer`], which fills the flux and surface velocity as well.

use crate::io::msgs::{FlowEstimate, ProfileScan};

/// Disk radius the paper's analysis positions refer to [m]: positions scale with the
/// scene's R (at R = 80 mm the paper measures at r = 20, 40, 60 mm, Sec. IV C).
pub const PAPER_RADIUS_M: f64 = 0.040;

/// Analysis positions for DEM piles [m] (paper Sec. IV A).
pub const DEM_POSITIONS_M: [f64; 3] = [0.010, 0.020, 0.030];
/// Analysis positions for laboratory data [m] (paper Sec. III A).
pub const LAB_POSITIONS_M: [f64; 4] = [0.005, 0.015, 0.025, 0.035];
/// Half width of the fitting window [m] (paper: r +- 5 mm).
pub const HALF_WINDOW_M: f64 = 0.005;

/// Least-squares line y = a + b x through the finite points: (b, a, points used).
pub fn linear_fit(points: impl Iterator<Item = (f64, f64)>) -> Option<(f64, f64, usize)> {
    let (mut n, mut sx, mut sy, mut sxx, mut sxy) = (0usize, 0.0, 0.0, 0.0, 0.0);
    for (x, y) in points.filter(|p| p.0.is_finite() && p.1.is_finite()) {
        n += 1;
        sx += x;
        sy += y;
        sxx += x * x;
        sxy += x * y;
    }
    if n < 2 {
        return None;
    }
    let nf = n as f64;
    // Centred sums: the raw ones cancel badly for positions far from 0.
    let vxx = sxx - sx * sx / nf;
    let vxy = sxy - sx * sy / nf;
    if vxx <= 0.0 {
        return None;
    }
    let b = vxy / vxx;
    Some((b, (sy - b * sx) / nf, n))
}

/// Slope and height of a profile at one position.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocalFit {
    /// dh/dr [1].
    pub slope: f64,
    /// h at r from the fitted line [m].
    pub height: f64,
    /// Pixels with a return in the window.
    pub n_points: usize,
    /// At least half of the window's pixels had a return.
    pub valid: bool,
}

/// Fits the pixels of `scan` within r +- `half_window` [m].
pub fn local_fit(scan: &ProfileScan, r: f64, half_window: f64) -> LocalFit {
    let (x0, dx) = (scan.x_min as f64, scan.x_increment as f64);
    let pixels = scan.heights.len();
    // Window edges that fall on a pixel include it, despite f32 pitch round-off.
    let lo = (((r - half_window - x0) / dx - 1e-3).ceil().max(0.0)) as usize;
    let hi = (((r + half_window - x0) / dx + 1e-3).floor()).min(pixels as f64 - 1.0);
    let window = if hi >= lo as f64 {
        hi as usize + 1 - lo
    } else {
        0
    };
    let pts = (lo..lo + window).map(|p| (x0 + p as f64 * dx, scan.heights[p] as f64));
    match linear_fit(pts) {
        Some((b, a, n)) => LocalFit {
            slope: b,
            height: a + b * r,
            n_points: n,
            valid: 2 * n >= window && window > 0,
        },
        None => LocalFit {
            slope: f64::NAN,
            height: f64::NAN,
            n_points: 0,
            valid: false,
        },
    }
}

/// The `/flow` message for one scan.
pub fn flow_estimate(scan: &ProfileScan, positions: &[f64], half_window: f64) -> FlowEstimate {
    let fits: Vec<LocalFit> = positions
        .iter()
        .map(|&r| local_fit(scan, r, half_window))
        .collect();
    FlowEstimate {
        header: scan.header.clone(),
        r: positions.iter().map(|&r| r as f32).collect(),
        slope: fits.iter().map(|f| f.slope as f32).collect(),
        height: fits.iter().map(|f| f.height as f32).collect(),
        n_points: fits.iter().map(|f| f.n_points as u32).collect(),
        valid: fits.iter().map(|f| f.valid).collect(),
        half_window: half_window as f32,
        ..Default::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan(h: impl Fn(f64) -> f32) -> ProfileScan {
        ProfileScan {
            x_increment: 50e-6,
            heights: (0..800).map(|p| h(p as f64 * 50e-6)).collect(),
            ..Default::default()
        }
    }

    #[test]
    fn a_straight_pile_flank_gives_its_slope_and_height() {
        let s = scan(|x| (0.012 - 0.35 * x) as f32);
        let f = flow_estimate(&s, &DEM_POSITIONS_M, HALF_WINDOW_M);
        for (k, r) in DEM_POSITIONS_M.iter().enumerate() {
            assert!((f.slope[k] + 0.35).abs() < 1e-4, "{:?}", f.slope);
            let h = 0.012 - 0.35 * r;
            assert!((f.height[k] as f64 - h).abs() < 1e-6);
            assert_eq!(f.n_points[k], 201);
            assert!(f.valid[k]);
        }
    }

    #[test]
    fn dropouts_are_skipped_and_a_mostly_empty_window_is_invalid() {
        let s = scan(|x| {
            if (x * 1e4) as i64 % 3 == 0 {
                f32::NAN
            } else {
                (0.01 - 0.2 * x) as f32
            }
        });
        let f = local_fit(&s, 0.02, HALF_WINDOW_M);
        assert!((f.slope + 0.2).abs() < 1e-4 && f.valid);
        let s = scan(|x| if x < 0.024 { f32::NAN } else { 0.001 });
        let f = local_fit(&s, 0.02, HALF_WINDOW_M);
        assert!(!f.valid, "{f:?}");
        // Past the end of the line: no pixels at all.
        let f = local_fit(&s, 0.05, HALF_WINDOW_M);
        assert!(!f.valid && f.slope.is_nan());
    }
}
