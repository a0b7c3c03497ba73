//! A campaign's figures pooled over the seeds of each condition, with the paper's
//! curves and values drawn in (`heapflow campaign --aggregate`): the analogues of
//! Fig. 2(a) (mean surface profiles ± σ), 4(a) (v̄ against |∇h| with Eq. 1 at the
//! paper's c and μ), 4(e) (the collapsed velocity profiles with exp(−z′/hₛ)), 4(h)
//! (hₛ/h against |∇h|, the pooled least-squares a and the paper's 2.41) and, for a
//! campaign of several conditions, Fig. 5 (the conditions' v̄ and hₛ/h overlaid;
//! for `paper_2d_r80` these are R = 40 against 80 mm), and the numbers they pool.
//!
//! Each run is read as `heapflow analyze` read it: v̄ from its `analysis/flow.csv`,
//! the profiles and the velocity profiles from its bag through the analysis' own
//! reader and [`crate::studies::analyze::shear_band_of`], at the times the run's
//! analysis used. A run without a flow.csv or a bag is left out of the figures that
//! need it, and the titles count the seeds that went in.

use crate::analysis::io::Input;
use crate::analysis::protocol::{PAPER_A, TimeSampling, paper_mu};
use crate::analysis::scene_defaults::scene_flow_config;
use crate::analysis::shear_band::{OriginFit, ScalingPoint, ShearBandAnalysis, fit_through_origin};
use crate::studies::analyze::{MIN_SCANS, profile_figure_times, scan_at, shear_band_of};
use crate::studies::plots::{self, NdtCurve, PointSet, VelocitySlopeFigure};
use anyhow::{Context as _, Result, anyhow};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One finished run of a condition.
#[derive(Clone, Debug)]
pub struct PooledRun {
    /// The run's directory (`analysis/flow.csv`, `bag/`).
    pub dir: PathBuf,
    /// Its seed.
    pub seed: u64,
    /// [m/s] v_vib = A 2π f.
    pub v_vib: f64,
    /// Which estimates and velocity profiles its analysis took.
    pub times: TimeSampling,
    /// [s] paper time from which they entered its fits.
    pub fit_start: f64,
    /// The depths its Eq. (18) fits took.
    pub shear_window: crate::analysis::shear_band::FitWindow,
    /// [1] Eq. (19)'s a its analysis found, to check the velocity profiles are read
    /// as it read them.
    pub a: Option<f64>,
}

/// One condition of a campaign and its finished runs.
#[derive(Clone, Debug)]
pub struct PooledCondition {
    /// The grid keys and values that make it (empty: the campaign's one condition).
    pub keys: Vec<(String, String)>,
    /// Its finished runs, in campaign order.
    pub runs: Vec<PooledRun>,
}

impl PooledCondition {
    /// The keys' last parts and values, short enough for a title.
    fn label(&self) -> String {
        if self.keys.is_empty() {
            return "one condition".into();
        }
        self.keys
            .iter()
            .map(|(k, v)| format!("{} = {v}", k.rsplit('.').next().unwrap_or(k)))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// A scan's pixels: (x of the first [m], pitch [m], count).
type ScanGrid = (f32, f32, usize);

/// Eq. (19) over a condition's seeds at once, and every fitted bin scaled by its
/// profile's fit, (z′/hₛ, vₜ/vₜ₀).
struct Collapse {
    a: Option<OriginFit>,
    points: Vec<(f64, f64)>,
}

/// What one condition pools.
#[derive(Default)]
struct Pool {
    /// Runs with a flow.csv / with a bag.
    seeds_flow: usize,
    seeds_bag: usize,
    /// [m/s] v_vib of its runs (the last one read).
    v_vib: f64,
    /// Per position [µm]: (|∇h|, v̄ [m/s]) at the paper's times.
    velocity: BTreeMap<u64, Vec<(f64, f64)>>,
    /// Per paper time (index into [`profile_figure_times`]): the grid and each seed's
    /// heights [m].
    heights: BTreeMap<usize, (ScanGrid, Vec<Vec<f32>>)>,
    /// Per seed: its velocity profiles' fits.
    shear: Vec<(u64, ShearBandAnalysis)>,
    /// Runs whose a the fits here give again (to 1e-9), of those with an a.
    a_same: usize,
    a_known: usize,
}

/// What a condition's pooled figures found: a row of `pooled.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct PooledRow {
    /// Runs read from their flow.csv.
    pub seeds_flow: usize,
    /// Runs read from their bag.
    pub seeds_bag: usize,
    /// Velocity profiles in Eq. (19).
    pub profiles: usize,
    /// [1] Eq. (19)'s a by least squares over every seed's profiles at once.
    pub a: Option<f64>,
    /// [1] its standard error.
    pub a_err: Option<f64>,
    /// Fitted bins in the collapse (Fig. 4e).
    pub collapse_points: usize,
    /// [1] their rms deviation from exp(−z′/hₛ).
    pub collapse_rms: Option<f64>,
    /// Runs whose own a the bag gave again (to 1e-9 relative).
    pub runs_a_reproduced: usize,
    /// Runs with an a of their own.
    pub runs_with_a: usize,
    /// Every profile of Eq. (19), with its run's seed (`pooled_shear_band.csv`).
    pub scaling: Vec<(u64, ScalingPoint)>,
}

/// The pooled figures of every condition into `fig_dir` (condition k, counted from
/// 1 as the rows of summary.csv, gives `pooled_*_k`), the overlays of the conditions
/// when there are several, and a row per condition. `dimension` (2 or 3) picks the
/// paper's μ.
pub fn pooled_figures(
    fig_dir: &Path,
    dimension: u8,
    conds: &[PooledCondition],
) -> Result<(Vec<PathBuf>, Vec<PooledRow>)> {
    let mut files = Vec::new();
    let mut rows = Vec::new();
    let mu = paper_mu(dimension).unwrap_or(f64::NAN);
    let mut pools = Vec::new();
    for (ci, cond) in conds.iter().enumerate() {
        let pool = read_condition(cond)?;
        let k = ci + 1;
        let label = cond.label();
        if pool.seeds_flow > 0 {
            let sets: Vec<PointSet> = pool
                .velocity
                .iter()
                .map(|(r_um, pts)| PointSet::new(mm(*r_um), pts.clone()))
                .collect();
            let title = format!("v̄ vs |∇h|: {label} ({} seeds)", pool.seeds_flow);
            let f = plots::velocity_vs_slope(
                &fig_dir.join(format!("pooled_velocity_slope_{k}")),
                &VelocitySlopeFigure {
                    title: &title,
                    velocity: "v̄",
                    efficiency: "paper's c",
                    sets: &sets,
                    fit: Some(paper_curve(mu, pool.v_vib)),
                },
            )?;
            files.extend([f.png, f.svg]);
        }
        let Collapse {
            a,
            points: collapse,
        } = if pool.seeds_bag > 0 {
            let (f, pooled) = bag_figures(fig_dir, k, &label, &pool)?;
            files.extend(f);
            pooled
        } else {
            Collapse {
                a: None,
                points: Vec::new(),
            }
        };
        let finite = |x: f64| x.is_finite().then_some(x);
        rows.push(PooledRow {
            seeds_flow: pool.seeds_flow,
            seeds_bag: pool.seeds_bag,
            profiles: pool
                .shear
                .iter()
                .map(|(_, sb)| sb.scaling_points().len())
                .sum(),
            a: a.and_then(|f| finite(f.a)),
            a_err: a.and_then(|f| finite(f.a_err)),
            collapse_points: collapse.len(),
            collapse_rms: (!collapse.is_empty()).then(|| {
                let ss: f64 = collapse.iter().map(|(x, y)| (y - (-x).exp()).powi(2)).sum();
                (ss / collapse.len() as f64).sqrt()
            }),
            runs_a_reproduced: pool.a_same,
            runs_with_a: pool.a_known,
            scaling: pool
                .shear
                .iter()
                .flat_map(|(seed, sb)| sb.scaling_points().iter().map(|p| (*seed, *p)))
                .collect(),
        });
        pools.push((label, pool, a));
    }
    if pools.len() >= 2 {
        files.extend(overlays(fig_dir, mu, &pools)?);
    }
    Ok((files, rows))
}

fn mm(r_um: u64) -> String {
    format!("r = {} mm", r_um as f64 / 1e3)
}

/// Eq. (1) at the paper's c and `mu`, at `v_vib` [m/s].
fn paper_curve(mu: f64, v_vib: f64) -> NdtCurve {
    NdtCurve {
        c: crate::scene::ndt_defaults::PAPER_C,
        c_err: f64::NAN,
        mu,
        mu_err: None,
        v_vib,
    }
}

/// Reads what the figures of `cond` need from each of its runs.
fn read_condition(cond: &PooledCondition) -> Result<Pool> {
    let mut pool = Pool {
        v_vib: f64::NAN,
        ..Pool::default()
    };
    let times = profile_figure_times();
    for run in &cond.runs {
        let flow = run.dir.join("analysis").join("flow.csv");
        if flow.is_file() {
            paper_time_points(&flow, &mut pool.velocity)?;
            pool.v_vib = run.v_vib;
            pool.seeds_flow += 1;
        }
        let bag = run.dir.join("bag");
        if !bag.join(crate::io::bag::METADATA_FILE).is_file() {
            continue;
        }
        let input = Input::read(&bag, MIN_SCANS)
            .map_err(|e| anyhow!("{}: reading the bag: {e}", run.dir.display()))?;
        let Input::Bag(b) = &input else {
            unreachable!("a bag directory reads as a bag")
        };
        let scene = b
            .scene
            .as_ref()
            .with_context(|| format!("{}: the bag carries no scene", run.dir.display()))?;
        let t0 = input.t0_s().unwrap_or(0.0);
        for (ti, &t) in times.iter().enumerate() {
            let Some(s) = scan_at(input.scans(), t0, t) else {
                continue;
            };
            let grid = (s.x_min, s.x_increment, s.heights.len());
            let (g, seeds) = pool.heights.entry(ti).or_insert_with(|| (grid, Vec::new()));
            if *g != grid {
                return Err(anyhow!(
                    "{}: the profile at t = {t:.2} s has {} pixels from {} m at {} m, the \
                     condition's other runs {} from {} m at {} m; the runs of one \
                     condition must share the profiler",
                    run.dir.display(),
                    grid.2,
                    grid.0,
                    grid.1,
                    g.2,
                    g.0,
                    g.1
                ));
            }
            seeds.push(s.heights.clone());
        }
        let cfg = scene_flow_config(scene);
        if let Some(sb) = shear_band_of(&input, run.times, run.fit_start, &cfg, run.shear_window)
            .with_context(|| format!("{}: the velocity profiles", run.dir.display()))?
        {
            if let Some(a) = run.a {
                pool.a_known += 1;
                let again = sb.eq19().map_or(f64::NAN, |f| f.a);
                pool.a_same += usize::from((again - a).abs() <= 1e-9 * a.abs());
            }
            pool.shear.push((run.seed, sb));
        }
        pool.v_vib = run.v_vib;
        pool.seeds_bag += 1;
    }
    Ok(pool)
}

/// Figs. 2(a), 4(e) and 4(h) of one condition (number `k`), and what they pooled.
fn bag_figures(
    fig_dir: &Path,
    k: usize,
    label: &str,
    pool: &Pool,
) -> Result<(Vec<PathBuf>, Collapse)> {
    let mut files = Vec::new();
    // Fig. 2(a): per time, the seeds' mean and sample standard deviation per pixel.
    let times = profile_figure_times();
    let (mut profiles, mut spread) = (Vec::new(), Vec::new());
    for (ti, ((x0, dx, n), seeds)) in &pool.heights {
        let (mut pts, mut sd) = (Vec::with_capacity(*n), Vec::with_capacity(*n));
        for p in 0..*n {
            let v: Vec<f64> = seeds
                .iter()
                .map(|h| h[p] as f64)
                .filter(|h| h.is_finite())
                .collect();
            let m = v.iter().sum::<f64>() / v.len() as f64;
            let s = if v.len() >= 2 {
                (v.iter().map(|h| (h - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
            } else {
                f64::NAN
            };
            pts.push((*x0 as f64 + p as f64 * *dx as f64, m));
            sd.push(s);
        }
        profiles.push(PointSet::new(format!("t = {:.2} s", times[*ti]), pts));
        spread.push(sd);
    }
    let title = format!("h(r), mean ± σ of {} seeds: {label}", pool.seeds_bag);
    let f = plots::height_profile_bands(
        &fig_dir.join(format!("pooled_height_profiles_{k}")),
        &title,
        &profiles,
        &spread,
    )?;
    files.extend([f.png, f.svg]);

    // Fig. 4(e): every fitted bin of every seed, one colour per seed.
    let mut collapse = Vec::new();
    let sets: Vec<PointSet> = pool
        .shear
        .iter()
        .map(|(seed, sb)| {
            let pts: Vec<(f64, f64)> = sb
                .collapsed()
                .iter()
                .filter(|p| p.fitted)
                .map(|p| (p.depth, p.velocity))
                .collect();
            collapse.extend(pts.iter().copied());
            PointSet::new(format!("seed {seed}"), pts)
        })
        .collect();
    let n_profiles: usize = pool
        .shear
        .iter()
        .map(|(_, sb)| sb.scaling_points().len())
        .sum();
    let title = format!(
        "vₜ/vₜ₀ vs z′/hₛ: {label} ({} seeds, {n_profiles} profiles)",
        pool.shear.len()
    );
    let f = plots::collapsed_velocity_profiles(
        &fig_dir.join(format!("pooled_velocity_profiles_{k}")),
        &title,
        &sets,
    )?;
    files.extend([f.png, f.svg]);

    // Fig. 4(h): all seeds' (|∇h|, hₛ/h) by position, one least-squares a over them.
    let mut by_r: BTreeMap<u64, Vec<(f64, f64)>> = BTreeMap::new();
    for (_, sb) in &pool.shear {
        for p in sb.scaling_points() {
            by_r.entry((p.r * 1e6).round() as u64)
                .or_default()
                .push((p.slope, p.h_s_over_h));
        }
    }
    let a = fit_through_origin(by_r.values().flatten().copied());
    // Each position's own a too: the paper finds h_s/h set by |∇h| alone.
    let sets: Vec<PointSet> = by_r
        .into_iter()
        .map(|(r_um, pts)| {
            let label = match fit_through_origin(pts.iter().copied()) {
                Some(f) => format!("{}: a = {:.2} ± {:.2}", mm(r_um), f.a, f.a_err),
                None => mm(r_um),
            };
            PointSet::new(label, pts)
        })
        .collect();
    let title = format!("hₛ/h vs |∇h|: {label} ({} seeds)", pool.shear.len());
    let f = plots::shear_band_thickness(
        &fig_dir.join(format!("pooled_shear_band_{k}")),
        &title,
        &sets,
        a.map(|f| (f.a, f.a_err)),
        Some(PAPER_A),
    )?;
    files.extend([f.png, f.svg]);
    Ok((
        files,
        Collapse {
            a,
            points: collapse,
        },
    ))
}

/// Fig. 5: the conditions' pooled v̄(|∇h|) and hₛ/h(|∇h|) overlaid. The paper's Eq. (1)
/// is drawn when the conditions share one v_vib (it depends on it).
fn overlays(
    fig_dir: &Path,
    mu: f64,
    pools: &[(String, Pool, Option<OriginFit>)],
) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let v0 = pools[0].1.v_vib;
    let one_v_vib = pools
        .iter()
        .all(|(_, p, _)| (p.v_vib - v0).abs() <= 1e-9 * v0.abs());
    let sets: Vec<PointSet> = pools
        .iter()
        .map(|(label, p, _)| {
            PointSet::new(
                format!("{label} ({} seeds)", p.seeds_flow),
                p.velocity.values().flatten().copied().collect(),
            )
        })
        .collect();
    let title = if one_v_vib {
        "v̄ vs |∇h| by condition, seeds pooled"
    } else {
        "v̄ vs |∇h| by condition (v_vib differs: no paper curve)"
    };
    let f = plots::velocity_vs_slope(
        &fig_dir.join("conditions_velocity_slope"),
        &VelocitySlopeFigure {
            title,
            velocity: "v̄",
            efficiency: "paper's c",
            sets: &sets,
            fit: one_v_vib.then(|| paper_curve(mu, v0)),
        },
    )?;
    files.extend([f.png, f.svg]);
    let sets: Vec<PointSet> = pools
        .iter()
        .map(|(label, p, a)| {
            let a = a.map_or("no fit".to_string(), |f| {
                format!("a = {:.2} ± {:.2}", f.a, f.a_err)
            });
            PointSet::new(
                format!("{label}: {a} ({} seeds)", p.shear.len()),
                p.shear
                    .iter()
                    .flat_map(|(_, sb)| sb.scaling_points())
                    .map(|s| (s.slope, s.h_s_over_h))
                    .collect(),
            )
        })
        .collect();
    let f = plots::shear_band_thickness(
        &fig_dir.join("conditions_shear_band"),
        "hₛ/h vs |∇h| by condition, seeds pooled",
        &sets,
        None,
        Some(PAPER_A),
    )?;
    files.extend([f.png, f.svg]);
    Ok(files)
}

/// Adds `flow`'s (|∇h|, v̄ [m/s]) at the paper's times to `by_r` (keyed by r in µm),
/// from the rows whose flux is valid.
fn paper_time_points(flow: &Path, by_r: &mut BTreeMap<u64, Vec<(f64, f64)>>) -> Result<()> {
    let text =
        std::fs::read_to_string(flow).with_context(|| format!("reading {}", flow.display()))?;
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let col = |name: &str| {
        head.iter()
            .position(|h| *h == name)
            .with_context(|| format!("{}: no {name} column", flow.display()))
    };
    let (ct, cr, cs, cv, cf) = (
        col("t_s")?,
        col("r_m")?,
        col("slope")?,
        col("v_mean_m_s")?,
        col("flux_valid")?,
    );
    // Per position: (t, |slope|, v) of the valid rows, in time order.
    let mut rows: BTreeMap<u64, Vec<(f64, f64, f64)>> = BTreeMap::new();
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        let num = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok());
        if f.get(cf) != Some(&"1") {
            continue;
        }
        if let (Some(t), Some(r), Some(sl), Some(v)) = (num(ct), num(cr), num(cs), num(cv))
            && t >= 0.0
            && v.is_finite()
            && sl.is_finite()
        {
            rows.entry((r * 1e6).round() as u64)
                .or_default()
                .push((t, sl.abs(), v));
        }
    }
    for (r, v) in rows {
        if v.len() < 2 {
            continue;
        }
        let times: Vec<f64> = v.iter().map(|x| x.0).collect();
        let out = by_r.entry(r).or_default();
        for i in crate::analysis::protocol::select_paper_times(&times) {
            out.push((v[i].1, v[i].2));
        }
    }
    Ok(())
}
