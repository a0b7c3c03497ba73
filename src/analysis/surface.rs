//! Surface velocity v_t0 by profile pattern matching, the paper's Appendix, Eqs. (A1)-(A4).
//!
//! At an analysis position r the window [r_s, r_e] = [r - 5 mm, r + 5 mm] (r_e - r_s =
//! 10 mm, the ±5 mm of Sec. III B) of the profile at t is detrended by its least-squares
//! line (A1). For each lag Δt_k = Δt_0(r) + 0.02 k s, k = 1..6, the profile at t + Δt_k
//! is shifted by δr, detrended over the shifted window by its own line, and correlated
//! with the first (A2). The paper normalises by the first window's energy H'(t) alone
//! (A3); that f_cc is 1 at a pure translation but is not bounded by 1, and where the
//! shifted window happens to hold more relief it peaks off the true shift (by a pixel
//! or more on grain textures, measured). Here f_cc is normalised by
//! sqrt(H'(t) H'(t + Δt)) over the same pixels (zero-normalised cross-correlation): the
//! same value 1 at a pure translation, at most 1 otherwise, and its peak is the best
//! match. The 0.4 threshold applies to it. The peak is located to sub-pixel precision by
//! a parabola through the best shift and its neighbours. δr > 0 is outward (the line
//! runs from the centre outward), so v_t0 > 0 for down-slope flow. Lags whose peak
//! f_cc > 0.4 enter the f_cc²-weighted mean of Δr_k / Δt_k (A4).
//!
//! Choices the paper leaves open:
//! - Δt_0(r) interpolates Table II linearly, clamped outside 5..35 mm, never negative;
//! - the search covers |δr| <= v_max Δt_k (0.1 m/s by default); a peak on the edge of
//!   that range is no peak and its lag is dropped;
//! - pixels without a return (NaN) are left out of the sums pairwise; H' is summed over
//!   the same pairs, and a shift with fewer than half the window's pixels paired is
//!   skipped, as is a window of t with fewer than half its pixels returned;
//! - a window of t whose detrended RMS is below [`MIN_TEXTURE_RMS`] has no pattern to
//!   follow (a smooth surface: what would match is f32 rounding) and gives no match;
//! - profiles finer than [`MIN_MATCH_PITCH`] are matched on bins of whole pixels at
//!   least that wide ([`coarsen`]): the cost of a match grows with the square of the
//!   pixels in the window and the search range, both fixed in mm, so without a floor a
//!   20 000-pixel line took 89 s; relief finer than the floor is not what the grains'
//!   pattern is made of, and the peak is found to a fraction of the bin anyway. Lines at
//!   the floor or coarser (the LJ-V7080's 50 µm) are matched pixel by pixel, as before.

use super::Grid;

/// Table II: (analysis position r [m], Δt_0 [s]).
pub const TABLE_II: [(f64, f64); 4] = [(0.005, 0.12), (0.015, 0.08), (0.025, 0.04), (0.035, 0.0)];

/// [m] detrended RMS below which a window counts as flat: 100 nm, far above the f32
/// rounding of heights of centimetres (~1 nm) and far below grain texture or sensor
/// noise (tens of µm).
pub const MIN_TEXTURE_RMS: f64 = 1e-7;

/// [m] finest pitch pattern matching works on: 25 µm, d/20 for the paper's 0.5 mm
/// grains and half the LJ-V7080's pitch. A window of 10 mm then holds at most 400 bins
/// and a search of ±24 mm (0.1 m/s over the longest lag, 0.24 s) 1 900 shifts.
pub const MIN_MATCH_PITCH: f64 = 25e-6;

/// The profile `h` on `grid` as pattern matching sees it: bins of k whole pixels, k the
/// fewest that make a bin at least `min_pitch` [m] wide (1 for a line that coarse
/// already, which is returned as it is). A bin's height is the mean of its returns, NaN
/// where fewer than half of its pixels returned; it sits at the centre of its pixels,
/// and pixels left over at the end are dropped.
pub fn coarsen(grid: Grid, h: &[f32], min_pitch: f64) -> (Grid, Vec<f32>) {
    let k = ((min_pitch / grid.dx) * (1.0 - 1e-9)).ceil().max(1.0) as usize;
    if k == 1 || grid.n < 2 * k {
        return (grid, h.to_vec());
    }
    let bins: Vec<f32> = h
        .chunks_exact(k)
        .map(|c| {
            let (n, sum) = c
                .iter()
                .filter(|v| v.is_finite())
                .fold((0usize, 0.0f64), |(n, s), &v| (n + 1, s + v as f64));
            if 2 * n >= k {
                (sum / n as f64) as f32
            } else {
                f32::NAN
            }
        })
        .collect();
    let coarse = Grid {
        x0: grid.x0 + 0.5 * (k - 1) as f64 * grid.dx,
        dx: k as f64 * grid.dx,
        n: bins.len(),
    };
    (coarse, bins)
}

/// [s] Δt_0 at `r` [m] from a table of (r, Δt_0) sorted by r: linear between entries,
/// clamped outside, never negative. An empty table gives 0.
pub fn base_lag(table: &[(f64, f64)], r: f64) -> f64 {
    let v = match table {
        [] => 0.0,
        [(_, t)] => *t,
        _ => {
            let (first, last) = (table[0], table[table.len() - 1]);
            if r <= first.0 {
                first.1
            } else if r >= last.0 {
                last.1
            } else {
                let k = table.windows(2).position(|w| r <= w[1].0).unwrap_or(0);
                let ((r0, t0), (r1, t1)) = (table[k], table[k + 1]);
                t0 + (t1 - t0) * (r - r0) / (r1 - r0)
            }
        }
    };
    v.max(0.0)
}

/// The best match of one window between two profiles.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Match {
    /// [m] displacement Δr of the pattern (outward positive).
    pub shift: f64,
    /// [1] f_cc at the peak (parabola vertex).
    pub fcc: f64,
}

/// Matches the window r ± `half_window` [m] of `before` in `after` (raw heights, NaN =
/// no return), searching |δr| <= `max_shift` [m]; `None` where the window has too few
/// returns, is flat, or the correlation has no interior peak.
pub fn match_window(
    grid: Grid,
    before: &[f32],
    after: &[f32],
    r: f64,
    half_window: f64,
    max_shift: f64,
) -> Option<Match> {
    let (win, full) = grid.window(r, half_window);
    let need = full.div_ceil(2).max(3);
    if win.len() < need || before.len() != grid.n || after.len() != grid.n {
        return None;
    }
    let lo = win.start;
    // (A1) on the window at t, with x as pixel offsets (well conditioned).
    let xs: Vec<(f64, f64)> = win
        .clone()
        .filter(|&p| before[p].is_finite())
        .map(|p| ((p - lo) as f64, before[p] as f64))
        .collect();
    if xs.len() < need {
        return None;
    }
    let (b, a, _) = super::linear_fit(xs.iter().copied())?;
    let e: Vec<f64> = win
        .clone()
        .map(|p| {
            let v = before[p] as f64;
            if v.is_finite() {
                v - a - b * (p - lo) as f64
            } else {
                f64::NAN
            }
        })
        .collect();
    let (m, ss) = e
        .iter()
        .filter(|v| v.is_finite())
        .fold((0usize, 0.0), |(m, ss), v| (m + 1, ss + v * v));
    if (ss / m as f64).sqrt() < MIN_TEXTURE_RMS {
        return None;
    }
    let smax = (max_shift / grid.dx).ceil() as i64 + 1;
    let fcc: Vec<f64> = (-smax..=smax)
        .map(|s| correlate(&e, after, lo as i64 + s, need, (a, b)))
        .collect();
    let (k, &f0) = fcc
        .iter()
        .enumerate()
        .filter(|(_, f)| f.is_finite())
        .max_by(|a, b| a.1.total_cmp(b.1))?;
    if k == 0 || k + 1 == fcc.len() {
        return None;
    }
    let (fm, fp) = (fcc[k - 1], fcc[k + 1]);
    if !(fm.is_finite() && fp.is_finite()) {
        return None;
    }
    let den = fm - 2.0 * f0 + fp;
    let (off, peak) = if den < 0.0 {
        let d = 0.5 * (fm - fp) / den;
        (d, f0 - 0.25 * (fm - fp) * d)
    } else {
        (0.0, f0)
    };
    let shift_px = (k as i64 - smax) as f64 + off;
    Some(Match {
        shift: shift_px * grid.dx,
        fcc: peak,
    })
}

/// f_cc of the detrended window `e` against `after` (from pixel `start`) detrended over
/// the paired pixels; NaN with fewer than `need` pairs. `line` (intercept, slope per
/// pixel) of the first window is subtracted from `after` first: detrending ignores it,
/// and the sums then hold small numbers.
fn correlate(e: &[f64], after: &[f32], start: i64, need: usize, line: (f64, f64)) -> f64 {
    let (mut n, mut sx, mut sxx, mut sy, mut sxy, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut se, mut sex, mut sey, mut see) = (0.0, 0.0, 0.0, 0.0);
    for (j, &ej) in e.iter().enumerate() {
        let p = start + j as i64;
        if p < 0 || p as usize >= after.len() || !ej.is_finite() {
            continue;
        }
        let x = j as f64;
        let y = after[p as usize] as f64 - line.0 - line.1 * x;
        if !y.is_finite() {
            continue;
        }
        n += 1.0;
        sx += x;
        sxx += x * x;
        sy += y;
        sxy += x * y;
        syy += y * y;
        se += ej;
        sex += ej * x;
        sey += ej * y;
        see += ej * ej;
    }
    if (n as usize) < need || see <= 0.0 {
        return f64::NAN;
    }
    // Detrending `after` by its own line y ~ a + b x over the pairs:
    // sum e (y - a - b x) = sey - a se - b sex.
    let vxx = sxx - sx * sx / n;
    if vxx <= 0.0 {
        return f64::NAN;
    }
    let b = (sxy - sx * sy / n) / vxx;
    let a = (sy - b * sx) / n;
    let yy = syy - sy * sy / n - b * b * vxx;
    if yy <= 0.0 {
        return f64::NAN;
    }
    (sey - a * se - b * sex) / (see * yy).sqrt()
}

/// The surface velocity from the matches of one position.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceEstimate {
    /// [m/s] v_t0 by Eq. (A4); NaN where no lag passed.
    pub v: f64,
    /// [1] highest peak f_cc among the lags matched (NaN if none matched).
    pub fcc_max: f64,
    /// [1] lags that passed the threshold.
    pub lags_used: u8,
}

/// Eq. (A4) over `(Δt_k [s], match)` pairs: the f_cc²-weighted mean of Δr_k / Δt_k over
/// the lags with f_cc > `threshold`.
pub fn surface_velocity(matches: &[(f64, Option<Match>)], threshold: f64) -> SurfaceEstimate {
    let (mut num, mut den, mut used, mut best) = (0.0, 0.0, 0u8, f64::NAN);
    for (dt, m) in matches {
        let Some(m) = m else { continue };
        if best.is_nan() || m.fcc > best {
            best = m.fcc;
        }
        if m.fcc > threshold && *dt > 0.0 {
            let w = m.fcc * m.fcc;
            num += w * m.shift / dt;
            den += w;
            used = used.saturating_add(1);
        }
    }
    SurfaceEstimate {
        v: if used > 0 { num / den } else { f64::NAN },
        fcc_max: best,
        lags_used: used,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GRID: Grid = Grid::KEYENCE;

    /// A sloped base with a fixed wavy texture shifted by `d` [m].
    fn profile(d: f64) -> Vec<f32> {
        (0..800)
            .map(|p| {
                let x = GRID.x(p) - d;
                let tex = 2e-4 * (x * 6283.0).sin()
                    + 1e-4 * (x * 2900.0 + 1.0).sin()
                    + 8e-5 * (x * 11000.0 + 2.0).cos();
                (0.012 - 0.3 * GRID.x(p) + tex) as f32
            })
            .collect()
    }

    #[test]
    fn a_shifted_copy_is_found_to_a_fraction_of_a_pixel() {
        let before = profile(0.0);
        for d in [0.0, 3.3e-4, 1.0e-3, -2.2e-4] {
            let after = profile(d);
            let m = match_window(GRID, &before, &after, 0.02, 0.005, 2e-3).unwrap();
            assert!((m.shift - d).abs() < 0.1 * GRID.dx, "{d}: {m:?}");
            assert!(m.fcc > 0.95 && m.fcc < 1.05, "{m:?}");
        }
    }

    #[test]
    fn dropouts_and_a_peak_outside_the_search_range() {
        let before = profile(0.0);
        let mut after = profile(5e-4);
        for p in (300..500).step_by(7) {
            after[p] = f32::NAN;
        }
        let m = match_window(GRID, &before, &after, 0.02, 0.005, 2e-3).unwrap();
        assert!((m.shift - 5e-4).abs() < 0.1 * GRID.dx, "{m:?}");
        // Search range 0.3 mm < 0.5 mm displacement: the maximum sits on the edge.
        let m = match_window(GRID, &before, &after, 0.02, 0.005, 3e-4);
        assert!(m.is_none_or(|m| m.shift.abs() <= 3.5e-4), "{m:?}");
    }

    /// Issue 16, item 4: a line of 20 000 pixels (2 µm) took 89 s to analyse, the
    /// matches growing with the square of the pixels. Binned to the matching floor, the
    /// same texture shifted by 0.33 mm is found as on the 800-pixel line, to a tenth of
    /// a 50 µm pixel, at no more than 4 times the cost of a match there (625 times
    /// unbinned).
    #[test]
    fn a_dense_line_is_matched_on_bins_as_fast_as_the_paper_grid() {
        let dense = Grid {
            x0: 0.0,
            dx: 2e-6,
            n: 20_000,
        };
        let profile_on = |g: Grid, d: f64| -> Vec<f32> {
            (0..g.n)
                .map(|p| {
                    let x = g.x(p) - d;
                    let tex = 2e-4 * (x * 6283.0).sin()
                        + 1e-4 * (x * 2900.0 + 1.0).sin()
                        + 8e-5 * (x * 11000.0 + 2.0).cos();
                    (0.012 - 0.3 * g.x(p) + tex) as f32
                })
                .collect()
        };
        let d = 3.3e-4;
        let (cg, before) = coarsen(dense, &profile_on(dense, 0.0), MIN_MATCH_PITCH);
        let (cg2, after) = coarsen(dense, &profile_on(dense, d), MIN_MATCH_PITCH);
        assert_eq!(cg, cg2);
        assert_eq!((cg.dx / dense.dx).round(), 13.0);
        assert!(cg.n <= 20_000 / 13 && cg.dx >= MIN_MATCH_PITCH, "{cg:?}");
        // What a match costs: pixels in the window times shifts searched.
        let cost = |g: Grid| g.window(0.02, 0.005).0.len() * (2 * (0.024 / g.dx) as usize + 3);
        assert!(
            cost(cg) <= 4 * cost(GRID),
            "{} for {}",
            cost(cg),
            cost(GRID)
        );
        let m = match_window(cg, &before, &after, 0.02, 0.005, 0.024).unwrap();
        assert!((m.shift - d).abs() < 0.1 * GRID.dx, "{m:?}");
        assert!(m.fcc > 0.95, "{m:?}");
        // The paper's grid is not binned.
        let keyence = profile(0.0);
        let (g, same) = coarsen(GRID, &keyence, MIN_MATCH_PITCH);
        assert_eq!(g, GRID);
        assert!(
            same.iter()
                .zip(&keyence)
                .all(|(a, b)| a.to_bits() == b.to_bits())
        );
    }

    #[test]
    fn coarsen_averages_returns_and_drops_bins_mostly_without() {
        let g = Grid {
            x0: 1e-3,
            dx: 1e-5,
            n: 10,
        };
        let h = [
            1.0,
            3.0,
            f32::NAN,
            5.0,
            f32::NAN,
            f32::NAN,
            2.0,
            2.0,
            2.0,
            9.0,
        ];
        let (c, b) = coarsen(g, &h, 25e-6);
        assert_eq!(c.n, 3);
        assert!(
            (c.dx - 3e-5).abs() < 1e-18 && (c.x0 - 1.01e-3).abs() < 1e-15,
            "{c:?}"
        );
        assert_eq!(b[0], 2.0);
        assert!(b[1].is_nan());
        assert_eq!(b[2], 2.0);
    }

    #[test]
    fn table_ii_is_interpolated_and_clamped() {
        assert!((base_lag(&TABLE_II, 0.010) - 0.10).abs() < 1e-12);
        assert!((base_lag(&TABLE_II, 0.030) - 0.02).abs() < 1e-12);
        assert_eq!(base_lag(&TABLE_II, 0.001), 0.12);
        assert_eq!(base_lag(&TABLE_II, 0.039), 0.0);
        assert_eq!(base_lag(&[(0.0, 0.1), (0.01, -0.1)], 0.008), 0.0);
    }

    #[test]
    fn eq_a4_weights_by_fcc_squared_and_drops_weak_lags() {
        let m = |shift, fcc| Some(Match { shift, fcc });
        let e = surface_velocity(
            &[
                (0.1, m(1e-3, 1.0)),
                (0.2, m(1e-3, 0.5)),
                (0.3, m(9e-3, 0.3)),
                (0.4, None),
            ],
            0.4,
        );
        let want = (1.0 * 1e-2 + 0.25 * 5e-3) / 1.25;
        assert!((e.v - want).abs() < 1e-12, "{e:?}");
        assert_eq!(e.lags_used, 2);
        assert_eq!(e.fcc_max, 1.0);
        let e = surface_velocity(&[(0.1, m(1e-3, 0.2))], 0.4);
        assert!(e.v.is_nan() && e.lags_used == 0 && e.fcc_max == 0.2);
    }
}
