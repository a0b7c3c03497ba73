//! The streaming driver of the analysis: [`FlowAnalyzer`] takes profile scans in time
//! order and gives back complete `FlowEstimate`s (slope, height, flux, depth-averaged and
//! surface velocity at every analysis position), and [`NdtAccumulator`] gathers them and
//! fits the NDT model. The live analysis node and the offline `heapflow analyze` both use
//! these, so a bag replayed gives the same numbers as the live run.
//!
//! Time of a scan is its header stamp. Scans are nominally 0.02 s apart but may have gaps
//! or jitter: the later (or earlier) profile wanted at t + lag is the buffered scan of
//! nearest stamp, taken only when within `stamp_tolerance` (5 ms by default) of the
//! wanted time; otherwise that lag is missing (a surface lag is skipped, the flux is not
//! valid). An estimate is complete once a scan has arrived past its latest wanted time
//! plus the tolerance, as no later scan could then be nearer. The buffer holds only the
//! scans spanning the earliest and latest wanted times (about 0.3 s of scans by default).

use super::flux::{self, FluxForm, FluxStencil, Geometry};
use super::ndt::{MuMode, NdtFitError, fit_ndt};
use super::slope::{DEM_POSITIONS_M, HALF_WINDOW_M, LocalFit, local_fit};
use super::surface::{self, TABLE_II};
use super::{AnalysisError, Grid};
use crate::io::msgs::{FlowEstimate, Header, NdtFit, ProfileScan};
use std::collections::VecDeque;

/// Settings of the analysis; [`Default`] gives the paper's values for DEM piles.
#[derive(Clone, Debug, PartialEq)]
pub struct FlowConfig {
    /// [m] analysis positions (default 10, 20, 30 mm; laboratory: 5, 15, 25, 35 mm).
    pub positions: Vec<f64>,
    /// [m] half width of the slope fit (5 mm).
    pub half_window: f64,
    /// Planar (2D) or axisymmetric (3D, laboratory) flux.
    pub geometry: Geometry,
    /// Integrand of the flux (default: the paper's |dh|).
    pub flux_form: FluxForm,
    /// Which two profiles give the flux (default: centred on the analysed scan).
    pub flux_stencil: FluxStencil,
    /// [s] time between the two profiles of the flux (0.08 s: four scans; with the
    /// centred stencil, lag / 2 must be a whole number of scan periods, or no scan lies
    /// at the wanted times and every flux is invalid, as [`FlowAnalyzer::stats`] shows).
    pub flux_lag: f64,
    /// [m] full width of the boxcar smoothing applied before differencing (1 mm).
    pub flux_smooth: f64,
    /// [m] longest dropout run bridged by interpolation (1 mm).
    pub max_gap: f64,
    /// [m] half width of the pattern-matching window, (r_e - r_s) / 2 (5 mm).
    pub surface_half_window: f64,
    /// (r [m], Δt_0 [s]) sorted by r: Table II.
    pub lag_table: Vec<(f64, f64)>,
    /// [s] step between the lags Δt_k (0.02 s, one scan).
    pub lag_step: f64,
    /// [1] number of lags k = 1..n (6).
    pub n_lags: u8,
    /// [1] lags with peak f_cc above this enter Eq. (A4) (0.4).
    pub fcc_threshold: f64,
    /// [m/s] the pattern search covers |Δr| <= this times Δt_k (0.1 m/s).
    pub max_surface_speed: f64,
    /// [m] pattern matching bins finer lines to at least this pitch
    /// ([`surface::MIN_MATCH_PITCH`], 25 µm).
    pub min_match_pitch: f64,
    /// [s] how far a scan's stamp may lie from a wanted time (5 ms).
    pub stamp_tolerance: f64,
}

impl Default for FlowConfig {
    fn default() -> Self {
        FlowConfig {
            positions: DEM_POSITIONS_M.to_vec(),
            half_window: HALF_WINDOW_M,
            geometry: Geometry::Axisymmetric,
            flux_form: FluxForm::Absolute,
            flux_stencil: FluxStencil::Centred,
            flux_lag: 0.08,
            flux_smooth: 1e-3,
            max_gap: 1e-3,
            surface_half_window: 0.005,
            lag_table: TABLE_II.to_vec(),
            lag_step: 0.02,
            n_lags: 6,
            fcc_threshold: 0.4,
            max_surface_speed: 0.1,
            min_match_pitch: surface::MIN_MATCH_PITCH,
            stamp_tolerance: 0.005,
        }
    }
}

impl FlowConfig {
    /// Checks every setting; the error names the first bad one.
    pub fn validate(&self) -> Result<(), AnalysisError> {
        let bad = |name: &'static str, why: String| Err(AnalysisError::Config { name, why });
        let pos = |x: f64| x.is_finite() && x > 0.0;
        if self.positions.is_empty() {
            return bad("positions", "empty".into());
        }
        if self.positions.len() > 255 {
            return bad(
                "positions",
                format!("{} positions, at most 255", self.positions.len()),
            );
        }
        if let Some(r) = self.positions.iter().find(|r| !pos(**r)) {
            return bad("positions", format!("{r} m is not a positive position"));
        }
        for (name, v) in [
            ("half_window", self.half_window),
            ("flux_lag", self.flux_lag),
            ("surface_half_window", self.surface_half_window),
            ("lag_step", self.lag_step),
            ("max_surface_speed", self.max_surface_speed),
            ("min_match_pitch", self.min_match_pitch),
            ("stamp_tolerance", self.stamp_tolerance),
        ] {
            if !pos(v) {
                return bad(name, format!("{v} is not positive"));
            }
        }
        for (name, v) in [("flux_smooth", self.flux_smooth), ("max_gap", self.max_gap)] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(name, format!("{v} m is not a length >= 0"));
            }
        }
        if !(self.fcc_threshold.is_finite() && self.fcc_threshold < 1.0) {
            return bad(
                "fcc_threshold",
                format!("{} is not below 1", self.fcc_threshold),
            );
        }
        if self.n_lags == 0 {
            return bad("n_lags", "0 lags".into());
        }
        if self
            .lag_table
            .iter()
            .any(|(r, t)| !r.is_finite() || !t.is_finite())
            || self.lag_table.windows(2).any(|w| w[1].0 <= w[0].0)
        {
            return bad(
                "lag_table",
                format!(
                    "{:?} is not finite and sorted by strictly increasing r",
                    self.lag_table
                ),
            );
        }
        // Two lags must not land on the same scan.
        if self.stamp_tolerance >= 0.5 * self.lag_step {
            return bad(
                "stamp_tolerance",
                format!(
                    "{} s is not below half the lag step {} s",
                    self.stamp_tolerance, self.lag_step
                ),
            );
        }
        Ok(())
    }
}

/// Scans in a row on one new pixel grid after which the analysis takes that grid
/// ([`FlowAnalyzer::push`]): 0.1 s at 50 Hz, so that a stray scan does not end the
/// analysis on the grid every other scan has, and a first bad scan does not decide the
/// grid forever.
pub const REGRID_AFTER: u32 = 5;

/// One buffered scan, prepared once.
struct Frame {
    t: f64,
    header: Header,
    /// The heights as pattern matching sees them ([`surface::coarsen`]).
    matched: Vec<f32>,
    /// Gaps bridged and smoothed, for the flux.
    prepared: Vec<f64>,
    fits: Vec<LocalFit>,
}

/// Streams scans into complete `FlowEstimate`s.
pub struct FlowAnalyzer {
    cfg: FlowConfig,
    /// [s] Δt_0 per position.
    base_lags: Vec<f64>,
    /// [s] the latest and earliest wanted times relative to a scan.
    ahead: f64,
    behind: f64,
    grid: Option<Grid>,
    /// The grid of the frames' `matched` heights.
    match_grid: Option<Grid>,
    frames: VecDeque<Frame>,
    /// Index in `frames` of the oldest scan not yet given out.
    next: usize,
    /// A grid other than `grid` and the scans in a row that had it.
    new_grid: Option<(Grid, u32)>,
    /// What the last push did besides estimating (a re-grid), for the caller to log.
    notice: Option<String>,
    stats: StreamStats,
}

/// Counts of what the stream lacked, so that invalid output is never unexplained.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StreamStats {
    /// Estimates given out.
    pub estimates: u64,
    /// Estimates whose flux found no scan within the tolerance at one of its two times.
    pub flux_missing: u64,
    /// Surface lags (over all positions) for which no scan lay within the tolerance.
    pub lags_missing: u64,
}

impl FlowAnalyzer {
    /// An analyzer with `cfg`, checked by [`FlowConfig::validate`].
    pub fn new(cfg: FlowConfig) -> Result<FlowAnalyzer, AnalysisError> {
        cfg.validate()?;
        let base_lags: Vec<f64> = cfg
            .positions
            .iter()
            .map(|&r| surface::base_lag(&cfg.lag_table, r))
            .collect();
        let surf =
            base_lags.iter().fold(0.0, |a: f64, &b| a.max(b)) + cfg.n_lags as f64 * cfg.lag_step;
        let (fa, fb) = match cfg.flux_stencil {
            FluxStencil::Centred => (0.5 * cfg.flux_lag, 0.5 * cfg.flux_lag),
            FluxStencil::Forward => (cfg.flux_lag, 0.0),
        };
        Ok(FlowAnalyzer {
            ahead: surf.max(fa),
            behind: fb,
            base_lags,
            cfg,
            grid: None,
            match_grid: None,
            frames: VecDeque::new(),
            next: 0,
            new_grid: None,
            notice: None,
            stats: StreamStats::default(),
        })
    }

    /// The settings in use.
    pub fn config(&self) -> &FlowConfig {
        &self.cfg
    }

    /// What the stream lacked so far.
    pub fn stats(&self) -> StreamStats {
        self.stats
    }

    /// Scans held now (bounded by the lags, whatever the length of the stream).
    pub fn buffered(&self) -> usize {
        self.frames.len()
    }

    /// Feeds one scan (in time order). Returns the estimates that became complete (their
    /// later profiles have arrived), oldest first. A stamp not after the previous one is
    /// an error and the scan is not taken. So is a pixel grid unlike the analysis's,
    /// until [`REGRID_AFTER`] scans in a row have had it: that scan re-grids the
    /// analysis (the estimates of the scans on the old grid are given out, their later
    /// profiles missing, and [`Self::take_notice`] says so).
    pub fn push(&mut self, scan: &ProfileScan) -> Result<Vec<FlowEstimate>, AnalysisError> {
        let t = scan.header.stamp.as_secs_f64();
        let grid = Grid::of(scan)?;
        if let Some(last) = self.frames.back()
            && t <= last.t
        {
            return Err(AnalysisError::OutOfOrder { t, last: last.t });
        }
        let mut out = Vec::new();
        match self.grid {
            None => self.grid = Some(grid),
            Some(g) if g == grid => self.new_grid = None,
            Some(g) => {
                let run = match self.new_grid {
                    Some((n, k)) if n == grid => k + 1,
                    _ => 1,
                };
                let describe =
                    |g: Grid| format!("x_min {} m, pitch {} m, {} pixels", g.x0, g.dx, g.n);
                if run < REGRID_AFTER {
                    self.new_grid = Some((grid, run));
                    return Err(AnalysisError::Scan {
                        t,
                        why: format!(
                            "pixel grid ({}) differs from the analysis's ({}); {run} of \
                             {REGRID_AFTER} scans in a row on it re-grid the analysis",
                            describe(grid),
                            describe(g)
                        ),
                    });
                }
                out = (self.next..self.frames.len())
                    .map(|i| self.estimate(i))
                    .collect();
                self.frames.clear();
                self.next = 0;
                self.new_grid = None;
                self.grid = Some(grid);
                self.notice = Some(format!(
                    "re-gridded at the scan stamped {t} s, the {REGRID_AFTER}th in a row on \
                     ({}), from ({}); {} estimates of the old grid given out",
                    describe(grid),
                    describe(g),
                    out.len()
                ));
            }
        }
        let (match_grid, matched) = surface::coarsen(grid, &scan.heights, self.cfg.min_match_pitch);
        self.match_grid = Some(match_grid);
        let fits = self
            .cfg
            .positions
            .iter()
            .map(|&r| local_fit(scan, r, self.cfg.half_window))
            .collect();
        self.frames.push_back(Frame {
            t,
            header: scan.header.clone(),
            prepared: flux::prepare(&scan.heights, grid, self.cfg.max_gap, self.cfg.flux_smooth),
            matched,
            fits,
        });
        let tol = self.cfg.stamp_tolerance;
        while self.next < self.frames.len() && t >= self.frames[self.next].t + self.ahead + tol {
            out.push(self.estimate(self.next));
            self.next += 1;
        }
        self.prune();
        Ok(out)
    }

    /// What the last [`Self::push`] did besides estimating, once: a re-grid.
    pub fn take_notice(&mut self) -> Option<String> {
        self.notice.take()
    }

    /// End of data: the remaining estimates, with flux and surface velocity invalid where
    /// their later profiles never came. The analyzer is then empty and may start anew.
    pub fn finish(&mut self) -> Vec<FlowEstimate> {
        let out = (self.next..self.frames.len())
            .map(|i| self.estimate(i))
            .collect();
        self.stats = StreamStats::default();
        self.frames.clear();
        self.next = 0;
        self.grid = None;
        self.match_grid = None;
        self.new_grid = None;
        out
    }

    /// Drops the scans no pending estimate can want.
    fn prune(&mut self) {
        let Some(oldest) = self
            .frames
            .get(self.next)
            .or(self.frames.back())
            .map(|f| f.t)
        else {
            return;
        };
        let keep_from = oldest - self.behind - self.cfg.stamp_tolerance;
        while self.frames.front().is_some_and(|f| f.t < keep_from) {
            self.frames.pop_front();
            self.next -= 1;
        }
    }

    /// The buffered scan nearest to `t`, if within the tolerance.
    fn nearest(&self, t: f64) -> Option<&Frame> {
        let f = self
            .frames
            .iter()
            .min_by(|a, b| (a.t - t).abs().total_cmp(&(b.t - t).abs()))?;
        ((f.t - t).abs() <= self.cfg.stamp_tolerance).then_some(f)
    }

    fn estimate(&mut self, i: usize) -> FlowEstimate {
        let (e, flux_missing, lags_missing) = self.estimate_at(i);
        self.stats.estimates += 1;
        self.stats.flux_missing += u64::from(flux_missing);
        self.stats.lags_missing += lags_missing;
        e
    }

    /// The estimate of scan `i`, whether its flux pair was missing, and how many surface
    /// lags were.
    fn estimate_at(&self, i: usize) -> (FlowEstimate, bool, u64) {
        let cfg = &self.cfg;
        let grid = self.grid.expect("a frame implies a grid");
        let match_grid = self.match_grid.expect("a frame implies a grid");
        let f = &self.frames[i];
        let np = cfg.positions.len();
        let (ta, tb) = match cfg.flux_stencil {
            FluxStencil::Centred => (f.t - 0.5 * cfg.flux_lag, f.t + 0.5 * cfg.flux_lag),
            FluxStencil::Forward => (f.t, f.t + cfg.flux_lag),
        };
        let pair = self
            .nearest(ta)
            .zip(self.nearest(tb))
            .filter(|(a, b)| b.t > a.t);
        let mut e = FlowEstimate {
            header: f.header.clone(),
            r: cfg.positions.iter().map(|&r| r as f32).collect(),
            slope: f.fits.iter().map(|x| x.slope as f32).collect(),
            height: f.fits.iter().map(|x| x.height as f32).collect(),
            flux: vec![f32::NAN; np],
            v_mean: vec![f32::NAN; np],
            v_surface: vec![f32::NAN; np],
            fcc: vec![f32::NAN; np],
            lags_used: vec![0; np],
            n_points: f.fits.iter().map(|x| x.n_points as u32).collect(),
            valid: f.fits.iter().map(|x| x.valid).collect(),
            flux_valid: vec![false; np],
            surface_valid: vec![false; np],
            half_window: cfg.half_window as f32,
            flux_lag: pair.map_or(cfg.flux_lag, |(a, b)| b.t - a.t) as f32,
            geometry: cfg.geometry.code(),
        };
        let mut lags_missing = 0;
        for (k, &r) in cfg.positions.iter().enumerate() {
            if let Some((a, b)) = pair {
                let fit = f.fits[k];
                let q = flux::flux(
                    grid,
                    &a.prepared,
                    &b.prepared,
                    b.t - a.t,
                    r,
                    cfg.max_gap,
                    cfg.geometry,
                    cfg.flux_form,
                );
                if let Some(q) = q
                    && fit.valid
                    && fit.height > 0.0
                {
                    e.flux[k] = q as f32;
                    e.v_mean[k] = (q / fit.height) as f32;
                    e.flux_valid[k] = true;
                }
            }
            let matches: Vec<(f64, Option<surface::Match>)> = (1..=cfg.n_lags)
                .filter_map(|j| {
                    let later = self.nearest(f.t + self.base_lags[k] + j as f64 * cfg.lag_step);
                    if later.is_none() {
                        lags_missing += 1;
                    }
                    let later = later?;
                    let dt = later.t - f.t;
                    (dt > 0.0).then(|| {
                        let m = surface::match_window(
                            match_grid,
                            &f.matched,
                            &later.matched,
                            r,
                            cfg.surface_half_window,
                            cfg.max_surface_speed * dt,
                        );
                        (dt, m)
                    })
                })
                .collect();
            let s = surface::surface_velocity(&matches, cfg.fcc_threshold);
            e.fcc[k] = s.fcc_max as f32;
            e.lags_used[k] = s.lags_used;
            if s.lags_used > 0 {
                e.v_surface[k] = s.v as f32;
                e.surface_valid[k] = true;
            }
        }
        (e, pair.is_none(), lags_missing)
    }
}

/// One (slope, velocity) sample gathered by [`NdtAccumulator`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NdtPoint {
    /// [s] paper time (since the vibration reached its amplitude).
    pub t: f64,
    /// [m] analysis position.
    pub r: f64,
    /// [1] |grad h|.
    pub slope: f64,
    /// [m/s] depth-averaged velocity down the slope (the outward v_mean where h falls
    /// outward, its opposite where h rises); NaN where the flux was not valid.
    pub v_mean: f64,
    /// [m/s] surface velocity down the slope, likewise; NaN where no lag passed.
    pub v_surface: f64,
}

/// Gathers flow estimates and fits Eq. (1) and Eq. (16) to them.
///
/// A point enters the bulk fit where the slope fit and the flux were valid, |slope| > 0
/// and v_mean is finite; the surface fit likewise with the surface velocity. Velocities
/// of either sign are kept (dropping v < 0 would bias noisy data upward). With a fixed
/// mu, points with |slope| >= mu are left out (the model diverges there); with a free
/// mu, all enter and mu stays above the largest slope. An optional paper-time window
/// restricts the points fitted; all points stay available for plotting.
#[derive(Clone, Debug, Default)]
pub struct NdtAccumulator {
    points: Vec<NdtPoint>,
    /// The header of each point's estimate is not kept; only the latest stamp.
    latest: Option<(f64, Header)>,
    window: Option<(f64, f64)>,
}

impl NdtAccumulator {
    /// An empty accumulator fitting every point.
    pub fn new() -> NdtAccumulator {
        NdtAccumulator::default()
    }

    /// Fits only points with paper time in [t_start, t_end] [s].
    pub fn with_time_window(mut self, t_start: f64, t_end: f64) -> NdtAccumulator {
        self.window = Some((t_start, t_end));
        self
    }

    /// Adds the points of `est` taken at paper time `t_paper` [s].
    pub fn add(&mut self, est: &FlowEstimate, t_paper: f64) {
        for k in 0..est.r.len() {
            let ok = |v: &[bool]| v.get(k).copied().unwrap_or(false);
            let slope = est.slope.get(k).map_or(f64::NAN, |&s| (s as f64).abs());
            if !(ok(&est.valid) && slope.is_finite() && slope > 0.0) {
                continue;
            }
            let val = |flag: &[bool], v: &[f32]| {
                if ok(flag) {
                    v.get(k).map_or(f64::NAN, |&x| x as f64)
                } else {
                    f64::NAN
                }
            };
            // Eq. (1) gives the speed down the slope: project the outward-positive
            // velocities on the down-slope direction (a no-op where h falls outward).
            let down = if est.slope[k] > 0.0 { -1.0 } else { 1.0 };
            let p = NdtPoint {
                t: t_paper,
                r: est.r[k] as f64,
                slope,
                v_mean: down * val(&est.flux_valid, &est.v_mean),
                v_surface: down * val(&est.surface_valid, &est.v_surface),
            };
            if p.v_mean.is_finite() || p.v_surface.is_finite() {
                self.points.push(p);
            }
        }
        let stamp = est.header.stamp.as_secs_f64();
        if self.latest.as_ref().is_none_or(|(t, _)| stamp >= *t) {
            self.latest = Some((stamp, est.header.clone()));
        }
    }

    /// Every point gathered (also those outside the time window).
    pub fn points(&self) -> &[NdtPoint] {
        &self.points
    }

    /// Forgets all points.
    pub fn clear(&mut self) {
        self.points.clear();
        self.latest = None;
    }

    /// Fits both models with `v_vib` [m/s]; a fit with too few points (or that does not
    /// converge) has `valid = false` (`surface_valid = false`) and NaN parameters.
    pub fn fit(&self, v_vib: f64, mode: MuMode) -> NdtFit {
        self.fit_explained(v_vib, mode).0
    }

    /// [`NdtAccumulator::fit`], with the reason each invalid fit (bulk, surface) failed.
    pub fn fit_explained(
        &self,
        v_vib: f64,
        mode: MuMode,
    ) -> (NdtFit, Option<NdtFitError>, Option<NdtFitError>) {
        let in_window = |p: &&NdtPoint| self.window.is_none_or(|(a, b)| p.t >= a && p.t <= b);
        let below_mu = |s: f64, mode: MuMode| match mode {
            MuMode::Fixed(mu) => s < mu,
            MuMode::Free => true,
        };
        let pick = |v: fn(&NdtPoint) -> f64, mode: MuMode| -> Vec<&NdtPoint> {
            self.points
                .iter()
                .filter(in_window)
                .filter(|p| v(p).is_finite() && below_mu(p.slope, mode))
                .collect()
        };
        let run = |pts: &[&NdtPoint],
                   v: fn(&NdtPoint) -> f64,
                   mode: MuMode|
         -> Result<super::NdtParams, NdtFitError> {
            let xy: Vec<(f64, f64)> = pts.iter().map(|p| (p.slope, v(p))).collect();
            fit_ndt(&xy, v_vib, mode)
        };
        let bulk = pick(|p| p.v_mean, mode);
        let b = run(&bulk, |p| p.v_mean, mode);
        // The paper's procedure (Sec. IV A): mu is found from the bulk flow and then
        // held for every other fit, so with a free mu the surface fit takes the bulk's.
        // (The surface data alone rarely reach close enough to mu to pin it down.)
        let surface_mode = match (mode, &b) {
            (MuMode::Free, Ok(f)) => MuMode::Fixed(f.mu),
            _ => mode,
        };
        let surf = pick(|p| p.v_surface, surface_mode);
        let s = run(&surf, |p| p.v_surface, surface_mode);
        let used = bulk.iter().chain(surf.iter());
        let (mut t0, mut t1, mut s0, mut s1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for p in used {
            t0 = t0.min(p.t);
            t1 = t1.max(p.t);
            s0 = s0.min(p.slope);
            s1 = s1.max(p.slope);
        }
        let nan_if_none = |x: f64| if x.is_finite() { x } else { f64::NAN };
        let nan = f64::NAN;
        let (c, c_err, mu, mu_err) = b
            .as_ref()
            .map_or((nan, nan, nan, nan), |f| (f.c, f.c_err, f.mu, f.mu_err));
        let (c0, c0_err, mu0, mu0_err) = s
            .as_ref()
            .map_or((nan, nan, nan, nan), |f| (f.c, f.c_err, f.mu, f.mu_err));
        let fit = NdtFit {
            header: self
                .latest
                .as_ref()
                .map(|(_, h)| h.clone())
                .unwrap_or_default(),
            c,
            c_err,
            mu,
            mu_err,
            c0,
            c0_err,
            mu0,
            mu0_err,
            mu_fixed: matches!(mode, MuMode::Fixed(_)),
            n_points: bulk.len() as u32,
            n_points_surface: surf.len() as u32,
            valid: b.is_ok(),
            surface_valid: s.is_ok(),
            v_vib,
            t_start: nan_if_none(t0),
            t_end: nan_if_none(t1),
            slope_min: nan_if_none(s0),
            slope_max: nan_if_none(s1),
        };
        (fit, b.err(), s.err())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::synthetic::{Profiler, RoughSurface};

    /// A plane falling uniformly by `rate` [m/s] under a texture moving at 5 mm/s.
    fn scans(times: &[f64], rate: f64) -> Vec<ProfileScan> {
        let mut p = Profiler::new(1);
        let s = RoughSurface::new(0.012, 0.3, 0.005, 1e-3, 2e-4, 2.0, 7);
        times
            .iter()
            .map(|&t| p.scan(t, |x| s.height(x, t) - rate * t))
            .collect()
    }

    fn run(a: &mut FlowAnalyzer, scans: &[ProfileScan]) -> Vec<FlowEstimate> {
        let mut out = Vec::new();
        for s in scans {
            out.extend(a.push(s).unwrap());
            assert!(a.buffered() <= 20, "{}", a.buffered());
        }
        out.extend(a.finish());
        out
    }

    #[test]
    fn a_regular_stream_gives_every_field_with_a_bounded_buffer() {
        let times: Vec<f64> = (0..100).map(|k| k as f64 * 0.02).collect();
        let mut a = FlowAnalyzer::new(FlowConfig {
            geometry: Geometry::Planar,
            flux_form: FluxForm::Signed,
            ..FlowConfig::default()
        })
        .unwrap();
        let out = run(&mut a, &scans(&times, 1e-3));
        assert_eq!(out.len(), 100);
        // Stamps in order, one per scan.
        for (e, t) in out.iter().zip(&times) {
            assert!((e.header.stamp.as_secs_f64() - t).abs() < 1e-9);
        }
        let mid = &out[50];
        assert_eq!(mid.geometry, FlowEstimate::GEOMETRY_PLANAR);
        assert!((mid.flux_lag - 0.08).abs() < 1e-6);
        for k in 0..3 {
            // Uniform fall: planar q = rate x (texture moves, but its volume change is
            // zero on average over the line: allow its grain-scale share).
            let r = mid.r[k] as f64;
            assert!(mid.flux_valid[k] && mid.surface_valid[k], "{mid:?}");
            assert!(
                (mid.flux[k] as f64 / (1e-3 * r) - 1.0).abs() < 0.1,
                "{k}: {mid:?}"
            );
            assert!((mid.v_mean[k] / mid.flux[k] * mid.height[k] - 1.0).abs() < 1e-5);
            assert!(
                (mid.v_surface[k] as f64 / 0.005 - 1.0).abs() < 0.05,
                "{k}: {mid:?}"
            );
            assert_eq!(mid.lags_used[k], 6);
            assert!(mid.fcc[k] > 0.9);
        }
        // The first two scans have no scan 0.04 s before: flux invalid, surface fine.
        assert!(!out[0].flux_valid[0] && !out[1].flux_valid[0] && out[2].flux_valid[0]);
        assert!(out[0].surface_valid[0]);
        // The last ones lack their later scans: surface at 10 mm needs up to 0.22 s ahead.
        let last = &out[99];
        assert!(!last.flux_valid[0] && !last.surface_valid[0] && last.v_surface[0].is_nan());
        // Scan 91 (t = 1.82 s): lags to 1.94..2.04 s, three of them within the data.
        assert!(
            out[91].surface_valid[0] && out[91].lags_used[0] == 3,
            "{:?}",
            out[91]
        );
        let st = a.stats();
        assert_eq!(st, StreamStats::default(), "finish resets the counts");
    }

    /// Issue 16, item 5: a first scan of 2 pixels at a 1 m pitch made the analysis
    /// refuse every later scan (100 of 100, no /flow). Five good scans in a row now
    /// re-grid it, and the rest are analysed as in a stream without the bad scan.
    #[test]
    fn a_bad_first_grid_gives_way_to_a_sustained_good_one() {
        let times: Vec<f64> = (0..101).map(|k| k as f64 * 0.02).collect();
        let good = scans(&times, 1e-3);
        let bad = |s: &ProfileScan| {
            let mut b = s.clone();
            b.heights = vec![0.01, 0.01];
            b.x_increment = 1.0;
            b
        };
        let mut a = FlowAnalyzer::new(FlowConfig::default()).unwrap();
        assert!(a.push(&bad(&good[0])).unwrap().is_empty());
        let mut out = Vec::new();
        let mut refused = 0;
        for s in &good[1..] {
            match a.push(s) {
                Ok(e) => out.extend(e),
                Err(e) => {
                    refused += 1;
                    assert!(e.to_string().contains("re-grid"), "{e}");
                }
            }
            if let Some(n) = a.take_notice() {
                assert!(n.contains("re-gridded") && n.contains("800 pixels"), "{n}");
                assert_eq!(out.len(), 1, "the bad scan's estimate is given out");
            }
        }
        out.extend(a.finish());
        assert_eq!(refused, REGRID_AFTER as usize - 1);
        // One for the bad scan, one per good scan taken; the middle ones complete.
        assert_eq!(out.len(), 1 + 100 - refused);
        let mid = &out[50];
        assert!(
            mid.surface_valid.iter().all(|&v| v) && mid.flux_valid[1],
            "{mid:?}"
        );
        // A stray scan on another grid is refused and the analysis stays on its grid.
        let mut a = FlowAnalyzer::new(FlowConfig::default()).unwrap();
        for (k, s) in good.iter().enumerate().take(30) {
            let r = if k == 10 { a.push(&bad(s)) } else { a.push(s) };
            assert_eq!(r.is_err(), k == 10, "scan {k}");
            assert!(a.take_notice().is_none());
        }
    }

    #[test]
    fn jitter_is_tolerated_and_gaps_skip_lags() {
        // ±2 ms jitter, and scans 40..=45 lost.
        let times: Vec<f64> = (0..80)
            .filter(|k| !(40..=45).contains(k))
            .map(|k| k as f64 * 0.02 + if k % 2 == 0 { 0.002 } else { -0.002 } + 0.01)
            .collect();
        let mut a = FlowAnalyzer::new(FlowConfig::default()).unwrap();
        let mut out = Vec::new();
        for s in scans(&times, 0.0) {
            out.extend(a.push(&s).unwrap());
        }
        let st = a.stats();
        assert!(st.flux_missing > 0 && st.lags_missing > 0, "{st:?}");
        // Scan 30 (t = 0.61): its lags at 10 mm reach 0.83 s = scan 41, lost.
        let e = out
            .iter()
            .find(|e| (e.header.stamp.as_secs_f64() - 0.61).abs() < 0.003)
            .unwrap();
        assert!(e.surface_valid[0] && e.lags_used[0] < 6, "{e:?}");
        assert!((e.v_surface[0] as f64 / 0.005 - 1.0).abs() < 0.05, "{e:?}");
        // Jitter in the lags is taken from the real stamps.
        let e = &out[10];
        assert!((e.v_surface[1] as f64 / 0.005 - 1.0).abs() < 0.05, "{e:?}");
    }

    #[test]
    fn bad_streams_and_settings_are_errors() {
        let s = scans(&[0.0, 0.02], 0.0);
        let mut a = FlowAnalyzer::new(FlowConfig::default()).unwrap();
        a.push(&s[1]).unwrap();
        assert!(matches!(
            a.push(&s[0]),
            Err(AnalysisError::OutOfOrder { .. })
        ));
        let mut other = s[1].clone();
        other.header.stamp = crate::io::msgs::Time::from_secs_f64(1.0).unwrap();
        other.x_increment = 1e-4;
        let e = a.push(&other).unwrap_err();
        assert!(e.to_string().contains("pixel grid"), "{e}");
        for bad in [
            FlowConfig {
                positions: vec![],
                ..FlowConfig::default()
            },
            FlowConfig {
                flux_lag: -1.0,
                ..FlowConfig::default()
            },
            FlowConfig {
                stamp_tolerance: 0.015,
                ..FlowConfig::default()
            },
            FlowConfig {
                lag_table: vec![(0.02, 0.1), (0.01, 0.0)],
                ..FlowConfig::default()
            },
        ] {
            assert!(FlowAnalyzer::new(bad).is_err());
        }
    }

    #[test]
    fn the_accumulator_fits_what_it_gathered() {
        let mut acc = NdtAccumulator::new();
        let (fit, why, why_s) = acc.fit_explained(0.05, MuMode::Free);
        assert!(!fit.valid && fit.c.is_nan() && fit.n_points == 0);
        assert_eq!(why, Some(NdtFitError::TooFewPoints { n: 0, need: 3 }));
        assert!(why_s.is_some());
        for (i, s) in [0.05, 0.1, 0.15, 0.2, 0.25, 0.3].iter().enumerate() {
            let v = crate::analysis::ndt_velocity(*s, 0.068, 0.35, 0.05) as f32;
            let e = FlowEstimate {
                r: vec![0.01],
                slope: vec![-*s as f32],
                height: vec![0.005],
                v_mean: vec![v],
                v_surface: vec![2.0 * v],
                valid: vec![true],
                flux_valid: vec![true],
                surface_valid: vec![i % 2 == 0 || i == 5],
                ..Default::default()
            };
            acc.add(&e, i as f64);
        }
        let fit = acc.fit(0.05, MuMode::Free);
        assert!(fit.valid && fit.surface_valid, "{fit:?}");
        assert!(
            (fit.c / 0.068 - 1.0).abs() < 1e-4 && (fit.mu / 0.35 - 1.0).abs() < 1e-4,
            "{fit:?}"
        );
        assert!(
            (fit.c0 / 0.136 - 1.0).abs() < 1e-4 && fit.n_points_surface == 4,
            "{fit:?}"
        );
        assert_eq!((fit.n_points, fit.t_start, fit.t_end), (6, 0.0, 5.0));
        assert!((fit.slope_max - 0.3).abs() < 1e-6 && !fit.mu_fixed);
        // A fixed mu below some slopes leaves them out.
        let fit = acc.fit(0.05, MuMode::Fixed(0.28));
        assert_eq!(fit.n_points, 5);
        assert!(fit.mu_fixed && fit.mu == 0.28 && fit.mu_err == 0.0);
        // A point where h rises outward, flowing inward: counted down the slope.
        let mut up = acc.clone();
        let v = crate::analysis::ndt_velocity(0.12, 0.068, 0.35, 0.05) as f32;
        up.add(
            &FlowEstimate {
                r: vec![0.01],
                slope: vec![0.12],
                v_mean: vec![-v],
                valid: vec![true],
                flux_valid: vec![true],
                surface_valid: vec![false],
                ..Default::default()
            },
            6.0,
        );
        assert!((up.points()[6].v_mean - v as f64).abs() < 1e-9);
        let fit = up.fit(0.05, MuMode::Free);
        assert!(
            fit.n_points == 7 && (fit.c / 0.068 - 1.0).abs() < 1e-4,
            "{fit:?}"
        );
        // A time window.
        let mut w = acc.clone().with_time_window(2.0, 4.0);
        assert_eq!(w.fit(0.05, MuMode::Free).n_points, 3);
        assert_eq!(w.points().len(), 6);
        w.clear();
        assert!(w.points().is_empty());
    }
}
