//! The model tiers side by side: runs one scene as the DEM (`model: dem`) and as the
//! continuum NDT tier (`model: ndt`, [`crate::tier::ndt`]) over the same ramp and
//! vibration, and compares what a user reads off either, at the same bag times:
//!
//! - the surface h(r): for the DEM the smoothed profile of Eq. (13)
//!   ([`crate::tier::dem::Simulation::smoothed_profile`], 1 d bins, 5-bin average), for the
//!   NDT its h(r) sampled at the same bin centres and put through the same 5-bin
//!   average ([`crate::studies::common::ndt_smoothed_profile`]); their RMS difference over the bins;
//! - the fraction of the pile at bag time 0 (the start of the ramp) that has left over
//!   the rim: a mass fraction for the DEM (grain masses from `world.removed`), a volume
//!   fraction for the NDT (its exact outflow record); the continuum has no porosity, so
//!   only fractions compare;
//! - the cost, wall (and CPU) seconds per simulated second, ramp included.
//!
//! Each tier starts from its own initial state: the DEM from its settled pile (cached,
//! as `heapflow tradeoff` caches it, [`crate::studies::common::pile_path`]), the NDT from the
//! same fill relaxed below mu (docs/continuum.md). The two initial shapes differ; the
//! RMS at bag time 0 says by how much.
//!
//! `heapflow compare-tiers SCENE --vib-s 2 --out DIR` writes `compare.csv` (one row per
//! sample), `profiles.csv` (every sampled profile of both tiers), `profiles.png`/`.svg`
//! and `summary.txt` into a new directory.

use crate::dem::dim::Dim;
use crate::scene::Scene;
use crate::studies::common::TierTrack;
use crate::studies::common::dem_track;
use crate::studies::common::ndt_track;
use crate::studies::common::profile_rms;
use crate::studies::plots;
use crate::studies::plots::PointSet;
use crate::studies::report::{record_plot, write_output};
use crate::tier::select::{TierJob, tier_for};
use anyhow::{Context as _, Result, bail};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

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
    /// The name `--ndt-start` takes.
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
    crate::studies::report::ensure_new_output_dir(out)?;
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

    eprintln!("compare-tiers: dem run (settles the pile unless cached)");
    let label = format!("{origin} as model: dem");
    struct Job<'a>(&'a Scene, &'a str, &'a Path, &'a [f64]);
    impl TierJob for Job<'_> {
        type Output = Result<TierTrack>;
        fn dem<D: Dim>(self) -> Self::Output {
            dem_track::<D>(self.0, self.1, self.2, self.3, &mut |_| Ok(()))
        }
        fn ndt(self) -> Self::Output {
            bail!("{}: the DEM track needs model: dem", self.1)
        }
    }
    let job = Job(&dem_scene, &label, &opts.cache_dir, &times);
    let pool = crate::par::pool::pool(opts.threads)?;
    let dem = pool.install(|| tier_for(&dem_scene, job))?;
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

    let files = crate::studies::report::write_dir_atomically(out, |tmp| {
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
