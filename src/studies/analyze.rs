//! `heapflow analyze`: the paper's analysis run offline on a recorded experiment (a
//! rosbag2 bag, from heapflow or from a real profiler republished as ProfileScan) or on
//! a profile CSV exported by lab software. The same streaming estimators as the live
//! analysis node ([`crate::analysis::FlowAnalyzer`]), then the NDT fits, the shear-band
//! fits where the input has DEM velocity profiles, and the paper's figures.
//!
//! [`AnalyzeOptions::paper_protocol`] (`--protocol paper`) is the paper's protocol as one
//! option set: mu held at 0.28 (2D) or 0.35 (3D) while c and c_0 are fitted, only the
//! estimates at t = 0.1·√2ⁿ s entering the fits ([`crate::analysis::protocol`]), and mu
//! fitted free on the same selection reported beside it (`mu_free` in fit.json).
//!
//! Output goes to a new directory: everything is written into a hidden sibling first
//! and renamed into place at the end, so a failed analysis leaves nothing half-written.

use crate::analysis::io::Input;
use crate::analysis::protocol::{TimeSampling, paper_mu, paper_time_tolerance};
use crate::analysis::scene_defaults::scene_flow_config;
use crate::analysis::shear_band::{FitWindow, ShearBandAnalysis};
use crate::analysis::{
    FlowAnalyzer, FlowConfig, FluxForm, Geometry, LAB_POSITIONS_M, MuMode, NdtAccumulator,
    NdtFitError, local_fit,
};
use crate::io::msgs::{FlowEstimate, NdtFit, ProfileScan};
use crate::studies::plots;
use crate::studies::plots::{NdtCurve, PointSet, VelocitySlopeFigure};
use crate::studies::report::ensure_new_output_dir;
use crate::studies::report::write_dir_atomically;
use crate::studies::report::write_output;
use anyhow::{Context as _, Result, bail};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Fewest scans worth analysing: one surface-velocity estimate needs the scan and
/// 0.24 s of later ones (Table II's largest Δt_0 plus six lags).
pub const MIN_SCANS: usize = 15;

/// A fitted parameter: (value, standard error, points).
pub type FitSummary = (f64, f64, usize);

/// A named set of analysis settings: the settings an [`AnalyzeOptions`] leaves `None`
/// are taken from it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Protocol {
    /// The paper's (Sec. III, IV A, IV B): mu held at 0.28 (2D) or 0.35 (3D), by the
    /// input's dimension (a bag's scene; for a CSV, planar 2D and axisymmetric 3D), and
    /// only the estimates at the scans nearest t = 0.1·√2ⁿ s in the fits. The rest is
    /// heapflow's default, which is the paper's where docs/analysis.md does not say
    /// otherwise ("The paper's protocol").
    Paper,
}

impl Protocol {
    /// The name fit.json and the command line use.
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Paper => "paper",
        }
    }
}

/// Options of `heapflow analyze`.
#[derive(Clone, Debug, Default)]
pub struct AnalyzeOptions {
    /// A protocol supplying the settings left `None` here (default: none, heapflow's
    /// defaults).
    pub protocol: Option<Protocol>,
    /// Which estimates enter the fits (default: every scan's, or the protocol's).
    pub times: Option<TimeSampling>,
    /// Flux geometry; default: from the bag's scene (2D planar, 3D axisymmetric).
    pub geometry: Option<Geometry>,
    /// [m/s] v_vib; default: the bag's `/vibration`.
    pub v_vib: Option<f64>,
    /// mu fixed at a value, or fitted with c (default: free, or the protocol's).
    pub mu: Option<MuMode>,
    /// [m] analysis positions; default: the paper's DEM positions (scaled to the disk
    /// for a heapflow bag), or its laboratory positions for a CSV.
    pub positions: Option<Vec<f64>>,
    /// Flux integrand (default: signed, mass conservation; `Absolute` is Eq. (15)'s
    /// |dh| taken literally).
    pub flux_form: Option<crate::analysis::FluxForm>,
    /// [s] paper time from which estimates enter the fits (default 0: the end of the
    /// vibration ramp; a CSV's times count as paper time).
    pub fit_start: Option<f64>,
    /// The depths Eq. (18) is fitted on (default: the upper half of each profile, as
    /// the paper).
    pub shear_band_window: Option<FitWindow>,
}

impl AnalyzeOptions {
    /// The paper's protocol for a pile of `dimension` (2 or 3): [`Protocol::Paper`]
    /// with its mu (0.28 in 2D, 0.35 in 3D) and times given explicitly, the rest left to
    /// the defaults (the paper's DEM positions r = 10, 20, 30 mm, scaled to the disk).
    /// Set a field after the call to override that setting; fit.json then lists it in
    /// `protocol_overrides`.
    ///
    /// # Panics
    /// On a `dimension` other than 2 or 3.
    pub fn paper_protocol(dimension: u8) -> AnalyzeOptions {
        let mu = paper_mu(dimension)
            .unwrap_or_else(|| panic!("paper_protocol: dimension {dimension}, not 2 or 3"));
        AnalyzeOptions {
            protocol: Some(Protocol::Paper),
            times: Some(TimeSampling::Paper),
            mu: Some(MuMode::Fixed(mu)),
            ..AnalyzeOptions::default()
        }
    }
}

/// What an analysis found.
#[derive(Debug)]
pub struct AnalyzeReport {
    /// Scans analysed.
    pub scans: usize,
    /// Flow estimates (one per scan).
    pub estimates: usize,
    /// The NDT fits.
    pub fit: NdtFit,
    /// With mu fixed: the same selection of estimates fitted with mu free (the surface
    /// fit holding that fit's mu); `None` when mu was free.
    pub mu_free: Option<NdtFit>,
    /// Which estimates entered the fits.
    pub times: TimeSampling,
    /// The protocol the settings came from, if any.
    pub protocol: Option<Protocol>,
    /// Scans whose estimates were offered to the fits (at t >= fit_start, and the
    /// paper's times with [`TimeSampling::Paper`]).
    pub fit_scans: usize,
    /// Eq. (19): (a, standard error, profiles), when the input had velocity profiles.
    pub a: Option<FitSummary>,
    /// Eq. (16) fitted to the velocity profiles' v_t0 (paper Fig. 4f): (c0, standard
    /// error, points), when the input had velocity profiles.
    pub c0_profiles: Option<FitSummary>,
    /// The settings used.
    pub geometry: Geometry,
    /// [m] analysis positions used.
    pub positions: Vec<f64>,
    /// The files written, inside the output directory.
    pub files: Vec<PathBuf>,
}

/// Runs the analysis of `input` into the new directory `out`.
pub fn analyze(input: &Path, out: &Path, opts: &AnalyzeOptions) -> Result<AnalyzeReport> {
    ensure_new_output_dir(out)?;
    let input_data = Input::read(input, MIN_SCANS)?;
    let scene = match &input_data {
        Input::Bag(b) => b.scene.clone(),
        Input::Csv { .. } => None,
    };
    let geometry = match (opts.geometry, input_data.geometry()) {
        (Some(g), _) => g,
        (None, Some(g)) => g,
        (None, None) => bail!(
            "{}: the input does not say whether the pile is planar (2D) or axisymmetric (3D, \
             laboratory); give --geometry planar|axisymmetric",
            input.display()
        ),
    };
    let v_vib = match (opts.v_vib, &input_data) {
        (Some(v), _) => v,
        (None, Input::Bag(b)) => match &b.vibration {
            Some(vib) => match vib.constant() {
                Some(seg) => seg.v_vib,
                None => bail!(
                    "{}: the drive changed during the bag ({} segments of /vibration); one fit \
                     needs one v_vib: give --v-vib",
                    input.display(),
                    vib.segments.len()
                ),
            },
            None => bail!(
                "{}: the bag has no /vibration; give --v-vib",
                input.display()
            ),
        },
        (None, Input::Csv { .. }) => bail!(
            "{}: a profile CSV does not carry the vibration; give --v-vib (m/s, A 2 pi f)",
            input.display()
        ),
    };
    // The defaults: a heapflow bag's scene's (the paper's positions and windows carried
    // over to its disk), the paper's DEM positions for another bag, the lab's for a
    // CSV; then what was asked.
    let mut cfg = match (&scene, &input_data) {
        (Some(s), _) => scene_flow_config(s),
        (None, Input::Bag(_)) => FlowConfig::default(),
        (None, Input::Csv { .. }) => FlowConfig {
            positions: LAB_POSITIONS_M.to_vec(),
            ..FlowConfig::default()
        },
    };
    let default_positions = cfg.positions.clone();
    cfg.geometry = geometry;
    cfg.flux_form = opts.flux_form.unwrap_or(FluxForm::Signed);
    if let Some(p) = &opts.positions {
        cfg.positions = p.clone();
    }
    cfg.validate()
        .map_err(|e| anyhow::anyhow!("analysis settings: {e}"))?;
    // The protocol's settings, for the input's dimension, where none is given.
    let dimension = scene.as_ref().map_or(
        match geometry {
            Geometry::Planar => 2,
            Geometry::Axisymmetric => 3,
        },
        |s| s.dimension,
    );
    let proto = match opts.protocol {
        None => None,
        Some(Protocol::Paper) if paper_mu(dimension).is_some() => {
            Some(AnalyzeOptions::paper_protocol(dimension))
        }
        Some(p) => bail!(
            "{}: the {} protocol is for 2D and 3D piles, the input is {dimension}D",
            input.display(),
            p.name()
        ),
    };
    let mu = opts
        .mu
        .or(proto.as_ref().and_then(|p| p.mu))
        .unwrap_or(MuMode::Free);
    let times = opts
        .times
        .or(proto.as_ref().and_then(|p| p.times))
        .unwrap_or_default();
    let t0 = input_data.t0_s().unwrap_or(0.0);
    let fit_start = opts.fit_start.unwrap_or(0.0);
    let shear_window = opts.shear_band_window.unwrap_or_default();
    // What was asked that the protocol would not have chosen.
    let overrides: Vec<&'static str> = match &proto {
        None => Vec::new(),
        Some(p) => [
            ("mu", Some(mu) != p.mu),
            ("times", Some(times) != p.times),
            // (A geometry the input does not give is required, not an override.)
            (
                "geometry",
                input_data
                    .geometry()
                    .is_some_and(|g| opts.geometry.is_some_and(|o| o != g)),
            ),
            ("positions", cfg.positions != default_positions),
            ("flux_form", cfg.flux_form != FluxForm::Signed),
            ("fit_start", fit_start != 0.0),
            ("shear_band_window", shear_window != FitWindow::UpperHalf),
        ]
        .into_iter()
        .filter_map(|(name, differs)| differs.then_some(name))
        .collect(),
    };

    // The estimates, scan by scan, as the live node makes them.
    let mut analyzer = FlowAnalyzer::new(cfg.clone()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut estimates: Vec<FlowEstimate> = Vec::with_capacity(input_data.scans().len());
    for (i, scan) in input_data.scans().iter().enumerate() {
        let done = analyzer.push(scan).map_err(|e| {
            anyhow::anyhow!(
                "{}: scan {} (t = {} s): {e}",
                input.display(),
                i + 1,
                scan.header.stamp.as_secs_f64()
            )
        })?;
        estimates.extend(done);
    }
    estimates.extend(analyzer.finish());
    // Every scan was read and estimated (the flux and the surface velocity of a scan
    // need its neighbours); the time sampling picks the estimates that are fitted.
    let est_t: Vec<f64> = estimates
        .iter()
        .map(|e| e.header.stamp.as_secs_f64() - t0)
        .collect();
    let chosen: Vec<usize> = times
        .select(&est_t)
        .into_iter()
        .filter(|&i| est_t[i] >= fit_start)
        .collect();
    let mut acc = NdtAccumulator::new().with_time_window(fit_start, f64::INFINITY);
    for &i in &chosen {
        acc.add(&estimates[i], est_t[i]);
    }
    let (fit, why, why_surface) = acc.fit_explained(v_vib, mu);
    // With mu held, the same points fitted with mu free as well.
    let mu_free = matches!(mu, MuMode::Fixed(_)).then(|| acc.fit_explained(v_vib, MuMode::Free));
    if !fit.valid {
        bail!(
            "{}: Eq. (1) cannot be fitted to the {} valid (slope, depth-averaged velocity) \
             points from {} scans at t >= {fit_start} s (positions {:?} mm): {}",
            input.display(),
            fit.n_points,
            input_data.scans().len(),
            cfg.positions.iter().map(|r| r * 1e3).collect::<Vec<_>>(),
            why.map_or("no reason given".to_string(), |e| e.to_string())
        );
    }
    let surface_note = why_surface.map(|e| e.to_string());

    // Shear band, for DEM input with velocity profiles.
    let shear = shear_band_of(&input_data, times, fit_start, &cfg, shear_window)?;

    // Write everything beside the target, then move it into place.
    let record = Record {
        times,
        tolerance_s: (times == TimeSampling::Paper)
            .then(|| paper_time_tolerance(&est_t))
            .flatten(),
        fit_times: chosen.iter().map(|&i| est_t[i]).collect(),
        protocol: opts.protocol,
        overrides,
        mu_free: mu_free.as_ref(),
        shear_window,
    };
    let (files, c0_profiles) = write_dir_atomically(out, |tmp| {
        write_outputs(
            tmp,
            &estimates,
            t0,
            &fit,
            mu,
            geometry,
            &cfg,
            &acc,
            shear.as_ref(),
            input_data.scans(),
            surface_note.as_deref(),
            &record,
        )
    })?;
    Ok(AnalyzeReport {
        scans: input_data.scans().len(),
        estimates: estimates.len(),
        fit,
        mu_free: mu_free.map(|(f, _, _)| f),
        times,
        protocol: opts.protocol,
        fit_scans: chosen.len(),
        a: shear
            .as_ref()
            .and_then(|s| s.eq19())
            .map(|f| (f.a, f.a_err, f.n)),
        c0_profiles,
        geometry,
        positions: cfg.positions.clone(),
        files: files.into_iter().map(|f| out.join(f)).collect(),
    })
}

/// What fit.json records of the protocol and the time sampling.
struct Record<'a> {
    times: TimeSampling,
    /// [s] the paper-time tolerance, with [`TimeSampling::Paper`].
    tolerance_s: Option<f64>,
    /// [s] paper times of the scans whose estimates were offered to the fits.
    fit_times: Vec<f64>,
    protocol: Option<Protocol>,
    overrides: Vec<&'static str>,
    /// The mu-free fit of the same points, and why its bulk and surface fits failed.
    mu_free: Option<&'a (NdtFit, Option<NdtFitError>, Option<NdtFitError>)>,
    /// The depths of the Eq. (18) fits.
    shear_window: FitWindow,
}

/// Eq. (16) fitted to the velocity profiles' v_t0 (paper Fig. 4f) with `mu` held, over
/// the profiles with a slope below it.
fn fit_profile_c0(
    sb: &ShearBandAnalysis,
    v_vib: f64,
    mu: f64,
) -> Option<crate::analysis::NdtParams> {
    let pts: Vec<(f64, f64)> = sb
        .scaling_points()
        .iter()
        .filter(|p| p.slope < mu)
        .map(|p| (p.slope, p.v_t0))
        .collect();
    crate::analysis::fit_ndt(&pts, v_vib, MuMode::Fixed(mu)).ok()
}

/// Eq. (18) fitted to the DEM velocity profiles of `input` and Eq. (19) over them
/// (paper Sec. IV B), as `heapflow analyze` does: the profiles at the times `times`
/// selects, from `fit_start` [s] paper time on, each with the slopes at its positions
/// measured on the scan nearest it (within `cfg.stamp_tolerance`, over
/// `cfg.half_window`). `None` when the input has no velocity profiles.
pub fn shear_band_of(
    input: &Input,
    times: TimeSampling,
    fit_start: f64,
    cfg: &FlowConfig,
    window: FitWindow,
) -> Result<Option<ShearBandAnalysis>> {
    let Input::Bag(b) = input else {
        return Ok(None);
    };
    let Some(vps) = b.velocity_profiles.as_ref().filter(|v| !v.is_empty()) else {
        return Ok(None);
    };
    let d = b
        .scene
        .as_ref()
        .map(|s| s.grain.diameter_mm * 1e-3)
        .context("velocity profiles without the scene's grain diameter")?;
    let t0 = input.t0_s().unwrap_or(0.0);
    let mut sb = ShearBandAnalysis::new(d)
        .and_then(|sb| sb.with_window(window))
        .map_err(anyhow::Error::msg)?;
    // The profiles at the selected times (each one is averaged over the steps since
    // the one before, whatever is selected).
    let vp_t: Vec<f64> = vps
        .iter()
        .map(|vp| vp.header.stamp.as_secs_f64() - t0)
        .collect();
    for i in times.select(&vp_t) {
        let (vp, t) = (&vps[i], vps[i].header.stamp.as_secs_f64());
        if vp_t[i] < fit_start {
            continue;
        }
        let Some(scan) = nearest_scan(&b.scans, t, cfg.stamp_tolerance) else {
            continue;
        };
        let slopes: Vec<f64> =
            vp.r.iter()
                .map(|&r| {
                    let f = local_fit(scan, r as f64, cfg.half_window);
                    if f.valid { f.slope } else { f64::NAN }
                })
                .collect();
        sb.add(vp, &slopes).map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok(Some(sb))
}

/// [s] the times of the surface profiles the figures show (paper Fig. 1c, 2a): t = 0
/// (the end of the ramp) and the paper's t = 0.1·√2ⁿ s.
pub fn profile_figure_times() -> Vec<f64> {
    let mut times = vec![0.0];
    times.extend((0..20).map(|n| 0.1 * 2f64.sqrt().powi(n)));
    times
}

/// The scan nearest paper time `t` [s] (the scans' clock minus `t0` [s]), when one is
/// within 11 ms of it (half the profiler's 50 Hz interval, and a margin).
pub fn scan_at(scans: &[ProfileScan], t0: f64, t: f64) -> Option<&ProfileScan> {
    nearest_scan(scans, t + t0, 0.011)
}

fn nearest_scan(scans: &[ProfileScan], t: f64, tol: f64) -> Option<&ProfileScan> {
    let i = scans.partition_point(|s| s.header.stamp.as_secs_f64() < t);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter_map(|j| scans.get(j))
        .min_by(|a, b| {
            let da = (a.header.stamp.as_secs_f64() - t).abs();
            let db = (b.header.stamp.as_secs_f64() - t).abs();
            da.total_cmp(&db)
        })
        .filter(|s| (s.header.stamp.as_secs_f64() - t).abs() <= tol)
}

fn num(x: f64) -> String {
    if x.is_finite() {
        format!("{x:e}")
    } else {
        String::new()
    }
}

fn json_num(x: f64) -> serde_json::Value {
    serde_json::Number::from_f64(x).map_or(serde_json::Value::Null, serde_json::Value::Number)
}

#[allow(clippy::too_many_arguments)]
fn write_outputs(
    dir: &Path,
    estimates: &[FlowEstimate],
    t0: f64,
    fit: &NdtFit,
    mu: MuMode,
    geometry: Geometry,
    cfg: &FlowConfig,
    acc: &NdtAccumulator,
    shear: Option<&ShearBandAnalysis>,
    scans: &[ProfileScan],
    surface_note: Option<&str>,
    record: &Record,
) -> Result<(Vec<PathBuf>, Option<FitSummary>)> {
    let mut files = Vec::new();
    // flow.csv: one row per position and time, SI units named in the header; empty
    // fields where a value could not be computed.
    let mut csv = String::from(
        "t_s,r_m,slope,h_m,q_m2_s,v_mean_m_s,v_surface_m_s,fcc,lags_used,slope_valid,flux_valid,surface_valid\n",
    );
    for e in estimates {
        let t = e.header.stamp.as_secs_f64() - t0;
        for k in 0..e.r.len() {
            // f32 fields printed at f32 precision (shortest round-trip digits).
            let f = |v: &[f32]| {
                if v[k].is_finite() {
                    format!("{:e}", v[k])
                } else {
                    String::new()
                }
            };
            writeln!(
                csv,
                "{},{},{},{},{},{},{},{},{},{},{},{}",
                num(t),
                f(&e.r),
                f(&e.slope),
                f(&e.height),
                f(&e.flux),
                f(&e.v_mean),
                f(&e.v_surface),
                f(&e.fcc),
                e.lags_used[k],
                e.valid[k] as u8,
                e.flux_valid[k] as u8,
                e.surface_valid[k] as u8
            )
            .expect("writing to a String");
        }
    }
    write_output(dir, "flow.csv", csv.as_bytes(), &mut files)?;

    // fit.json
    let mut j = serde_json::json!({
        "c": json_num(fit.c), "c_err": json_num(fit.c_err),
        "c0": json_num(fit.c0), "c0_err": json_num(fit.c0_err),
        "mu": json_num(fit.mu), "mu_err": json_num(fit.mu_err),
        "mu0": json_num(fit.mu0), "mu0_err": json_num(fit.mu0_err),
        "mu_fixed": matches!(mu, MuMode::Fixed(_)),
        "n_points": fit.n_points, "n_points_surface": fit.n_points_surface,
        "surface_valid": fit.surface_valid,
        "surface_invalid_reason": surface_note,
        "v_vib": json_num(fit.v_vib),
        "geometry": match geometry { Geometry::Planar => "planar", Geometry::Axisymmetric => "axisymmetric" },
        "t_start": json_num(fit.t_start), "t_end": json_num(fit.t_end),
        "slope_min": json_num(fit.slope_min), "slope_max": json_num(fit.slope_max),
        "positions_m": cfg.positions, "half_window_m": cfg.half_window,
        "flux_lag_s": cfg.flux_lag,
        "flux_form": match cfg.flux_form { FluxForm::Absolute => "absolute", FluxForm::Signed => "signed" },
        "scans": scans.len(),
        "times": record.times.name(),
        "n_scans_fitted": record.fit_times.len(),
        "protocol": record.protocol.map(Protocol::name),
        "shear_band_window": match record.shear_window {
            FitWindow::UpperHalf => serde_json::Value::from("upper_half"),
            FitWindow::Depth(z) => serde_json::json!({ "depth_d": z }),
        },
    });
    if record.times == TimeSampling::Paper {
        j["times_tolerance_s"] = record.tolerance_s.map_or(serde_json::Value::Null, json_num);
        j["fit_times_s"] = record.fit_times.clone().into();
    }
    if record.protocol.is_some() {
        j["protocol_overrides"] = record.overrides.clone().into();
    }
    if let Some(eq19) = shear.and_then(|s| s.eq19()) {
        j["a"] = json_num(eq19.a);
        j["a_err"] = json_num(eq19.a_err);
        j["n_profiles"] = eq19.n.into();
    }
    // The DEM's own surface velocity, as in the paper's Fig. 4f: v_t0 of the Eq. (18)
    // fits, against the slope, fitted by Eq. (16) with the bulk mu held.
    let profile_c0 = shear.and_then(|sb| fit_profile_c0(sb, fit.v_vib, fit.mu));
    if let Some(p) = &profile_c0 {
        j["c0_profiles"] = json_num(p.c);
        j["c0_profiles_err"] = json_num(p.c_err);
        j["n_points_profiles"] = p.n.into();
    }
    // mu held: the same points with mu free, the surface fits holding that mu.
    if let Some((f, why, why_s)) = record.mu_free {
        let mut m = serde_json::json!({
            "c": json_num(f.c), "c_err": json_num(f.c_err),
            "mu": json_num(f.mu), "mu_err": json_num(f.mu_err),
            "n_points": f.n_points, "valid": f.valid,
            "invalid_reason": why.as_ref().map(|e| e.to_string()),
            "c0": json_num(f.c0), "c0_err": json_num(f.c0_err),
            "n_points_surface": f.n_points_surface, "surface_valid": f.surface_valid,
            "surface_invalid_reason": why_s.as_ref().map(|e| e.to_string()),
        });
        if let Some(p) = shear
            .filter(|_| f.valid)
            .and_then(|sb| fit_profile_c0(sb, f.v_vib, f.mu))
        {
            m["c0_profiles"] = json_num(p.c);
            m["c0_profiles_err"] = json_num(p.c_err);
            m["n_points_profiles"] = p.n.into();
        }
        j["mu_free"] = m;
    }
    let text = serde_json::to_string_pretty(&j).expect("plain JSON");
    write_output(dir, "fit.json", text.as_bytes(), &mut files)?;

    // Figures.
    let mm = |r: f64| format!("r = {} mm", (r * 1e4).round() / 10.0);
    let by_position = |v: fn(&crate::analysis::NdtPoint) -> f64| -> Vec<PointSet> {
        cfg.positions
            .iter()
            .map(|&r| {
                let pts = acc
                    .points()
                    .iter()
                    .filter(|p| (p.r - r).abs() < 1e-9 && p.t >= fit.t_start - 1e-9)
                    .map(|p| (p.slope, v(p)))
                    .filter(|(_, y)| y.is_finite())
                    .collect();
                PointSet::new(mm(r), pts)
            })
            .collect()
    };
    let fixed = matches!(mu, MuMode::Fixed(_));
    let curve = |c: f64, c_err: f64, mu: f64, mu_err: Option<f64>, ok: bool| {
        ok.then_some(NdtCurve {
            c,
            c_err,
            mu,
            mu_err,
            v_vib: fit.v_vib,
        })
    };
    let bulk = by_position(|p| p.v_mean);
    let f = plots::velocity_vs_slope(
        &dir.join("velocity_mean_vs_slope"),
        &VelocitySlopeFigure {
            title: "Depth-averaged velocity (paper Fig. 3a)",
            velocity: "v̄ₜ",
            efficiency: "c",
            sets: &bulk,
            fit: curve(
                fit.c,
                fit.c_err,
                fit.mu,
                (!fixed).then_some(fit.mu_err),
                fit.valid,
            ),
        },
    )?;
    files.extend([f.png, f.svg]);
    let surf = by_position(|p| p.v_surface);
    let f = plots::velocity_vs_slope(
        &dir.join("velocity_surface_vs_slope"),
        &VelocitySlopeFigure {
            title: "Surface velocity (paper Fig. 3c)",
            velocity: "vₜ₀",
            efficiency: "c₀",
            sets: &surf,
            // mu0 is held (fixed, or the bulk fit's).
            fit: curve(fit.c0, fit.c0_err, fit.mu0, None, fit.surface_valid),
        },
    )?;
    files.extend([f.png, f.svg]);
    // h(r) at the paper's times t = 0.1 sqrt(2)^n s that the input covers, and t = 0.
    let mut profiles = Vec::new();
    for t in profile_figure_times() {
        if let Some(s) = scan_at(scans, t0, t) {
            let x0 = s.x_min as f64;
            let dx = s.x_increment as f64;
            let pts = s
                .heights
                .iter()
                .enumerate()
                .filter(|(_, h)| h.is_finite())
                .map(|(p, &h)| (x0 + p as f64 * dx, h as f64))
                .collect();
            profiles.push(PointSet::new(format!("t = {t:.2} s"), pts));
        }
    }
    let f = plots::height_profiles(
        &dir.join("height_profiles"),
        "Surface profiles (paper Fig. 1c)",
        &profiles,
    )?;
    files.extend([f.png, f.svg]);
    if let Some(sb) = shear {
        let collapsed: Vec<(f64, f64)> = sb
            .collapsed()
            .iter()
            .filter(|p| p.fitted)
            .map(|p| (p.depth, p.velocity))
            .collect();
        let f = plots::collapsed_velocity_profiles(
            &dir.join("velocity_profiles_collapsed"),
            "Scaled velocity profiles (paper Fig. 4e)",
            &[PointSet::new("upper half of each profile", collapsed)],
        )?;
        files.extend([f.png, f.svg]);
        // The velocity profiles sit at their own positions (the simulation's).
        let mut rs: Vec<f64> = sb.scaling_points().iter().map(|p| p.r).collect();
        rs.sort_by(f64::total_cmp);
        rs.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
        let per_r = |v: fn(&crate::analysis::shear_band::ScalingPoint) -> f64| -> Vec<PointSet> {
            rs.iter()
                .map(|&r| {
                    PointSet::new(
                        mm(r),
                        sb.scaling_points()
                            .iter()
                            .filter(|p| (p.r - r).abs() < 1e-9)
                            .map(|p| (p.slope, v(p)))
                            .collect(),
                    )
                })
                .collect()
        };
        let v_t0_sets = per_r(|p| p.v_t0);
        let f = plots::velocity_vs_slope(
            &dir.join("velocity_surface_profiles_vs_slope"),
            &VelocitySlopeFigure {
                title: "Surface velocity from the velocity profiles (paper Fig. 4f)",
                velocity: "vₜ₀",
                efficiency: "c₀",
                sets: &v_t0_sets,
                fit: profile_c0.and_then(|p| curve(p.c, p.c_err, fit.mu, None, true)),
            },
        )?;
        files.extend([f.png, f.svg]);
        let sets = per_r(|p| p.h_s_over_h);
        let f = plots::shear_band_thickness(
            &dir.join("shear_band_vs_slope"),
            "Shear band thickness (paper Fig. 4h)",
            &sets,
            sb.eq19().map(|e| (e.a, e.a_err)),
            Some(crate::analysis::protocol::PAPER_A),
        )?;
        files.extend([f.png, f.svg]);
    }
    // Paths relative to the output directory.
    Ok((
        files
            .into_iter()
            .map(|p| p.strip_prefix(dir).map(Path::to_path_buf).unwrap_or(p))
            .collect(),
        profile_c0.map(|p| (p.c, p.c_err, p.n)),
    ))
}
