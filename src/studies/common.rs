//! Measurements the studies share: a tier's surface profiles sampled over a run
//! ([`TierTrack`]), profile differences, the repose angle of a profile, and the
//! process's CPU time and peak memory.

use crate::dem::dim::Dim;
use crate::io::msgs::ProfileScan;
use crate::io::pile_cache::pile_cache_path_with;
use crate::io::pile_cache::{CachedPile, prepare_cached};
use crate::scene::{Model, Scene};
use crate::tier::core::Output;
use crate::tier::dem::Simulation;
use crate::tier::ndt::ContinuumSim;
use anyhow::{Context as _, Result, bail};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Repose-angle fit range as fractions of the fill radius: inside 0.2 R the top is
/// rounded, outside 0.8 R the foot runs out over the rim.
pub const REPOSE_RANGE: (f64, f64) = (0.2, 0.8);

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
    /// of diameter d), for the NDT its volume in [`crate::tier::ndt::solver::NdtPile::volume`]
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
/// over [0, R), then the same 5-bin moving average ([`crate::instruments::laser::smoothed_profile`]).
/// (r [m], h [m]), the bins of [`Simulation::smoothed_profile`].
pub fn ndt_smoothed_profile(sim: &ContinuumSim) -> Vec<(f64, f64)> {
    let d = sim.scene.grain.diameter_mm * 1e-3;
    let r_max = sim.scene.base.radius_mm / sim.scene.grain.diameter_mm;
    let n = r_max.ceil().max(0.0) as usize;
    let tops = (0..n).map(|k| {
        let r = k as f64 + 0.5;
        (r, sim.pile.height_at((r * d).min(sim.pile.radius)) / d)
    });
    crate::instruments::laser::smoothed_profile(tops, r_max)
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
    let pile = crate::studies::common::pile_path(scene, cache_dir);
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

/// The angle of repose [deg] of a surface profile (r [m], h [m]): the least-squares
/// line through the points with r in [r_lo, r_hi] and h > 0, atan of its |slope|.
/// None when fewer than 3 points qualify.
pub fn repose_angle_deg(profile: &[(f64, f64)], r_lo: f64, r_hi: f64) -> Option<f64> {
    let pts: Vec<(f64, f64)> = profile
        .iter()
        .copied()
        .filter(|&(r, h)| r >= r_lo && r <= r_hi && h.is_finite() && h > 0.0)
        .collect();
    if pts.len() < 3 {
        return None;
    }
    let slope = crate::instruments::laser::fit_slope(&pts, r_lo, r_hi)?;
    Some(slope.abs().atan().to_degrees())
}

/// [s] CPU time of this process so far (user + system, all threads, ended ones
/// included), from getrusage(2).
pub fn process_cpu_s() -> f64 {
    use nix::sys::resource::{UsageWho, getrusage};
    match getrusage(UsageWho::RUSAGE_SELF) {
        Ok(u) => {
            let tv = |t: nix::sys::time::TimeVal| t.tv_sec() as f64 + t.tv_usec() as f64 * 1e-6;
            tv(u.user_time()) + tv(u.system_time())
        }
        Err(_) => f64::NAN,
    }
}

/// The cache file of the scene's settled pile as the sweep (and
/// [`crate::studies::compare_tiers::compare_tiers`]) keys it: the pile depends on the step it settled
/// with, so each settling step gets its own.
pub fn pile_path(scene: &Scene, cache_dir: &Path) -> PathBuf {
    pile_cache_path_with(
        scene,
        cache_dir,
        &[(
            "settled with integrator.dt_over_tcol".into(),
            format!("{}", scene.integrator.dt_over_tcol),
        )],
    )
}

/// Peak resident memory of this process [MiB], from getrusage(2) (ru_maxrss, KiB on
/// Linux).
pub fn peak_memory_mib() -> Option<f64> {
    use nix::sys::resource::{UsageWho, getrusage};
    let u = getrusage(UsageWho::RUSAGE_SELF).ok()?;
    Some(u.max_rss() as f64 / 1024.0)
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
