//! `heapflow tradeoff`: the price of accuracy, measured. Sweeps the settings a user
//! trades on (the spring constant k_n, the step dt/t_col, k_t/k_n, 2D against 3D, the
//! model tier), one knob at a time from the scene's own settings, and for each setting
//! settles its pile (cached, see [`crate::io::pile_cache::prepare_cached`]), vibrates it and
//! measures the cost (wall seconds per simulated second of the vibration phase, and the
//! settling's wall time apart) and the observables users care about:
//!
//! - the angle of repose of the settled pile (`repose_angle_deg`);
//! - the smoothed height profile (Eq. 13) half-way through and at the end of the
//!   vibration, compared with the reference's by its RMS difference;
//! - the mass flux off the disk during the vibration (from the removed-grain record);
//! - with `fit`, the NDT model's c and mu fitted to the run's profiles by the same
//!   streaming estimators as `heapflow analyze`.
//!
//! Each knob's reference is its finest value (k_n = 1e6, dt = t_col/100, 3D, the DEM
//! tier; for k_t/k_n, which has no "finest", the value closest to the scene's), the
//! other knobs at the scene's values. Errors are relative, |x - x_ref| / |x_ref|,
//! except the profile's RMS difference, which is relative to the reference profile's
//! mean height. The scene's own setting is repeated with other seeds (another random
//! fill, so another pile): the seed rows' errors are the run-to-run spread, and a
//! knob's change counts as "within error" where all its errors are at most that spread.
//!
//! Settings that come out as the same scene (the scene's k_n in the k_n sweep, its dt
//! in the dt sweep, the DEM tier) are run once and reported on each of their rows.
//! Output goes to a new directory, written into a hidden sibling and renamed into place
//! (as `heapflow analyze` does): `tradeoff.csv`, `tradeoff.png`/`.svg` (error against
//! cost, log-log, one curve per knob, the Pareto front marked) and `summary.txt`.

use crate::analysis::{FlowAnalyzer, MuMode, NdtAccumulator};
use crate::dem::dim::Dim;
use crate::io::pile_cache::{CachedPile, prepare_cached};
use crate::scene::Scene;
use crate::studies::common::REPOSE_RANGE;
use crate::studies::common::pile_path;
use crate::studies::common::process_cpu_s;
use crate::studies::common::repose_angle_deg;
use crate::studies::plots;
use crate::studies::plots::PointSet;
use crate::studies::report::{record_plot, write_output};
use crate::tier::core::Output;
use crate::tier::dem::Simulation;
use crate::tier::select::{TierJob, tier_for};
use crate::tier::time_step::MAX_DT_OVER_TCOL;
use crate::units::Units;
use anyhow::{Context as _, Result, bail};
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// k_n values of the `kn` knob [m g/d].
pub const KN_VALUES: [f64; 5] = [1e3, 3e3, 1e4, 1e5, 1e6];
/// dt/t_col values of the `dt` knob [1]; 1/10 needs `integrator.allow_large_dt`,
/// which the sweep sets for it (and says so in the row's note).
pub const DT_VALUES: [f64; 4] = [0.1, 0.05, 0.02, 0.01];
/// k_t/k_n values of the `kt` knob [1]: the paper's range 2/7..2/3 and its middle.
pub const KT_VALUES: [f64; 3] = [2.0 / 7.0, 0.5, 2.0 / 3.0];
/// Default base radius of the `dim` knob [mm]: at d = 0.5 mm and the paper's fill
/// (slope 0.6, packing 0.55, diameters uniform in [d/sqrt 2, d]) the 3D cone's volume
/// holds about 1.03 (R/d)^3 ≈ 18 000 spheres (an estimate; the CSV gives the count).
pub const DIM_RADIUS_MM: f64 = 13.0;
/// Shortest vibration [s] for which `fit` is accepted: the NDT fit needs the
/// surface to have relaxed over a range of slopes.
pub const MIN_FIT_S: f64 = 2.0;

/// The model tiers: one entry per tier, with the scene keys that select it. The first
/// entry is the reference (the finest model).
#[derive(Clone, Copy, Debug)]
pub struct ModelTier {
    /// The value shown in the `tier` rows.
    pub name: &'static str,
    /// (dotted scene key, value) pairs set for this tier.
    pub keys: &'static [(&'static str, &'static str)],
}

/// The tiers that exist on this build: the DEM (the reference) and the continuum NDT
/// tier ([`crate::tier::ndt`], run by [`measure_ndt`]).
pub const TIERS: &[ModelTier] = &[
    ModelTier {
        name: "dem",
        keys: &[],
    },
    ModelTier {
        name: "ndt",
        keys: &[("model", "ndt")],
    },
];

/// Float precisions the DEM core is built for. Only f64 exists, so the `precision`
/// knob produces no rows, only a note saying so.
pub const PRECISIONS: &[&str] = &["f64"];

/// A setting the sweep trades on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Knob {
    /// contact.k_n.
    Kn,
    /// integrator.dt_over_tcol.
    Dt,
    /// contact.kt_over_kn.
    Kt,
    /// 2D against 3D at a reduced base radius.
    Dim,
    /// Float precision (only f64 exists).
    Precision,
    /// Model tier ([`TIERS`]).
    Tier,
}

impl Knob {
    /// Every knob, in output order.
    pub const ALL: [Knob; 6] = [
        Knob::Kn,
        Knob::Dt,
        Knob::Kt,
        Knob::Dim,
        Knob::Precision,
        Knob::Tier,
    ];

    /// The name used by `--knobs` and in the CSV.
    pub fn name(self) -> &'static str {
        match self {
            Knob::Kn => "kn",
            Knob::Dt => "dt",
            Knob::Kt => "kt",
            Knob::Dim => "dim",
            Knob::Precision => "precision",
            Knob::Tier => "tier",
        }
    }

    /// Parses a comma-separated list (`kn,dt,kt`); unknown or repeated names are
    /// errors that list the known ones.
    pub fn parse_list(text: &str) -> Result<Vec<Knob>> {
        let mut out = Vec::new();
        for part in text.split(',').map(str::trim) {
            let Some(k) = Knob::ALL.into_iter().find(|k| k.name() == part) else {
                bail!(
                    "--knobs: unknown knob `{part}`; known: {}",
                    Knob::ALL.map(Knob::name).join(", ")
                );
            };
            if out.contains(&k) {
                bail!("--knobs: `{part}` is given twice");
            }
            out.push(k);
        }
        Ok(out)
    }
}

/// Options of a sweep.
#[derive(Clone, Debug)]
pub struct TradeoffOptions {
    /// The knobs to sweep, in this order.
    pub knobs: Vec<Knob>,
    /// k_n values [m g/d].
    pub kn_values: Vec<f64>,
    /// dt/t_col values [1].
    pub dt_values: Vec<f64>,
    /// k_t/k_n values [1].
    pub kt_values: Vec<f64>,
    /// [s] vibration after the ramp; profiles are compared at half of it and at its end.
    pub vib_s: f64,
    /// Fit c and mu (needs `vib_s` >= [`MIN_FIT_S`]).
    pub fit: bool,
    /// Seeds the scene's own setting runs with (1: no spread measured).
    pub seeds: usize,
    /// [mm] base radius of the `dim` knob's 2D and 3D runs.
    pub dim_radius_mm: f64,
    /// Worker threads (0: one per core).
    pub threads: usize,
    /// Where settled piles are cached.
    pub cache_dir: PathBuf,
    /// Start every dt row from the pile settled at the scene's dt (only the vibration
    /// sees the step; the repose angle is then the same by construction), instead of
    /// settling each dt's pile with that dt. Much cheaper for small steps.
    pub dt_scene_pile: bool,
}

impl TradeoffOptions {
    /// The defaults for `cache_dir`: every knob's full list, 1 s of vibration, no fit,
    /// two seeds.
    pub fn new(cache_dir: PathBuf) -> TradeoffOptions {
        TradeoffOptions {
            knobs: vec![Knob::Kn, Knob::Dt, Knob::Kt, Knob::Dim, Knob::Tier],
            kn_values: KN_VALUES.to_vec(),
            dt_values: DT_VALUES.to_vec(),
            kt_values: KT_VALUES.to_vec(),
            vib_s: 1.0,
            fit: false,
            seeds: 2,
            dim_radius_mm: DIM_RADIUS_MM,
            threads: 0,
            cache_dir,
            dt_scene_pile: false,
        }
    }
}

/// What one run measured (shared by the rows whose setting is the same scene).
#[derive(Clone, Debug)]
pub struct Measured {
    /// 2 or 3.
    pub dimension: u8,
    /// Free grains at the start of the vibration.
    pub grains: usize,
    /// Free grains at the end of the vibration.
    pub grains_at_end: usize,
    /// Steps of the vibration phase (ramp + vibration).
    pub steps: u64,
    /// [1] dt / t_col.
    pub dt_over_tcol: f64,
    /// [s] the step.
    pub dt_s: f64,
    /// Wall seconds per simulated second of the vibration phase (ramp included).
    pub wall_s_per_sim_s: f64,
    /// [us] wall time per grain and step of the vibration phase.
    pub us_per_grain_step: f64,
    /// CPU seconds (all threads of the process) per simulated second of the
    /// vibration phase: the cost without the time other processes took from it; NaN
    /// where the OS does not say (`process_cpu_s`).
    pub cpu_s_per_sim_s: f64,
    /// [s] wall time of settling the pile, when known.
    pub settle_wall_s: Option<f64>,
    /// [s] simulated settling time, when known.
    pub settle_sim_s: Option<f64>,
    /// Whether the pile came from the cache.
    pub pile_cached: bool,
    /// [deg] angle of repose of the settled pile.
    pub repose_deg: f64,
    /// (r [m], h [m]) smoothed profile half-way through the vibration.
    pub profile_mid: Vec<(f64, f64)>,
    /// (r [m], h [m]) smoothed profile at the end of the vibration.
    pub profile_end: Vec<(f64, f64)>,
    /// [m/s] in units of m (the mass of a grain of diameter d) per second: mass
    /// leaving over the rim during the vibration (after the ramp).
    pub flux_mass_per_s: f64,
    /// [1/s] that mass flux over the pile's mass at the start of the vibration (what
    /// the errors compare, so that 2D and 3D compare too).
    pub flux_frac_per_s: f64,
    /// NDT c [1], NaN when not fitted.
    pub c: f64,
    /// NDT mu [1], NaN when not fitted.
    pub mu: f64,
    /// Why c and mu are missing, when asked for and not fitted.
    pub fit_note: Option<String>,
    /// Warnings the scene gave (large dt, soft springs).
    pub warnings: Vec<String>,
    /// Why the run failed (a blow-up while settling or vibrating); every measured
    /// value is then NaN.
    pub failed: Option<String>,
}

impl Measured {
    /// A run that failed with `why`: nothing measured.
    fn failed(scene: &Scene, why: String) -> Measured {
        Measured {
            dimension: scene.dimension,
            grains: 0,
            grains_at_end: 0,
            steps: 0,
            dt_over_tcol: scene.integrator.dt_over_tcol,
            dt_s: f64::NAN,
            wall_s_per_sim_s: f64::NAN,
            us_per_grain_step: f64::NAN,
            cpu_s_per_sim_s: f64::NAN,
            settle_wall_s: None,
            settle_sim_s: None,
            pile_cached: false,
            repose_deg: f64::NAN,
            profile_mid: Vec::new(),
            profile_end: Vec::new(),
            flux_mass_per_s: f64::NAN,
            flux_frac_per_s: f64::NAN,
            c: f64::NAN,
            mu: f64::NAN,
            fit_note: None,
            warnings: Vec::new(),
            failed: Some(why),
        }
    }
}

/// One row of `tradeoff.csv`.
#[derive(Clone, Debug)]
pub struct Row {
    /// Knob name ([`Knob::name`], or `seed`).
    pub knob: String,
    /// The knob's value as text (`1e4`, `0.05`, `3D`, `dem`, `2`).
    pub value: String,
    /// Whether this row is its knob's reference.
    pub reference: bool,
    /// The run.
    pub m: Measured,
    /// Relative error of the repose angle [1].
    pub repose_err: f64,
    /// [mm] RMS profile difference at half the vibration.
    pub rms_mid_mm: f64,
    /// rms_mid over the reference's mean height [1].
    pub rms_mid_rel: f64,
    /// [mm] RMS profile difference at the end.
    pub rms_end_mm: f64,
    /// rms_end over the reference's mean height [1].
    pub rms_end_rel: f64,
    /// Relative error of the flux fraction [1].
    pub flux_err: f64,
    /// Relative error of c [1] (NaN when not fitted).
    pub c_err: f64,
    /// Relative error of mu [1] (NaN when not fitted).
    pub mu_err: f64,
    /// Largest of the finite errors above [1].
    pub max_err: f64,
    /// Whether every error is at most the seed spread (None: no spread measured, or a
    /// row not comparable with it).
    pub within_spread: Option<bool>,
    /// Whether the row is on the Pareto front of (wall s per sim s, max_err) among the
    /// non-reference rows of the `kn`, `dt`, `kt` and `tier` knobs.
    pub pareto: bool,
    /// What a reader should know about the row.
    pub note: String,
}

impl Row {
    /// The row's errors as (name, value), NaN where not measured.
    pub fn errors(&self) -> [(&'static str, f64); 6] {
        [
            ("repose", self.repose_err),
            ("profile_mid", self.rms_mid_rel),
            ("profile_end", self.rms_end_rel),
            ("flux", self.flux_err),
            ("c", self.c_err),
            ("mu", self.mu_err),
        ]
    }
}

/// A sweep's result.
#[derive(Clone, Debug)]
pub struct TradeoffReport {
    /// The rows, in knob order.
    pub rows: Vec<Row>,
    /// Seed spread per observable (same order as [`Row::errors`]), when measured.
    pub spread: Option<[f64; 6]>,
    /// The printed summary (also in `summary.txt`).
    pub summary: String,
    /// Files written, inside the output directory.
    pub files: Vec<PathBuf>,
}

/// Pareto front of (cost, error) points: true where no other point is at most as
/// costly and at most as wrong, and strictly better in one. Points with a non-finite
/// coordinate are never on it.
pub fn pareto_front(points: &[(f64, f64)]) -> Vec<bool> {
    let ok = |p: &(f64, f64)| p.0.is_finite() && p.1.is_finite();
    points
        .iter()
        .map(|p| {
            ok(p)
                && !points
                    .iter()
                    .any(|q| ok(q) && q.0 <= p.0 && q.1 <= p.1 && (q.0 < p.0 || q.1 < p.1))
        })
        .collect()
}

/// RMS difference of `a` from `reference` over the bins where both have a height, and
/// the reference's mean height there [m] ([`crate::studies::common::profile_rms`]).
fn profile_rms(a: &[(f64, f64)], reference: &[(f64, f64)]) -> (f64, f64) {
    let (rms, _, mean_ref) = crate::studies::common::profile_rms(a, reference);
    (rms, mean_ref)
}

fn rel(x: f64, reference: f64) -> f64 {
    (x - reference).abs() / reference.abs()
}

/// One setting to run: its knob, value (text and number), scene, whether it is the
/// knob's reference, and a note for its row.
struct Setting {
    knob: String,
    value: String,
    scene: Scene,
    reference: bool,
    note: String,
}

fn fmt_value(x: f64) -> String {
    if x != 0.0 && (x.abs() >= 1e3 || x.abs() < 1e-3) {
        format!("{x:e}")
    } else {
        format!("{}", (x * 1e4).round() / 1e4)
    }
}

fn check_values(name: &str, values: &[f64]) -> Result<()> {
    if values.is_empty() {
        bail!("--{name}-values: no values");
    }
    for (i, v) in values.iter().enumerate() {
        if !(v.is_finite() && *v > 0.0) {
            bail!("--{name}-values: {v} is not a positive number");
        }
        if values[..i].contains(v) {
            bail!("--{name}-values: {v} is given twice");
        }
    }
    Ok(())
}

/// The scene with one key set, errors naming the knob and value.
fn with_key(scene: &Scene, key: &str, value: f64, knob: &str) -> Result<Scene> {
    let mut s = scene.clone();
    s.set_param(key, value.into())
        .map_err(|e| anyhow::anyhow!("{knob} = {value}: {e}"))?;
    Ok(s)
}

fn settings(scene: &Scene, opts: &TradeoffOptions) -> Result<(Vec<Setting>, Vec<String>)> {
    let mut out = Vec::new();
    let mut notes = Vec::new();
    let closest = |values: &[f64], x: f64| {
        values
            .iter()
            .copied()
            .min_by(|a, b| (a - x).abs().total_cmp(&(b - x).abs()))
            .expect("checked non-empty")
    };
    for &knob in &opts.knobs {
        let name = knob.name().to_string();
        match knob {
            Knob::Kn => {
                check_values("kn", &opts.kn_values)?;
                let finest = opts.kn_values.iter().copied().fold(0.0, f64::max);
                for &v in &opts.kn_values {
                    out.push(Setting {
                        knob: name.clone(),
                        value: fmt_value(v),
                        scene: with_key(scene, "contact.k_n", v, "kn")?,
                        reference: v == finest,
                        note: String::new(),
                    });
                }
            }
            Knob::Dt => {
                check_values("dt", &opts.dt_values)?;
                let finest = opts.dt_values.iter().copied().fold(f64::INFINITY, f64::min);
                for &v in &opts.dt_values {
                    let mut s = scene.clone();
                    let mut note = String::new();
                    if v > MAX_DT_OVER_TCOL && !s.integrator.allow_large_dt {
                        s.integrator.allow_large_dt = true;
                        note = "integrator.allow_large_dt set for this row".into();
                    }
                    let s = with_key(&s, "integrator.dt_over_tcol", v, "dt")?;
                    out.push(Setting {
                        knob: name.clone(),
                        value: fmt_value(v),
                        scene: s,
                        reference: v == finest,
                        note,
                    });
                }
            }
            Knob::Kt => {
                check_values("kt", &opts.kt_values)?;
                let reference = closest(&opts.kt_values, scene.contact.kt_over_kn);
                for &v in &opts.kt_values {
                    out.push(Setting {
                        knob: name.clone(),
                        value: fmt_value(v),
                        scene: with_key(scene, "contact.kt_over_kn", v, "kt")?,
                        reference: v == reference,
                        note: String::new(),
                    });
                }
            }
            Knob::Dim => {
                let r = opts.dim_radius_mm;
                if !(r.is_finite() && r > 0.0) {
                    bail!("--dim-radius-mm: {r} is not a positive radius");
                }
                for dim in [2u8, 3] {
                    let mut s = scene.clone();
                    let old = s.base.radius_mm;
                    s.base.radius_mm = r;
                    if let Some(f) = s.pile.fill_radius_mm {
                        s.pile.fill_radius_mm = Some(f * r / old);
                    }
                    s.dimension = dim;
                    let mut note = format!("base radius {r} mm (scene: {old} mm)");
                    if dim == 3 {
                        // An explicit 2D packing fraction would jam a 3D fill.
                        s.pile.packing_fraction = Some(0.55);
                        note.push_str("; 3D fill at packing fraction 0.55");
                    }
                    s.validate()
                        .map_err(|e| anyhow::anyhow!("dim = {dim}D at R = {r} mm: {e}"))?;
                    out.push(Setting {
                        knob: name.clone(),
                        value: format!("{dim}D"),
                        scene: s,
                        reference: dim == 3,
                        note,
                    });
                }
            }
            Knob::Precision => notes.push(format!(
                "precision: the DEM core is built for {} only; no rows",
                PRECISIONS.join(", ")
            )),
            Knob::Tier => {
                for (i, t) in TIERS.iter().enumerate() {
                    let mut s = scene.clone();
                    for (k, v) in t.keys {
                        s.set_param_str(k, v)
                            .map_err(|e| anyhow::anyhow!("tier {}: {e}", t.name))?;
                    }
                    out.push(Setting {
                        knob: name.clone(),
                        value: t.name.to_string(),
                        scene: s,
                        reference: i == 0,
                        note: String::new(),
                    });
                }
                if TIERS.len() == 1 {
                    notes.push(format!(
                        "tier: only `{}` exists on this build; its row is the reference",
                        TIERS[0].name
                    ));
                }
            }
        }
    }
    if opts.seeds == 0 {
        bail!("--seeds must be at least 1 (the scene's own seed)");
    }
    for k in 0..opts.seeds as u64 {
        let mut s = scene.clone();
        s.seed = scene.seed + k;
        out.push(Setting {
            knob: "seed".into(),
            value: s.seed.to_string(),
            scene: s,
            reference: k == 0,
            note: String::new(),
        });
    }
    Ok((out, notes))
}

/// Runs the sweep on `scene` (from the file `origin`) into the new directory `out`.
pub fn tradeoff(
    scene: &Scene,
    origin: &str,
    out: &Path,
    opts: &TradeoffOptions,
) -> Result<TradeoffReport> {
    crate::studies::report::ensure_new_output_dir(out)?;
    if scene.grains.is_some() {
        bail!("{origin} places explicit grains (`grains:`); tradeoff needs a pile to settle");
    }
    if !scene.base.enabled {
        bail!("{origin}: base.enabled is false; tradeoff measures a pile on a vibrated disk");
    }
    if !(opts.vib_s.is_finite() && opts.vib_s > 0.0) {
        bail!("--vib-s: {} is not a positive duration", opts.vib_s);
    }
    if opts.fit && opts.vib_s < MIN_FIT_S {
        bail!(
            "--fit needs at least {MIN_FIT_S} s of vibration for the NDT fit (got --vib-s {})",
            opts.vib_s
        );
    }
    let mut base = scene.clone();
    base.duration_s = opts.vib_s;
    // The sweep reads the profiles itself; the bag-only outputs cost time for nothing.
    base.grains_topic_rate_hz = 0.0;
    base.velocity_profile.enabled = Some(false);
    base.validate()
        .map_err(|e| anyhow::anyhow!("{origin}: {e}"))?;
    let (settings, notes) = settings(&base, opts)?;
    let pool = crate::par::pool::pool(opts.threads)?;
    let threads = pool.current_num_threads();

    // Each distinct scene runs once.
    let mut runs: HashMap<String, Measured> = HashMap::new();
    let distinct = {
        let mut seen = std::collections::HashSet::new();
        settings
            .iter()
            .filter(|s| seen.insert(s.scene.to_yaml()))
            .count()
    };
    let t_sweep = Instant::now();
    for s in &settings {
        let key = s.scene.to_yaml();
        if runs.contains_key(&key) {
            continue;
        }
        eprintln!(
            "tradeoff: run {}/{distinct}: {} = {} ({:.0} s elapsed)",
            runs.len() + 1,
            s.knob,
            s.value,
            t_sweep.elapsed().as_secs_f64()
        );
        let label = format!("{origin} with {} = {}", s.knob, s.value);
        // The pile this setting starts from: its own, or (dt rows with dt_scene_pile)
        // the one settled at the scene's step.
        let pile_scene = if s.knob == "dt" && opts.dt_scene_pile {
            let mut p = s.scene.clone();
            p.integrator = base.integrator.clone();
            p
        } else {
            s.scene.clone()
        };
        struct Job<'a>(&'a Scene, &'a Scene, &'a str, &'a TradeoffOptions);
        impl TierJob for Job<'_> {
            type Output = Result<Measured>;
            fn dem<D: Dim>(self) -> Self::Output {
                measure::<D>(self.0, self.1, self.2, self.3)
            }
            fn ndt(self) -> Self::Output {
                measure_ndt(self.0, self.2, self.3)
            }
        }
        let job = Job(&s.scene, &pile_scene, &label, opts);
        let result = pool.install(|| tier_for(&s.scene, job));
        // A setting that blows up is a result (too soft, too large a step), not the
        // end of the sweep.
        let m = match result {
            Ok(m) => {
                eprintln!(
                    "tradeoff:   {} grains, {:.2} wall s per sim s, repose {:.2} deg, flux \
                     {:.4}/s",
                    m.grains, m.wall_s_per_sim_s, m.repose_deg, m.flux_frac_per_s
                );
                m
            }
            Err(e) => {
                eprintln!("tradeoff:   failed: {e:#}");
                Measured::failed(&s.scene, format!("{e:#}"))
            }
        };
        runs.insert(key, m);
    }

    let mut rows = Vec::with_capacity(settings.len());
    for s in &settings {
        let m = runs[&s.scene.to_yaml()].clone();
        let r = settings
            .iter()
            .find(|q| q.knob == s.knob && q.reference)
            .expect("every knob has a reference");
        let mr = &runs[&r.scene.to_yaml()];
        let (rms_mid, h_mid) = profile_rms(&m.profile_mid, &mr.profile_mid);
        let (rms_end, h_end) = profile_rms(&m.profile_end, &mr.profile_end);
        let mut note = s.note.clone();
        let mut add = |t: &str| {
            if !note.is_empty() {
                note.push_str("; ");
            }
            note.push_str(t);
        };
        if s.reference {
            add("reference");
        }
        if let Some(why) = &m.failed {
            add(&format!("failed: {why}"));
        } else if mr.failed.is_some() {
            add("no errors: the reference failed");
        }
        if s.knob == "dt" && opts.dt_scene_pile {
            add("pile settled at the scene's dt");
        }
        if s.scene.model() == crate::scene::Model::Ndt && m.failed.is_none() {
            add(
                "continuum NDT: starts from the fill relaxed below mu (not the DEM's settled \
                 pile); h(r) on the DEM's Eq. (13) bins; flux = volume fraction; settle_wall_s \
                 = the relaxation; steps = implicit steps",
            );
        }
        if !m.pile_cached || m.settle_wall_s.is_some() {
        } else {
            add("pile from an older cache: settling time unknown");
        }
        if let Some(f) = &m.fit_note {
            add(f);
        }
        for w in &m.warnings {
            if w.contains("too soft") {
                add("warning: k_n too soft for the drive");
            } else if w.contains("above 0.3") || w.contains("above the paper's 0.05") {
                add("warning: dt above t_col/20");
            }
        }
        let mut row = Row {
            knob: s.knob.clone(),
            value: s.value.clone(),
            reference: s.reference,
            repose_err: rel(m.repose_deg, mr.repose_deg),
            rms_mid_mm: rms_mid * 1e3,
            rms_mid_rel: rms_mid / h_mid,
            rms_end_mm: rms_end * 1e3,
            rms_end_rel: rms_end / h_end,
            flux_err: rel(m.flux_frac_per_s, mr.flux_frac_per_s),
            c_err: rel(m.c, mr.c),
            mu_err: rel(m.mu, mr.mu),
            max_err: f64::NAN,
            within_spread: None,
            pareto: false,
            note,
            m,
        };
        row.max_err = row
            .errors()
            .iter()
            .map(|e| e.1)
            .filter(|e| e.is_finite())
            .fold(f64::NAN, f64::max);
        rows.push(row);
    }

    // The run-to-run spread: the largest seed-row error of each observable.
    let seed_rows: Vec<&Row> = rows
        .iter()
        .filter(|r| r.knob == "seed" && !r.reference)
        .collect();
    let spread = (!seed_rows.is_empty()).then(|| {
        let mut s = [f64::NAN; 6];
        for (k, v) in s.iter_mut().enumerate() {
            *v = seed_rows
                .iter()
                .map(|r| r.errors()[k].1)
                .filter(|e| e.is_finite())
                .fold(f64::NAN, f64::max);
        }
        s
    });
    if let Some(sp) = &spread {
        for r in rows.iter_mut() {
            // The dim rows run another pile size: the scene's spread does not apply.
            if r.knob == "dim" || r.knob == "seed" {
                continue;
            }
            if !r.max_err.is_finite() {
                continue;
            }
            let e = r.errors();
            r.within_spread = Some(
                e.iter()
                    .zip(sp)
                    .all(|((_, x), s)| !x.is_finite() || !s.is_finite() || x <= s),
            );
        }
    }
    // The front is over the settings of the scene's pile: not the references (zero
    // error only against themselves; the tier reference is the scene's own setting),
    // not the seed rows (no setting), not the dim rows (another pile size).
    let pts: Vec<(f64, f64)> = rows
        .iter()
        .map(|r| {
            if r.reference || r.knob == "seed" || r.knob == "dim" {
                (f64::NAN, f64::NAN)
            } else {
                (r.m.wall_s_per_sim_s, r.max_err)
            }
        })
        .collect();
    for (r, p) in rows.iter_mut().zip(pareto_front(&pts)) {
        r.pareto = p;
    }

    let summary = summary_text(origin, opts, threads, &rows, spread.as_ref(), &notes);
    let files = crate::studies::report::write_dir_atomically(out, |tmp| {
        write_outputs(tmp, &rows, &summary, opts.vib_s, threads)
    })?;
    Ok(TradeoffReport {
        rows,
        spread,
        summary,
        files: files.into_iter().map(|f| out.join(f)).collect(),
    })
}

/// c and mu fitted (signed flux, mu free) to the flow estimates of a run whose ramp
/// lasts `ramp` [s]; NaN and the reason when the fit is not valid.
fn fit_c_mu(
    scene: &Scene,
    estimates: &[crate::io::msgs::FlowEstimate],
    ramp: f64,
) -> (f64, f64, Option<String>) {
    let mut acc = NdtAccumulator::new().with_time_window(0.0, f64::INFINITY);
    for e in estimates {
        acc.add(e, e.header.stamp.as_secs_f64() - ramp);
    }
    let v_vib = crate::units::v_vib_m_s(scene);
    let (fit, why, _) = acc.fit_explained(v_vib, MuMode::Free);
    if fit.valid {
        (fit.c, fit.mu, None)
    } else {
        (
            f64::NAN,
            f64::NAN,
            Some(format!(
                "c, mu not fitted: {}",
                why.map_or("no reason given".to_string(), |e| e.to_string())
            )),
        )
    }
}

/// Runs a `model: ndt` scene through [`crate::tier::ndt::ContinuumSim`] and fills the
/// row fields as `measure` does for the DEM: the repose angle of the relaxed initial
/// profile, the profiles (the NDT's h(r) on the DEM's Eq. (13) bins,
/// [`crate::studies::common::ndt_smoothed_profile`]) at the first output stamps at or after half
/// and all of the vibration (as the DEM's), the flux as the volume fraction of the pile at the start
/// of the ramp leaving per second after the ramp (no porosity: no mass flux;
/// `flux_mass_per_s` is NaN), the cost, and c, mu fitted to its own profiles with
/// `fit`. The relaxation's wall time is the row's settling time; `steps` are implicit
/// steps and `dt_s` their mean.
pub fn measure_ndt(scene: &Scene, label: &str, opts: &TradeoffOptions) -> Result<Measured> {
    let ramp = scene.vibration.ramp_s;
    let (t_mid, t_end) = (ramp + 0.5 * opts.vib_s, ramp + opts.vib_s);
    let mut analyzer = if opts.fit {
        Some(
            FlowAnalyzer::new(crate::analysis::scene_defaults::scene_flow_config(scene))
                .map_err(|e| anyhow::anyhow!("analysis settings: {e}"))?,
        )
    } else {
        None
    };
    let mut estimates = Vec::new();
    let track = crate::studies::common::ndt_track(
        scene,
        label,
        None,
        &[0.0, ramp, t_mid, t_end],
        &mut |scan| {
            if let Some(a) = analyzer.as_mut() {
                estimates.extend(a.push(scan).map_err(|e| anyhow::anyhow!("{e}"))?);
            }
            Ok(())
        },
    )?;
    let (mut c, mut mu, mut fit_note) = (f64::NAN, f64::NAN, None);
    if let Some(mut a) = analyzer {
        estimates.extend(a.finish());
        (c, mu, fit_note) = fit_c_mu(scene, &estimates, ramp);
    }
    let at = |t: f64| {
        track
            .t_s
            .iter()
            .position(|&s| s >= t - 1e-6)
            .unwrap_or(track.t_s.len() - 1)
    };
    let (k_mid, k_end) = (at(t_mid), at(t_end));
    let left = |t: f64| track.left_at(t).unwrap_or(f64::NAN);
    let flux_frac_per_s = (left(t_end) - left(ramp)) / opts.vib_s;
    Ok(Measured {
        dimension: scene.dimension,
        grains: 0,
        grains_at_end: 0,
        steps: track.steps,
        dt_over_tcol: f64::NAN,
        dt_s: track.sim_s / track.steps.max(1) as f64,
        wall_s_per_sim_s: track.wall_s / track.sim_s,
        us_per_grain_step: f64::NAN,
        cpu_s_per_sim_s: track.cpu_s / track.sim_s,
        settle_wall_s: track.prepare_wall_s,
        settle_sim_s: None,
        pile_cached: false,
        repose_deg: track.repose_deg,
        profile_mid: track.profiles[k_mid].clone(),
        profile_end: track.profiles[k_end].clone(),
        flux_mass_per_s: f64::NAN,
        flux_frac_per_s,
        c,
        mu,
        fit_note,
        warnings: track.notes.clone(),
        failed: None,
    })
}

/// Settles (or loads) the scene's pile and runs its vibration, measuring.
/// `pile_scene`: the scene whose settled pile the run starts from (`scene` itself, or
/// it at another step), as far as the pile is concerned the same.
fn measure<D: Dim>(
    scene: &Scene,
    pile_scene: &Scene,
    label: &str,
    opts: &TradeoffOptions,
) -> Result<Measured> {
    let pile = pile_path(pile_scene, &opts.cache_dir);
    let (sim, cache): (Simulation<D>, CachedPile) = prepare_cached(pile_scene, label, &pile)?;
    let mut sim = if pile_scene == scene {
        sim
    } else {
        drop(sim);
        Simulation::<D>::prepare(
            scene,
            crate::tier::core::Start::Load(&pile),
            &mut crate::tier::core::Quiet,
        )
        .with_context(|| format!("{label}: loading {}", pile.display()))?
    };
    let units: Units = sim.units;
    let fill_r = scene.fill_radius_mm() * 1e-3;
    let settled = sim.smoothed_profile();
    let repose_deg = repose_angle_deg(&settled, REPOSE_RANGE.0 * fill_r, REPOSE_RANGE.1 * fill_r)
        .with_context(|| format!("{label}: the settled pile has no flank to fit"))?;

    let g = &sim.world.grains;
    let mass: HashMap<u32, f64> = (g.n_static..g.len())
        .map(|i| (g.id[i], g.mass[i]))
        .collect();
    let pile_mass: f64 = mass.values().sum();
    let grains = g.n_free();
    let removed0 = sim.world.removed.len();

    let mut analyzer = if opts.fit {
        Some(
            FlowAnalyzer::new(crate::analysis::scene_defaults::scene_flow_config(scene))
                .map_err(|e| anyhow::anyhow!("analysis settings: {e}"))?,
        )
    } else {
        None
    };
    let mut estimates = Vec::new();
    let ramp = scene.vibration.ramp_s;
    let (t_mid, t_end) = (ramp + 0.5 * opts.vib_s, ramp + opts.vib_s);
    let half_step = 0.5 * sim.world.dt * units.time_s;
    let (mut profile_mid, mut profile_end) = (None, None);
    let mut wall = 0.0;
    let mut cpu = 0.0;
    let mut particle_steps = 0u64;
    let mut first = true;
    loop {
        let (n, s0) = (sim.world.grains.n_free() as u64, sim.world.steps);
        let (t0, c0) = (Instant::now(), process_cpu_s());
        let outs = sim.advance()?;
        wall += t0.elapsed().as_secs_f64();
        cpu += process_cpu_s() - c0;
        if first {
            first = false;
        } else {
            particle_steps += n * (sim.world.steps - s0);
        }
        if outs.is_empty() {
            break;
        }
        let t = sim.bag_time_s();
        if profile_mid.is_none() && t >= t_mid - half_step {
            profile_mid = Some(sim.smoothed_profile());
        }
        if profile_end.is_none() && t >= t_end - half_step {
            profile_end = Some(sim.smoothed_profile());
        }
        if let Some(a) = analyzer.as_mut() {
            for o in &outs {
                if let Output::Profile(scan) = o {
                    estimates.extend(a.push(scan).map_err(|e| anyhow::anyhow!("{e}"))?);
                }
            }
        }
        if sim.finished() {
            break;
        }
    }
    // The drive's start resets the step count: these are the vibration's own steps.
    let steps = sim.run_steps();
    let dt_s = sim.world.dt * units.time_s;
    let sim_s = steps as f64 * dt_s;
    let profile_end = profile_end.unwrap_or_else(|| sim.smoothed_profile());
    let profile_mid = profile_mid.unwrap_or_else(|| profile_end.clone());

    // Mass over the rim after the ramp (world time of the drive's start + ramp).
    let t_full = sim.world.drive.start.unwrap_or(0.0) + ramp / units.time_s;
    let lost: f64 = sim.world.removed[removed0..]
        .iter()
        .filter(|(_, t)| *t >= t_full)
        .map(|(id, _)| mass.get(id).copied().unwrap_or(0.0))
        .sum();
    let flux_mass_per_s = lost / opts.vib_s;

    let (mut c, mut mu, mut fit_note) = (f64::NAN, f64::NAN, None);
    if let Some(mut a) = analyzer {
        estimates.extend(a.finish());
        (c, mu, fit_note) = fit_c_mu(scene, &estimates, ramp);
    }
    Ok(Measured {
        dimension: scene.dimension,
        grains,
        grains_at_end: sim.world.grains.n_free(),
        steps,
        dt_over_tcol: scene.integrator.dt_over_tcol,
        dt_s,
        wall_s_per_sim_s: wall / sim_s,
        us_per_grain_step: wall / particle_steps.max(1) as f64 * 1e6,
        cpu_s_per_sim_s: cpu / sim_s,
        settle_wall_s: cache.settle_wall_s,
        settle_sim_s: cache.settle_sim_s,
        pile_cached: cache.cached,
        repose_deg,
        profile_mid,
        profile_end,
        flux_mass_per_s,
        flux_frac_per_s: flux_mass_per_s / pile_mass,
        c,
        mu,
        fit_note,
        warnings: sim.warnings.clone(),
        failed: None,
    })
}

/// The CSV's columns, in order.
pub const CSV_COLUMNS: [&str; 35] = [
    "knob",
    "value",
    "reference",
    "dimension",
    "grains",
    "grains_at_end",
    "steps",
    "dt_over_tcol",
    "dt_s",
    "wall_s_per_sim_s",
    "us_per_grain_step",
    "cpu_s_per_sim_s",
    "settle_wall_s",
    "settle_sim_s",
    "repose_deg",
    "repose_err",
    "t_mid_s",
    "rms_mid_mm",
    "rms_mid_rel",
    "t_end_s",
    "rms_end_mm",
    "rms_end_rel",
    "flux_mass_per_s",
    "flux_frac_per_s",
    "flux_err",
    "c",
    "c_err",
    "mu",
    "mu_err",
    "max_err",
    "within_seed_spread",
    "pareto",
    "pile_cached",
    "threads",
    "note",
];

fn num(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.6e}")
    } else {
        String::new()
    }
}

fn opt(x: Option<f64>) -> String {
    x.map_or(String::new(), num)
}

fn csv(rows: &[Row], vib_s: f64, threads: usize) -> String {
    let mut s = CSV_COLUMNS.join(",");
    s.push('\n');
    for r in rows {
        let m = &r.m;
        let f: Vec<String> = vec![
            r.knob.clone(),
            r.value.clone(),
            r.reference.to_string(),
            m.dimension.to_string(),
            m.grains.to_string(),
            m.grains_at_end.to_string(),
            m.steps.to_string(),
            num(m.dt_over_tcol),
            num(m.dt_s),
            num(m.wall_s_per_sim_s),
            num(m.us_per_grain_step),
            num(m.cpu_s_per_sim_s),
            opt(m.settle_wall_s),
            opt(m.settle_sim_s),
            num(m.repose_deg),
            num(r.repose_err),
            num(0.5 * vib_s),
            num(r.rms_mid_mm),
            num(r.rms_mid_rel),
            num(vib_s),
            num(r.rms_end_mm),
            num(r.rms_end_rel),
            num(m.flux_mass_per_s),
            num(m.flux_frac_per_s),
            num(r.flux_err),
            num(m.c),
            num(r.c_err),
            num(m.mu),
            num(r.mu_err),
            num(r.max_err),
            r.within_spread.map_or(String::new(), |b| b.to_string()),
            r.pareto.to_string(),
            m.pile_cached.to_string(),
            threads.to_string(),
            // Notes are free text: quoted, inner quotes doubled.
            format!("\"{}\"", r.note.replace('"', "\"\"")),
        ];
        s.push_str(&f.join(","));
        s.push('\n');
    }
    s
}

fn pct(x: f64) -> String {
    if x.is_finite() {
        format!("{:.2} %", 100.0 * x)
    } else {
        "–".into()
    }
}

fn summary_text(
    origin: &str,
    opts: &TradeoffOptions,
    threads: usize,
    rows: &[Row],
    spread: Option<&[f64; 6]>,
    notes: &[String],
) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "heapflow tradeoff {origin}: {} rows, {} s of vibration after the ramp, {threads} \
         thread(s); profiles compared at {} s and {} s",
        rows.len(),
        opts.vib_s,
        0.5 * opts.vib_s,
        opts.vib_s
    );
    let _ = writeln!(
        s,
        "{:<6} {:>8} {:>4} {:>7} {:>10} {:>9} {:>9} {:>8} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}  note",
        "knob",
        "value",
        "dim",
        "grains",
        "wall/sim",
        "cpu/sim",
        "settle_s",
        "repose",
        "repose_e",
        "prof_mid",
        "prof_end",
        "flux_e",
        "c_e",
        "mu_e"
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{:<6} {:>8} {:>4} {:>7} {:>10.2} {:>9.2} {:>9} {:>8.2} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}  {}{}",
            r.knob,
            r.value,
            r.m.dimension,
            r.m.grains,
            r.m.wall_s_per_sim_s,
            r.m.cpu_s_per_sim_s,
            r.m.settle_wall_s.map_or("?".into(), |x| format!("{x:.0}")),
            r.m.repose_deg,
            pct(r.repose_err),
            pct(r.rms_mid_rel),
            pct(r.rms_end_rel),
            pct(r.flux_err),
            pct(r.c_err),
            pct(r.mu_err),
            match r.within_spread {
                Some(true) => "within seed spread; ",
                Some(false) => "beyond seed spread; ",
                None => "",
            },
            r.note
        );
    }
    match spread {
        Some(sp) => {
            let _ = writeln!(
                s,
                "seed spread (largest seed-row error): repose {}, profile mid {}, profile end \
                 {}, flux {}, c {}, mu {}",
                pct(sp[0]),
                pct(sp[1]),
                pct(sp[2]),
                pct(sp[3]),
                pct(sp[4]),
                pct(sp[5])
            );
        }
        None => {
            let _ = writeln!(s, "seed spread: not measured (--seeds 1)");
        }
    }
    // The noise floor: errors below the seed rows' own cannot be resolved.
    let floor = rows
        .iter()
        .filter(|r| r.knob == "seed" && !r.reference)
        .map(|r| r.max_err)
        .filter(|e| e.is_finite())
        .fold(f64::NAN, f64::max);
    if floor.is_finite() {
        let _ = writeln!(
            s,
            "run-to-run noise floor (largest error of a seed row): {}; smaller errors cannot \
             be told from another seed",
            pct(floor)
        );
    }
    let mut knobs: Vec<&str> = Vec::new();
    for r in rows {
        if r.knob != "seed" && !knobs.contains(&r.knob.as_str()) {
            knobs.push(&r.knob);
        }
    }
    for k in knobs {
        let mut line = format!("{k}: cheapest value within");
        for tol in [0.01, 0.05, 0.2] {
            // Errors are against this knob's reference: compare within the knob only.
            let best = rows
                .iter()
                .filter(|r| r.knob == k && r.max_err.is_finite() && r.max_err <= tol)
                .min_by(|a, b| a.m.wall_s_per_sim_s.total_cmp(&b.m.wall_s_per_sim_s));
            let _ = match best {
                Some(r) => write!(
                    line,
                    " {:.0} %: {} ({:.1} wall s/sim s, error {});",
                    tol * 100.0,
                    r.value,
                    r.m.wall_s_per_sim_s,
                    pct(r.max_err)
                ),
                None => write!(line, " {:.0} %: none;", tol * 100.0),
            };
        }
        let _ = writeln!(s, "{}", line.trim_end_matches(';'));
    }
    for n in notes {
        let _ = writeln!(s, "{n}");
    }
    s
}

fn write_outputs(
    dir: &Path,
    rows: &[Row],
    summary: &str,
    vib_s: f64,
    threads: usize,
) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let csv = csv(rows, vib_s, threads);
    write_output(dir, "tradeoff.csv", csv.as_bytes(), &mut files)?;
    let (sets, front) = curves(rows);
    let f = plots::error_vs_cost(
        &dir.join("tradeoff"),
        "Largest relative error against cost",
        &sets,
        &front,
    )?;
    record_plot(dir, f, &mut files);
    write_output(dir, "summary.txt", summary.as_bytes(), &mut files)?;
    Ok(files)
}

/// The error-against-cost curves of the rows: one per knob (seed rows as points),
/// points with zero error (the references) left out, as log axes cannot show them.
fn curves(rows: &[Row]) -> (Vec<PointSet>, Vec<(f64, f64)>) {
    let mut sets: Vec<PointSet> = Vec::new();
    for r in rows {
        if !(r.max_err.is_finite() && r.max_err > 0.0) {
            continue;
        }
        let label = r.knob.clone();
        let p = (r.m.wall_s_per_sim_s, r.max_err);
        match sets.iter_mut().find(|s| s.label == label) {
            Some(s) => s.points.push(p),
            None => sets.push(PointSet::new(label, vec![p])),
        }
    }
    for s in sets.iter_mut() {
        s.points.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    let mut front: Vec<(f64, f64)> = rows
        .iter()
        .filter(|r| r.pareto && r.max_err > 0.0)
        .map(|r| (r.m.wall_s_per_sim_s, r.max_err))
        .collect();
    front.sort_by(|a, b| a.0.total_cmp(&b.0));
    (sets, front)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repose_of_a_synthetic_cone() {
        // h = 20 mm - tan(25 deg) r on 0.5 mm bins out to 40 mm, a rounded top and a
        // foot that drops to 0, both outside the fit range, which must not bias it.
        let tan = 25f64.to_radians().tan();
        let profile: Vec<(f64, f64)> = (0..80)
            .map(|k| {
                let r = (k as f64 + 0.5) * 0.5e-3;
                let h = if r < 4e-3 {
                    0.02 - tan * 4e-3 + 0.3 * (4e-3 - r) // flatter top
                } else if r > 34e-3 {
                    0.0
                } else {
                    0.02 - tan * r
                };
                (r, h)
            })
            .collect();
        let a = repose_angle_deg(&profile, 8e-3, 32e-3).unwrap();
        assert!((a - 25.0).abs() < 1e-9, "{a}");
        // Noise of +-0.1 mm alternating: the least-squares slope barely moves.
        let noisy: Vec<(f64, f64)> = profile
            .iter()
            .enumerate()
            .map(|(k, &(r, h))| (r, h + if k % 2 == 0 { 1e-4 } else { -1e-4 }))
            .collect();
        let b = repose_angle_deg(&noisy, 8e-3, 32e-3).unwrap();
        assert!((b - 25.0).abs() < 0.2, "{b}");
        // A rising flank gives the same angle.
        let rising: Vec<(f64, f64)> = (0..40)
            .map(|k| {
                let r = k as f64 * 1e-3;
                (r, 1e-3 + 0.5 * r)
            })
            .collect();
        let c = repose_angle_deg(&rising, 5e-3, 30e-3).unwrap();
        assert!((c - 0.5f64.atan().to_degrees()).abs() < 1e-9, "{c}");
        // Too few points with h > 0: no angle.
        assert_eq!(repose_angle_deg(&profile, 34.5e-3, 40e-3), None);
    }

    #[test]
    fn pareto_front_keeps_the_non_dominated() {
        let pts = [
            (1.0, 0.5),      // cheapest: on it
            (2.0, 0.2),      // on it
            (3.0, 0.3),      // dominated by (2, 0.2)
            (2.0, 0.25),     // dominated: as costly as (2, 0.2), worse
            (10.0, 0.0),     // the reference: on it
            (20.0, 0.0),     // as exact, dearer: dominated
            (0.5, f64::NAN), // no error measured: never on it
            (5.0, 0.2),      // ties (2, 0.2) on error, dearer: dominated
        ];
        assert_eq!(
            pareto_front(&pts),
            [true, true, false, false, true, false, false, false]
        );
        // Two equal points do not dominate each other.
        assert_eq!(pareto_front(&[(1.0, 1.0), (1.0, 1.0)]), [true, true]);
        assert!(pareto_front(&[]).is_empty());
    }

    #[test]
    fn profile_rms_and_relative_errors() {
        let a = [(0.5e-3, 2e-3), (1.5e-3, 1e-3), (2.5e-3, f64::NAN)];
        let b = [(0.5e-3, 1e-3), (1.5e-3, 1e-3), (2.5e-3, 5e-3)];
        let (rms, h) = profile_rms(&a, &b);
        assert!((rms - (0.5e-6f64).sqrt() * 1e-0).abs() < 1e-12, "{rms}");
        assert!((h - 1e-3).abs() < 1e-15);
        assert_eq!(profile_rms(&b, &b).0, 0.0);
        // Different bins (another disk size): not comparable.
        assert!(profile_rms(&a[..2], &b).0.is_nan());
        assert_eq!(rel(1.1, 1.0), 0.10000000000000009);
        assert!(rel(f64::NAN, 1.0).is_nan());
    }

    #[test]
    fn knob_lists_parse_and_refuse() {
        assert_eq!(
            Knob::parse_list("kn, dt,tier").unwrap(),
            [Knob::Kn, Knob::Dt, Knob::Tier]
        );
        let e = Knob::parse_list("kn,speed").unwrap_err().to_string();
        assert!(
            e.contains("unknown knob `speed`") && e.contains("precision"),
            "{e}"
        );
        assert!(Knob::parse_list("dt,dt").is_err());
        assert!(check_values("kn", &[]).is_err());
        assert!(check_values("kn", &[1e4, 0.0]).is_err());
        assert!(check_values("kn", &[1e4, 1e4]).is_err());
        check_values("kn", &KN_VALUES).unwrap();
    }

    #[test]
    fn settings_mark_one_reference_per_knob() {
        let mut opts = TradeoffOptions::new(PathBuf::from("unused"));
        opts.knobs = Knob::ALL.to_vec();
        let (set, notes) = settings(&Scene::default(), &opts).unwrap();
        for knob in ["kn", "dt", "kt", "dim", "tier", "seed"] {
            let refs: Vec<&str> = set
                .iter()
                .filter(|s| s.knob == knob && s.reference)
                .map(|s| s.value.as_str())
                .collect();
            let want = match knob {
                "kn" => "1e6",
                "dt" => "0.01",
                "kt" => "0.2857",
                "dim" => "3D",
                "tier" => "dem",
                _ => "1",
            };
            assert_eq!(refs, [want], "{knob}");
        }
        assert!(!set.iter().any(|s| s.knob == "precision"));
        assert!(notes.iter().any(|n| n.starts_with("precision")));
        let big_dt = set
            .iter()
            .find(|s| s.knob == "dt" && s.value == "0.1")
            .unwrap();
        assert!(big_dt.scene.integrator.allow_large_dt);
        let d3 = set.iter().find(|s| s.value == "3D").unwrap();
        assert_eq!(d3.scene.dimension, 3);
        assert_eq!(d3.scene.base.radius_mm, DIM_RADIUS_MM);
    }
}
