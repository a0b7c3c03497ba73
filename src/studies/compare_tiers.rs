//! The model tiers side by side: runs one scene as the DEM (`model: dem`) and as the
//! continuum NDT tier (`model: ndt`, [`crate::continuum`]) over the same ramp and
//! vibration, and compares what a user reads off either, at the same bag times:
//!
//! - the surface h(r): for the DEM the smoothed profile of Eq. (13)
//!   ([`crate::sim::Simulation::smoothed_profile`], 1 d bins, 5-bin average), for the
//!   NDT its h(r) sampled at the same bin centres and put through the same 5-bin
//!   average ([`ndt_smoothed_profile`]); their RMS difference over the bins;
//! - the fraction of the pile at bag time 0 (the start of the ramp) that has left over
//!   the rim: a mass fraction for the DEM (grain masses from `world.removed`), a volume
//!   fraction for the NDT (its exact outflow record); the continuum has no porosity, so
//!   only fractions compare;
//! - the cost, wall (and CPU) seconds per simulated second, ramp included.
//!
//! Each tier starts from its own initial state: the DEM from its settled pile (cached,
//! as `heapflow tradeoff` caches it, [`crate::tradeoff::pile_path`]), the NDT from the
//! same fill relaxed below mu (docs/continuum.md). The two initial shapes differ; the
//! RMS at bag time 0 says by how much.
//!
//! `heapflow compare-tiers SCENE --vib-s 2 --out DIR` writes `compare.csv` (one row per
//! sample), `profiles.csv` (every sampled profile of both tiers), `profiles.png`/`.svg`
//! and `summary.txt` into a new directory.

use crate::analyze::{record_plot, write_output};
use crate::bench::{CachedPile, prepare_cached};
use crate::continuum::ContinuumSim;
use crate::dem::dim::{Dim, Dim2, Dim3};
use crate::msgs::ProfileScan;
use crate::plots::{self, PointSet};
use crate::scene::{Model, Scene};
use crate::sim::{Output, Simulation};
use crate::tradeoff::{REPOSE_RANGE, process_cpu_s, repose_angle_deg};
use anyhow::{Context as _, Result, bail};
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What one tier did over a run, sampled at the output stamps asked for.
#[derive(Clone, Debug)]
pub struct TierTrack {
    /// `dem` or `ndt`.
    pub tier: &'static str,
    /// [s] bag times of the samples (0 = start of the ramp).
    pub t_s: Vec<f64>,
    /// (r [m], h [m]) smoothed surface at each sample, on 1 d bins over [0, R).
    pub profiles: Vec<Vec<(f64, f64)>>,
    /// [1] fraction of the pile at bag time 0 that has left the disk by each sample:
    /// mass fraction (DEM), volume fraction (NDT).
    pub left_frac: Vec<f64>,
    /// The pile at bag time 0: for the DEM its mass in units of m (the mass of a grain
    /// of diameter d), for the NDT its volume in [`crate::continuum::solver::NdtPile::volume`]
    /// units ([m^2] planar, [m^3 per radian] axisymmetric).
    pub initial_amount: f64,
    /// The unit of `initial_amount`, in words.
    pub amount_unit: &'static str,
    /// [s] wall time of the run (ramp + vibration), sampling excluded.
    pub wall_s: f64,
    /// [s] CPU time of the process over the run (all threads); NaN where unknown.
    pub cpu_s: f64,
    /// [s] simulated time of the run (ramp + vibration).
    pub sim_s: f64,
    /// [s] wall time of preparing the initial state: settling the DEM pile (when
    /// known; None for a pile cached without a note), relaxing the NDT fill.
    pub prepare_wall_s: Option<f64>,
    /// Whether the DEM pile came from the cache (false for the NDT).
    pub pile_cached: bool,
    /// Time steps of the run (DEM steps; NDT implicit steps).
    pub steps: u64,
    /// Free grains at bag time 0 and at the end (0 for the NDT).
    pub grains: (usize, usize),
    /// [deg] angle of repose of the initial (bag time 0) profile, fitted over
    /// [`REPOSE_RANGE`] of the fill radius.
    pub repose_deg: f64,
    /// The tier's notes and warnings.
    pub notes: Vec<String>,
}

impl TierTrack {
    /// [1] the fraction left by bag time `t` [s]: that of the last sample at or before
    /// it (None before the first sample).
    pub fn left_at(&self, t: f64) -> Option<f64> {
        let k = self.t_s.partition_point(|&s| s <= t + 1e-9);
        (k > 0).then(|| self.left_frac[k - 1])
    }

    /// The sample nearest to bag time `t` [s].
    pub fn nearest(&self, t: f64) -> Option<usize> {
        (0..self.t_s.len())
            .min_by(|&a, &b| (self.t_s[a] - t).abs().total_cmp(&(self.t_s[b] - t).abs()))
    }
}

/// The DEM's Eq. (13) surface for an NDT pile: h at the centres of the DEM's 1 d bins
/// over [0, R), then the same 5-bin moving average ([`crate::profiler::smoothed_profile`]).
/// (r [m], h [m]), the bins of [`Simulation::smoothed_profile`].
pub fn ndt_smoothed_profile(sim: &ContinuumSim) -> Vec<(f64, f64)> {
    let d = sim.scene.grain.diameter_mm * 1e-3;
    let r_max = sim.scene.base.radius_mm / sim.scene.grain.diameter_mm;
    let n = r_max.ceil().max(0.0) as usize;
    let tops = (0..n).map(|k| {
        let r = k as f64 + 0.5;
        (r, sim.pile.height_at((r * d).min(sim.pile.radius)) / d)
    });
    crate::profiler::smoothed_profile(tops, r_max)
        .into_iter()
        .enumerate()
        .map(|(k, h)| ((k as f64 + 0.5) * d, h * d))
        .collect()
}

/// Sorted, deduplicated sample times; the next one due at bag time `t`, within half
/// an output period.
struct Sampler {
    times: Vec<f64>,
    next: usize,
}

impl Sampler {
    fn new(times: &[f64]) -> Result<Sampler> {
        let mut t: Vec<f64> = times.to_vec();
        if let Some(bad) = t.iter().find(|x| !(x.is_finite() && **x >= 0.0)) {
            bail!("sample time {bad} s is not a bag time >= 0");
        }
        t.sort_by(f64::total_cmp);
        t.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
        Ok(Sampler { times: t, next: 0 })
    }

    /// Whether a sample is due at bag time `t` [s] (consumes every time up to it).
    fn due(&mut self, t: f64, tol: f64) -> bool {
        let mut due = false;
        while self.next < self.times.len() && self.times[self.next] <= t + tol {
            self.next += 1;
            due = true;
        }
        due
    }
}

/// The DEM side: settles (or loads from `cache_dir`) the scene's pile and runs its ramp
/// and vibration, sampling the smoothed profile and the mass fraction that has left at
/// the first output (/profile, /vibration, /clock) at or after each of `times` [s, bag time] (and at the end).
/// `on_scan` sees every /profile scan.
pub fn dem_track<D: Dim>(
    scene: &Scene,
    label: &str,
    cache_dir: &Path,
    times: &[f64],
    on_scan: &mut dyn FnMut(&ProfileScan) -> Result<()>,
) -> Result<TierTrack> {
    if scene.model() != Model::Dem {
        bail!("{label}: dem_track runs model: dem, got {}", scene.model);
    }
    let pile = crate::tradeoff::pile_path(scene, cache_dir);
    let (mut sim, cache): (Simulation<D>, CachedPile) = prepare_cached(scene, label, &pile)?;
    let units = sim.units;
    let g = &sim.world.grains;
    let mass: HashMap<u32, f64> = (g.n_static..g.len())
        .map(|i| (g.id[i], g.mass[i]))
        .collect();
    let pile_mass: f64 = mass.values().sum();
    let grains = g.n_free();
    let removed0 = sim.world.removed.len();
    let mut sampler = Sampler::new(times)?;
    let half_step = 0.5 * sim.world.dt * units.time_s;
    let mut track = TierTrack {
        tier: "dem",
        t_s: Vec::new(),
        profiles: Vec::new(),
        left_frac: Vec::new(),
        initial_amount: pile_mass,
        amount_unit: "grain masses m (m: the mass of a grain of diameter d)",
        wall_s: 0.0,
        cpu_s: 0.0,
        sim_s: 0.0,
        prepare_wall_s: cache.settle_wall_s,
        pile_cached: cache.cached,
        steps: 0,
        grains: (grains, 0),
        repose_deg: f64::NAN,
        notes: Vec::new(),
    };
    let (mut lost, mut counted) = (0.0, removed0);
    loop {
        let (t0, c0) = (Instant::now(), process_cpu_s());
        let outs = sim.advance()?;
        track.wall_s += t0.elapsed().as_secs_f64();
        track.cpu_s += process_cpu_s() - c0;
        if outs.is_empty() {
            break;
        }
        for o in &outs {
            if let Output::Profile(scan) = o {
                on_scan(scan)?;
            }
        }
        let t = sim.bag_time_s();
        if sampler.due(t, half_step) || sim.finished() {
            for (id, _) in &sim.world.removed[counted..] {
                lost += mass.get(id).copied().unwrap_or(0.0);
            }
            counted = sim.world.removed.len();
            if track.t_s.last().is_none_or(|&last| t > last + half_step) {
                track.t_s.push(t);
                track.profiles.push(sim.smoothed_profile());
                track.left_frac.push(lost / pile_mass);
            }
        }
        if sim.finished() {
            break;
        }
    }
    track.steps = sim.run_steps();
    track.sim_s = track.steps as f64 * sim.world.dt * units.time_s;
    track.grains.1 = sim.world.grains.n_free();
    track.notes.extend(sim.warnings.iter().cloned());
    finish_repose(&mut track, scene, label)?;
    Ok(track)
}

/// The NDT side: prepares the scene's continuum pile (relaxing the fill, or with
/// `start` the surface (r [m], h [m]) given, e.g. the DEM's settled profile,
/// [`ContinuumSim::prepare_from_surface`]) and runs its ramp and vibration, sampling as
/// [`dem_track`] does (volume fraction left).
pub fn ndt_track(
    scene: &Scene,
    label: &str,
    start: Option<&[(f64, f64)]>,
    times: &[f64],
    on_scan: &mut dyn FnMut(&ProfileScan) -> Result<()>,
) -> Result<TierTrack> {
    if scene.model() != Model::Ndt {
        bail!("{label}: ndt_track runs model: ndt, got {}", scene.model);
    }
    let t_prep = Instant::now();
    let mut sim = match start {
        Some(surface) => ContinuumSim::prepare_from_surface(scene, surface),
        None => ContinuumSim::prepare(scene),
    }
    .with_context(|| label.to_string())?;
    let prepare_wall_s = t_prep.elapsed().as_secs_f64();
    let (v0, out0) = (sim.pile.volume(), sim.pile.outflow);
    let mut sampler = Sampler::new(times)?;
    let mut track = TierTrack {
        tier: "ndt",
        t_s: Vec::new(),
        profiles: Vec::new(),
        left_frac: Vec::new(),
        initial_amount: v0,
        amount_unit: if scene.dimension == 2 {
            "m^2 (volume per unit width)"
        } else {
            "m^3 per radian"
        },
        wall_s: 0.0,
        cpu_s: 0.0,
        sim_s: 0.0,
        prepare_wall_s: Some(prepare_wall_s),
        pile_cached: false,
        steps: 0,
        grains: (0, 0),
        repose_deg: f64::NAN,
        notes: sim.notes.clone(),
    };
    track.notes.extend(sim.warnings.iter().cloned());
    let steps0 = sim.pile.steps;
    loop {
        let (t0, c0) = (Instant::now(), process_cpu_s());
        let outs = sim.advance().with_context(|| label.to_string())?;
        track.wall_s += t0.elapsed().as_secs_f64();
        track.cpu_s += process_cpu_s() - c0;
        if outs.is_empty() {
            break;
        }
        for o in &outs {
            if let Output::Profile(scan) = o {
                on_scan(scan)?;
            }
        }
        let t = sim.bag_time_s();
        // Output stamps are integer nanoseconds: 1 ns absorbs the rounding of `times`.
        if (sampler.due(t, 1e-9) || sim.finished())
            && track.t_s.last().is_none_or(|&last| t > last + 1e-9)
        {
            // The tier solves the pile at profile stamps only: bring it to this one.
            let (t0, c0) = (Instant::now(), process_cpu_s());
            sim.solve_to_now().with_context(|| label.to_string())?;
            track.wall_s += t0.elapsed().as_secs_f64();
            track.cpu_s += process_cpu_s() - c0;
            track.t_s.push(t);
            track.profiles.push(ndt_smoothed_profile(&sim));
            track.left_frac.push((sim.pile.outflow - out0) / v0);
        }
        if sim.finished() {
            break;
        }
    }
    track.steps = sim.pile.steps - steps0;
    track.sim_s = sim.bag_time_s();
    finish_repose(&mut track, scene, label)?;
    Ok(track)
}

fn finish_repose(track: &mut TierTrack, scene: &Scene, label: &str) -> Result<()> {
    let fill_r = scene.fill_radius_mm() * 1e-3;
    let first = track
        .profiles
        .first()
        .with_context(|| format!("{label}: no profile was sampled"))?;
    track.repose_deg = repose_angle_deg(first, REPOSE_RANGE.0 * fill_r, REPOSE_RANGE.1 * fill_r)
        .with_context(|| format!("{label}: the initial pile has no flank to fit"))?;
    Ok(())
}

/// RMS difference [m] of two profiles on the same bins, and the mean heights [m] of
/// both, over the bins where both are finite; NaN when the bins differ.
pub fn profile_rms(a: &[(f64, f64)], b: &[(f64, f64)]) -> (f64, f64, f64) {
    if a.len() != b.len() || a.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let (mut n, mut s2, mut ha, mut hb) = (0usize, 0.0, 0.0, 0.0);
    for (p, q) in a.iter().zip(b) {
        if (p.0 - q.0).abs() > 1e-9 {
            return (f64::NAN, f64::NAN, f64::NAN);
        }
        if p.1.is_finite() && q.1.is_finite() {
            n += 1;
            s2 += (p.1 - q.1).powi(2);
            ha += p.1;
            hb += q.1;
        }
    }
    if n == 0 {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let n = n as f64;
    ((s2 / n).sqrt(), ha / n, hb / n)
}

/// Options of [`compare_tiers`].
#[derive(Clone, Debug)]
pub struct CompareOptions {
    /// [s] vibration after the ramp.
    pub vib_s: f64,
    /// [s] sampling period after the ramp (bag time 0 and the end of the ramp are
    /// sampled too); a sample falls on the first output stamp (any topic) at or after
    /// its time.
    pub every_s: f64,
    /// Worker threads of the DEM (0: one per core).
    pub threads: usize,
    /// Where settled DEM piles are cached.
    pub cache_dir: PathBuf,
    /// Where the NDT starts from.
    pub ndt_start: NdtStart,
}

/// The NDT's initial state in a comparison.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NdtStart {
    /// The scene's fill relaxed below mu: the tier's own start (`heapflow sim`).
    Fill,
    /// The DEM's settled smoothed profile (relaxed below mu where steeper): the same
    /// initial surface, so only the dynamics differ.
    Dem,
}

impl NdtStart {
    /// `fill` or `dem`.
    pub fn parse(text: &str) -> Result<NdtStart> {
        match text {
            "fill" => Ok(NdtStart::Fill),
            "dem" => Ok(NdtStart::Dem),
            _ => bail!("--ndt-start: `{text}` is neither `fill` nor `dem`"),
        }
    }

    /// The name [`NdtStart::parse`] reads.
    pub fn name(self) -> &'static str {
        match self {
            NdtStart::Fill => "fill",
            NdtStart::Dem => "dem",
        }
    }
}

/// One sample of the comparison.
#[derive(Clone, Debug, PartialEq)]
pub struct CompareRow {
    /// [s] bag time (0 = start of the ramp).
    pub t_s: f64,
    /// [s] time after the ramp (negative during it).
    pub t_vib_s: f64,
    /// [m] RMS of h_ndt - h_dem over the bins.
    pub rms_m: f64,
    /// [m] the DEM profile's mean height over the bins.
    pub mean_dem_m: f64,
    /// [m] the NDT profile's mean height over the bins.
    pub mean_ndt_m: f64,
    /// [1] mass fraction of the DEM pile (at bag time 0) that has left.
    pub left_dem: f64,
    /// [1] volume fraction of the NDT pile (at bag time 0) that has left.
    pub left_ndt: f64,
}

impl CompareRow {
    /// The row as written, in the order and units of [`COMPARE_COLUMNS`] (the CSV and
    /// the printed table).
    pub fn columns(&self) -> [f64; 8] {
        [
            self.t_s,
            self.t_vib_s,
            self.rms_m * 1e3,
            self.rms_m / self.mean_dem_m,
            self.mean_dem_m * 1e3,
            self.mean_ndt_m * 1e3,
            self.left_dem,
            self.left_ndt,
        ]
    }
}

/// What [`compare_tiers`] measured.
#[derive(Clone, Debug)]
pub struct TierComparison {
    /// The DEM run.
    pub dem: TierTrack,
    /// The NDT run.
    pub ndt: TierTrack,
    /// One row per common sample.
    pub rows: Vec<CompareRow>,
    /// [1/s] fraction of the pile leaving per second over the vibration (after the
    /// ramp): (DEM, NDT).
    pub flux_frac_per_s: (f64, f64),
    /// The printed summary (also `summary.txt`).
    pub summary: String,
    /// Files written.
    pub files: Vec<PathBuf>,
}

/// The scene as the given tier runs it in a comparison: `duration_s` = `vib_s`, no
/// /grains, no /velocity_profile (the comparison reads neither).
pub fn tier_scene(scene: &Scene, model: &str, vib_s: f64) -> Result<Scene> {
    let mut s = scene.clone();
    s.set_param_str("model", model)
        .map_err(|e| anyhow::anyhow!("model: {model}: {e}"))?;
    s.duration_s = vib_s;
    s.grains_topic_rate_hz = 0.0;
    s.velocity_profile.enabled = Some(false);
    s.validate()
        .map_err(|e| anyhow::anyhow!("model: {model}: {e}"))?;
    Ok(s)
}

/// Runs `scene` (from the file `origin`, of either model) as the DEM and as the NDT
/// tier for its ramp and `opts.vib_s` of vibration and writes the comparison into the
/// new directory `out`.
pub fn compare_tiers(
    scene: &Scene,
    origin: &str,
    out: &Path,
    opts: &CompareOptions,
) -> Result<TierComparison> {
    crate::analyze::ensure_new_output_dir(out)?;
    if !(opts.vib_s.is_finite() && opts.vib_s > 0.0) {
        bail!("--vib-s: {} is not a positive duration", opts.vib_s);
    }
    if !(opts.every_s.is_finite() && opts.every_s > 0.0) {
        bail!("--every-s: {} is not a positive period", opts.every_s);
    }
    if scene.grains.is_some() {
        bail!("{origin} places explicit grains (`grains:`); the comparison needs a pile");
    }
    if !scene.base.enabled {
        bail!("{origin}: base.enabled is false; the tiers are compared on a vibrated disk");
    }
    let dem_scene = tier_scene(scene, "dem", opts.vib_s).with_context(|| origin.to_string())?;
    let ndt_scene = tier_scene(scene, "ndt", opts.vib_s).with_context(|| origin.to_string())?;
    let ramp = scene.vibration.ramp_s;
    let mut times = vec![0.0, ramp];
    let n = (opts.vib_s / opts.every_s + 1e-9).floor() as usize;
    times.extend((1..=n).map(|k| ramp + k as f64 * opts.every_s));
    times.push(ramp + opts.vib_s);

    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.threads)
        .build()
        .context("starting the worker threads")?;
    eprintln!("compare-tiers: dem run (settles the pile unless cached)");
    let label = format!("{origin} as model: dem");
    let dem = pool.install(|| match dem_scene.dimension {
        2 => dem_track::<Dim2>(&dem_scene, &label, &opts.cache_dir, &times, &mut |_| Ok(())),
        3 => dem_track::<Dim3>(&dem_scene, &label, &opts.cache_dir, &times, &mut |_| Ok(())),
        d => bail!("dimension {d}"),
    })?;
    eprintln!(
        "compare-tiers: dem done in {:.1} s wall; ndt run from the {}",
        dem.wall_s,
        match opts.ndt_start {
            NdtStart::Fill => "fill",
            NdtStart::Dem => "DEM's settled profile",
        }
    );
    let start = (opts.ndt_start == NdtStart::Dem).then(|| dem.profiles[0].as_slice());
    let ndt_label = format!("{origin} as model: ndt");
    let ndt = ndt_track(&ndt_scene, &ndt_label, start, &times, &mut |_| Ok(()))?;
    let threads = pool.current_num_threads();

    let mut rows = Vec::new();
    for (k, &t) in dem.t_s.iter().enumerate() {
        let Some(j) = ndt.t_s.iter().position(|&s| (s - t).abs() < 1e-6) else {
            continue;
        };
        let (rms, mean_dem, mean_ndt) = profile_rms(&dem.profiles[k], &ndt.profiles[j]);
        rows.push(CompareRow {
            t_s: t,
            t_vib_s: t - ramp,
            rms_m: rms,
            mean_dem_m: mean_dem,
            mean_ndt_m: mean_ndt,
            left_dem: dem.left_frac[k],
            left_ndt: ndt.left_frac[j],
        });
    }
    if rows.is_empty() {
        bail!(
            "the two tiers share no sample time (DEM {:?}, NDT {:?})",
            dem.t_s,
            ndt.t_s
        );
    }
    let t_end = ramp + opts.vib_s;
    let flux = |tr: &TierTrack| match (tr.left_at(ramp), tr.left_at(t_end)) {
        (Some(a), Some(b)) => (b - a) / opts.vib_s,
        _ => f64::NAN,
    };
    let flux_frac_per_s = (flux(&dem), flux(&ndt));
    let summary = summary(origin, opts, threads, &dem, &ndt, &rows, flux_frac_per_s);

    let files = crate::analyze::write_dir_atomically(out, |tmp| {
        write_compare(tmp, &dem, &ndt, &rows, &summary, ramp, t_end)
    })?;
    Ok(TierComparison {
        dem,
        ndt,
        rows,
        flux_frac_per_s,
        summary,
        files: files.into_iter().map(|f| out.join(f)).collect(),
    })
}

/// The columns of `compare.csv`.
pub const COMPARE_COLUMNS: [&str; 8] = [
    "t_s",
    "t_vib_s",
    "rms_mm",
    "rms_rel_dem_mean",
    "mean_h_dem_mm",
    "mean_h_ndt_mm",
    "left_frac_dem_mass",
    "left_frac_ndt_volume",
];

fn write_compare(
    dir: &Path,
    dem: &TierTrack,
    ndt: &TierTrack,
    rows: &[CompareRow],
    summary: &str,
    ramp: f64,
    t_end: f64,
) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let mut s = COMPARE_COLUMNS.join(",");
    s.push('\n');
    for r in rows {
        let [t, t_vib, rest @ ..] = r.columns();
        let _ = write!(s, "{t:.4},{t_vib:.4}");
        for v in rest {
            let _ = write!(s, ",{v:.6e}");
        }
        s.push('\n');
    }
    write_output(dir, "compare.csv", s.as_bytes(), &mut files)?;

    let mut s = String::from("tier,t_s,r_mm,h_mm\n");
    for tr in [dem, ndt] {
        for (t, prof) in tr.t_s.iter().zip(&tr.profiles) {
            for (r, h) in prof {
                let _ = writeln!(s, "{},{t:.4},{:.4},{:.6e}", tr.tier, r * 1e3, h * 1e3);
            }
        }
    }
    write_output(dir, "profiles.csv", s.as_bytes(), &mut files)?;

    let mut sets = Vec::new();
    for t in [0.0, ramp, 0.5 * (ramp + t_end), t_end] {
        for tr in [dem, ndt] {
            if let Some(k) = tr.nearest(t) {
                sets.push(PointSet::new(
                    format!("{} t = {:.2} s", tr.tier.to_uppercase(), tr.t_s[k]),
                    tr.profiles[k].clone(),
                ));
            }
        }
    }
    let f = plots::height_profiles(
        &dir.join("profiles"),
        "Smoothed surface, DEM against NDT",
        &sets,
    )?;
    record_plot(dir, f, &mut files);
    write_output(dir, "summary.txt", summary.as_bytes(), &mut files)?;
    Ok(files)
}

fn summary(
    origin: &str,
    opts: &CompareOptions,
    threads: usize,
    dem: &TierTrack,
    ndt: &TierTrack,
    rows: &[CompareRow],
    flux: (f64, f64),
) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "heapflow compare-tiers {origin}: DEM against NDT over the ramp and {} s of \
         vibration; DEM on {threads} thread(s), the NDT serial",
        opts.vib_s
    );
    let _ = writeln!(
        s,
        "initial states differ: the DEM starts from its settled pile ({} grains, repose \
         {:.2} deg), the NDT (--ndt-start {}) from {} relaxed below mu (repose {:.2} deg); \
         the RMS at t = 0 is that difference",
        dem.grains.0,
        dem.repose_deg,
        opts.ndt_start.name(),
        match opts.ndt_start {
            NdtStart::Fill => "the scene's fill",
            NdtStart::Dem => "the DEM's settled smoothed profile",
        },
        ndt.repose_deg
    );
    let _ = writeln!(
        s,
        "surface: DEM Eq. (13) smoothed profile; NDT h(r) at the same 1 d bins, same 5-bin \
         average. Left: DEM mass fraction, NDT volume fraction, of the pile at t = 0 (start \
         of the ramp)"
    );
    let _ = writeln!(
        s,
        "{:>7} {:>7} {:>9} {:>8} {:>10} {:>10} {:>9} {:>9}",
        "t_s", "t_vib", "rms_mm", "rms_rel", "mean_dem", "mean_ndt", "left_dem", "left_ndt"
    );
    for r in rows {
        let [t, t_vib, rms, rel, h_dem, h_ndt, left_dem, left_ndt] = r.columns();
        let _ = writeln!(
            s,
            "{t:>7.3} {t_vib:>7.3} {rms:>9.4} {rel:>8.4} {h_dem:>10.4} {h_ndt:>10.4} \
             {left_dem:>9.5} {left_ndt:>9.5}"
        );
    }
    let _ = writeln!(
        s,
        "fraction leaving per second after the ramp: DEM {:.5}/s (mass), NDT {:.5}/s \
         (volume), NDT/DEM {:.3}",
        flux.0,
        flux.1,
        flux.1 / flux.0
    );
    for tr in [dem, ndt] {
        let _ = writeln!(
            s,
            "{}: {:.3} s simulated in {:.2} s wall ({:.4} wall s per sim s, {:.4} CPU s per \
             sim s), {} steps; preparing the initial state: {}{}",
            tr.tier,
            tr.sim_s,
            tr.wall_s,
            tr.wall_s / tr.sim_s,
            tr.cpu_s / tr.sim_s,
            tr.steps,
            tr.prepare_wall_s
                .map_or("unknown".to_string(), |x| format!("{x:.2} s wall")),
            if tr.pile_cached { " (pile cached)" } else { "" }
        );
    }
    for n in dem.notes.iter().chain(&ndt.notes) {
        let _ = writeln!(s, "note: {n}");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rms_of_profiles_on_the_same_bins() {
        let a = [(0.5e-3, 2e-3), (1.5e-3, 1e-3), (2.5e-3, f64::NAN)];
        let b = [(0.5e-3, 1e-3), (1.5e-3, 1e-3), (2.5e-3, 5e-3)];
        let (rms, ha, hb) = profile_rms(&a, &b);
        assert!((rms - 0.5e-6f64.sqrt()).abs() < 1e-15, "{rms}");
        assert!((ha - 1.5e-3).abs() < 1e-15 && (hb - 1e-3).abs() < 1e-15);
        assert!(profile_rms(&a[..2], &b).0.is_nan());
        let shifted = [(0.6e-3, 1e-3), (1.5e-3, 1e-3), (2.5e-3, 5e-3)];
        assert!(profile_rms(&a, &shifted).0.is_nan());
    }

    /// The NDT's smoothed profile lies on the DEM's bins and follows h(r): on the
    /// straight flank the 5-bin average of a line is the line.
    #[test]
    fn the_ndt_profile_is_on_the_dem_bins() {
        let mut s = Scene::default();
        s.set_param_str("model", "ndt").unwrap();
        let sim = ContinuumSim::prepare(&s).unwrap();
        let p = ndt_smoothed_profile(&sim);
        let d = s.grain.diameter_mm * 1e-3;
        let n = (s.base.radius_mm / s.grain.diameter_mm).ceil() as usize;
        assert_eq!(p.len(), n);
        for (k, (r, _)) in p.iter().enumerate() {
            assert!((r - (k as f64 + 0.5) * d).abs() < 1e-12);
        }
        let k = n / 2;
        assert!((p[k].1 - sim.pile.height_at(p[k].0)).abs() < 0.02 * p[k].1);
        let repose = repose_angle_deg(&p, 0.2 * sim.pile.radius, 0.6 * sim.pile.radius).unwrap();
        // Relaxed just below mu: the flank's slope is under mu, and not far under.
        let mu_deg = sim.choice.mu.atan().to_degrees();
        assert!(
            repose < mu_deg && repose > 0.7 * mu_deg,
            "{repose} vs {mu_deg}"
        );
    }

    #[test]
    fn samples_fall_on_the_first_stamp_at_or_after_their_time() {
        let mut s = Sampler::new(&[0.3, 0.0, 0.25, 0.25]).unwrap();
        assert!(s.due(0.0, 1e-6));
        assert!(!s.due(0.02, 1e-6));
        assert!(s.due(0.26, 1e-6)); // 0.25
        assert!(!s.due(0.28, 1e-6));
        assert!(s.due(0.3, 1e-6));
        assert!(!s.due(10.0, 1e-6));
        assert!(Sampler::new(&[-1.0]).is_err());
    }
}
