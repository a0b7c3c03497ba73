//! `heapflow bench`: the price of a scene. Runs its vibration phase from a settled pile
//! for a number of steps, outputs produced as in a real run but not written anywhere,
//! and reports particle-steps per second, the real-time factor, the per-stage split
//! and peak memory. Settled piles are cached on disk, keyed by the scene's pile
//! fingerprint, so repeated benches (other thread counts, other step counts, other
//! vibration settings) do not settle again.

use crate::dem::dim::Dim;
use crate::io::atomic::Replace;
use crate::io::pile_cache::pile_cache_path;
use crate::io::pile_cache::prepare_cached;
use crate::io::pile_cache::ramped_cache_path;
use crate::io::pile_cache::save_atomically;
use crate::par::pool::in_pool;
use crate::scene::{Model, Scene};
use crate::studies::common::peak_memory_mib;
use crate::tier::core::{Quiet, Start};
use crate::tier::dem::Simulation;
use crate::tier::ndt::ContinuumSim;
use crate::tier::select::{TierJob, tier_for};
use anyhow::{Context as _, Result, bail};
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

/// Options of a bench.
#[derive(Clone, Debug)]
pub struct BenchOptions {
    /// Steps of the vibration phase to time, at least: stepping goes on to the next
    /// output, so the report's `steps` may be a few hundred more.
    pub steps: u64,
    /// Worker threads (0: one per core).
    pub threads: usize,
    /// Where settled piles are cached.
    pub cache_dir: PathBuf,
    /// Run the vibration ramp (`vibration.ramp_s`) untimed first, and time steps at
    /// full amplitude (as LAMMPS's bench decks, which restart after the ramp).
    pub after_ramp: bool,
}

/// Seconds spent in each stage of the step pipeline.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Stages {
    /// [s] displacement checks and neighbour-list rebuilds.
    pub neighbours: f64,
    /// [s] contact forces.
    pub forces: f64,
    /// [s] both halves of the integration, base drive included.
    pub integration: f64,
    /// [s] grains leaving the disk (the boundary stage).
    pub base: f64,
    /// [s] blow-up checks.
    pub checks: f64,
    /// [s] simulated instruments (profiles, vibration state, velocity profiles).
    pub output: f64,
    /// [s] under mpirun: the ghost refresh and repartitions, communication included.
    pub exchange: f64,
}

/// What the ranks of a decomposed bench (under mpirun) sent each other, rank 0's share.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct CommReport {
    /// [bytes] sent per step (ghosts, migration, reductions, gathers).
    pub bytes_per_step: f64,
    /// [s] wall time in communication calls per step (waiting for the other ranks
    /// included).
    pub s_per_step: f64,
    /// Repartitions (grain migrations and new ghosts) during the timed steps.
    pub repartitions: u64,
}

/// What a bench measured.
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    /// The scene file.
    pub scene: String,
    /// 2 or 3.
    pub dimension: u8,
    /// Free grains at the start of the timed steps.
    pub grains: usize,
    /// Free grains at the end.
    pub grains_at_end: usize,
    /// Pairs in contact at the end (non-zero tangential history).
    pub contacts: usize,
    /// Neighbour-list entries at the end.
    pub neighbour_pairs: usize,
    /// Steps timed.
    pub steps: u64,
    /// [s] simulated time per step.
    pub dt_s: f64,
    /// [s] wall time of the timed steps.
    pub wall_s: f64,
    /// Sum over the timed steps of the free grains stepped (grains fall off the disk
    /// during a run; LAMMPS's figures average the moving grains the same way).
    pub particle_steps: u64,
    /// particle_steps / wall seconds.
    pub particle_steps_per_s: f64,
    /// Wall seconds per simulated second (below 1: faster than real time).
    pub wall_s_per_sim_s: f64,
    /// Worker threads.
    pub threads: usize,
    /// Neighbour-list rebuilds during the timed steps.
    pub rebuilds: u64,
    /// Near-list builds during the timed steps (the force stage's thin-skin pairs,
    /// taken afresh from the whole list; see `dem::neighbours::NearList`).
    pub near_rebuilds: u64,
    /// Pairs in the near list at the end.
    pub near_pairs: usize,
    /// The per-stage split of the timed steps.
    pub stages: Stages,
    /// [MiB] peak resident memory of the process (VmHWM), if the OS says.
    pub peak_memory_mib: Option<f64>,
    /// Whether the pile came from the cache.
    pub pile_cached: bool,
    /// Whether the ramp ran untimed before the timed steps.
    pub after_ramp: bool,
    /// Whether the state after the ramp came from the cache (`ramped-*.hfpile`, with the
    /// drive's time beside it in `.time`) instead of running the ramp again.
    pub ramp_cached: bool,
    /// The cached pile file.
    pub pile_path: String,
    /// `dem` or `ndt`; for `ndt` the grain, contact, neighbour and pile fields are 0 or
    /// empty, `steps` counts implicit steps and `dt_s` is their mean.
    pub model: String,
    /// MPI ranks (1 without mpirun); the contact, pair and stage figures are rank 0's.
    pub ranks: usize,
    /// Under mpirun: the communication.
    pub comm: Option<CommReport>,
}

/// Benches `scene` (from the file `origin`).
pub fn bench(scene: &Scene, origin: &str, opts: &BenchOptions) -> Result<BenchReport> {
    if opts.steps == 0 {
        bail!("--steps must be at least 1");
    }
    if scene.model() == Model::Dem && scene.grains.is_some() {
        bail!("{origin} places explicit grains (`grains:`); bench needs a pile to settle");
    }
    struct Job<'a>(&'a Scene, &'a str, &'a BenchOptions);
    impl TierJob for Job<'_> {
        type Output = Result<BenchReport>;
        fn dem<D: Dim>(self) -> Self::Output {
            bench_dim::<D>(self.0, self.1, self.2, rayon::current_num_threads())
        }
        fn ndt(self) -> Self::Output {
            bench_ndt(self.0, self.1, self.2)
        }
    }
    // The NDT tier is single-threaded; it runs on the caller's thread.
    if scene.model() == Model::Ndt {
        return tier_for(scene, Job(scene, origin, opts));
    }
    in_pool(opts.threads, || tier_for(scene, Job(scene, origin, opts)))?
}

fn bench_dim<D: Dim>(
    scene: &Scene,
    origin: &str,
    opts: &BenchOptions,
    threads: usize,
) -> Result<BenchReport> {
    let pile = pile_cache_path(scene, &opts.cache_dir);
    let ramped = ramped_cache_path(scene, &opts.cache_dir);
    let ramped_time = ramped.with_extension("time");
    let resume = opts.after_ramp && ramped.is_file() && ramped_time.is_file();
    let (mut sim, cached) = if resume {
        let sim = Simulation::<D>::prepare(scene, Start::from_pile(Some(&ramped)), &mut Quiet)
            .with_context(|| format!("loading the cached ramped state {}", ramped.display()))?;
        (sim, true)
    } else {
        let (sim, cache) = prepare_cached::<D>(scene, origin, &pile)?;
        (sim, cache.cached)
    };
    // The first advance starts the drive; time only steps of the vibration phase.
    sim.advance()?;
    if resume {
        // Continue the drive where the saved state left it: the drive's clock starts
        // that much earlier, so amplitude and phase go on exactly.
        let text = std::fs::read_to_string(&ramped_time)
            .with_context(|| format!("reading {}", ramped_time.display()))?;
        let t: f64 = text
            .trim()
            .parse()
            .with_context(|| format!("{}: not a time", ramped_time.display()))?;
        sim.world.drive.start = Some(-t);
    } else if opts.after_ramp {
        let ramp_steps = (scene.vibration.ramp_s / (sim.world.dt * sim.units.time_s)).ceil() as u64;
        eprintln!("bench: running the ramp of {origin} once ({ramp_steps} steps, cached)");
        while sim.world.steps < ramp_steps && !sim.finished() {
            sim.advance()?;
        }
        std::fs::create_dir_all(&opts.cache_dir)
            .with_context(|| format!("creating {}", opts.cache_dir.display()))?;
        sim.save_pile(&ramped, Replace::Allow)?;
        // Drive time (world time since the drive started), full precision.
        let t = sim.world.time - sim.world.drive.start.unwrap_or(0.0);
        save_atomically(&opts.cache_dir, &ramped_time, format!("{t:?}\n").as_bytes())?;
    }
    let grains = sim.grains_on_disk();
    let comm0 = sim.comm_stats();
    let timers0 = sim.world.timers;
    let steps0 = sim.world.steps;
    let builds0 = sim.world.nlist.builds;
    let near_builds0 = sim.world.near.builds;
    let target = steps0 + opts.steps;
    let mut particle_steps = 0u64;
    let t0 = Instant::now();
    while sim.world.steps < target {
        if sim.finished() {
            bail!(
                "{origin}: the scene ends after {} steps (ramp + duration_s); ask for fewer \
                 --steps or a longer duration_s",
                sim.world.steps - steps0
            );
        }
        // Grains leave only in the boundary stage of a step; counting those present
        // before each advance over-counts by at most the grains of one output period.
        let (n, s0) = (sim.grains_on_disk() as u64, sim.world.steps);
        sim.advance()?;
        particle_steps += n * (sim.world.steps - s0);
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let steps = sim.world.steps - steps0;
    let comm = sim.comm_stats().zip(comm0).map(|(c, c0)| CommReport {
        bytes_per_step: (c.bytes - c0.bytes) as f64 / steps.max(1) as f64,
        s_per_step: (c.time - c0.time).as_secs_f64() / steps.max(1) as f64,
        repartitions: c.repartitions - c0.repartitions,
    });
    let t = &sim.world.timers;
    let d = |a: std::time::Duration, b: std::time::Duration| (a - b).as_secs_f64();
    let dt_s = sim.world.dt * sim.units.time_s;
    Ok(BenchReport {
        scene: origin.to_string(),
        dimension: scene.dimension,
        grains,
        grains_at_end: sim.grains_on_disk(),
        contacts: sim.world.nlist.active_history(),
        neighbour_pairs: sim.world.nlist.len(),
        steps,
        dt_s,
        wall_s,
        particle_steps,
        particle_steps_per_s: particle_steps as f64 / wall_s,
        wall_s_per_sim_s: wall_s / (steps as f64 * dt_s),
        threads,
        rebuilds: sim.world.nlist.builds - builds0,
        near_rebuilds: sim.world.near.builds - near_builds0,
        near_pairs: sim.world.near_pairs(),
        stages: Stages {
            neighbours: d(t.neighbours, timers0.neighbours),
            forces: d(t.forces, timers0.forces),
            integration: d(t.integrate, timers0.integrate),
            base: d(t.boundary, timers0.boundary),
            checks: d(t.checks, timers0.checks),
            output: d(t.output, timers0.output),
            exchange: d(t.exchange, timers0.exchange),
        },
        peak_memory_mib: peak_memory_mib(),
        pile_cached: cached || resume,
        after_ramp: opts.after_ramp,
        ramp_cached: resume,
        pile_path: pile.display().to_string(),
        model: "dem".to_string(),
        ranks: crate::ranks::size(),
        comm,
    })
}

/// Benches a `model: ndt` scene: times its implicit steps from the relaxed heap, the
/// outputs produced as in a run, until `opts.steps` steps or the end of the scene.
fn bench_ndt(scene: &Scene, origin: &str, opts: &BenchOptions) -> Result<BenchReport> {
    let mut sim = ContinuumSim::prepare(scene).with_context(|| format!("preparing {origin}"))?;
    sim.advance()?;
    if opts.after_ramp {
        while sim.bag_time_s() < scene.vibration.ramp_s && !sim.finished() {
            sim.advance()?;
        }
    }
    let (steps0, t_sim0, timers0) = (sim.pile.steps, sim.bag_time_s(), sim.timers);
    let t0 = Instant::now();
    while sim.pile.steps - steps0 < opts.steps && !sim.finished() {
        sim.advance()?;
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let steps = sim.pile.steps - steps0;
    let sim_s = sim.bag_time_s() - t_sim0;
    if steps == 0 || sim_s <= 0.0 {
        bail!(
            "{origin}: nothing left to time after the ramp (ramp + duration_s = {} s)",
            scene.vibration.ramp_s + scene.duration_s
        );
    }
    let d = |a: std::time::Duration, b: std::time::Duration| (a - b).as_secs_f64();
    Ok(BenchReport {
        scene: origin.to_string(),
        dimension: scene.dimension,
        grains: 0,
        grains_at_end: 0,
        contacts: 0,
        neighbour_pairs: 0,
        steps,
        dt_s: sim_s / steps as f64,
        wall_s,
        particle_steps: 0,
        particle_steps_per_s: 0.0,
        wall_s_per_sim_s: wall_s / sim_s,
        threads: 1,
        rebuilds: 0,
        near_rebuilds: 0,
        near_pairs: 0,
        stages: Stages {
            neighbours: 0.0,
            forces: 0.0,
            integration: d(sim.timers.solver, timers0.solver),
            base: 0.0,
            checks: 0.0,
            output: d(sim.timers.output, timers0.output),
            exchange: 0.0,
        },
        peak_memory_mib: peak_memory_mib(),
        pile_cached: false,
        after_ramp: opts.after_ramp,
        ramp_cached: false,
        pile_path: String::new(),
        model: "ndt".to_string(),
        ranks: 1,
        comm: None,
    })
}

/// One variant of a comparison: the scene with some keys changed, and its bench.
#[derive(Clone, Debug, Serialize)]
pub struct Variant {
    /// The keys changed, as `key=value`.
    pub set: Vec<String>,
    /// Its bench.
    pub report: BenchReport,
    /// Wall seconds per simulated second, relative to the scene as written (below 1:
    /// the change saves time).
    pub relative_cost: f64,
}

/// A scene's bench and those of variants of it, to show what a switch costs or saves.
#[derive(Clone, Debug, Serialize)]
pub struct Comparison {
    /// The scene as written.
    pub base: BenchReport,
    /// Each `--compare` variant.
    pub variants: Vec<Variant>,
}

/// Parses `KEY=VALUE[,KEY=VALUE...]` into key/value pairs.
pub fn parse_set(text: &str) -> Result<Vec<(String, String)>> {
    text.split(',')
        .map(|kv| {
            let (k, v) = kv
                .split_once('=')
                .with_context(|| format!("--compare {text:?}: expected KEY=VALUE, got {kv:?}"))?;
            Ok((k.trim().to_string(), v.trim().to_string()))
        })
        .collect()
}

/// Benches `scene` and each variant (the scene with the variant's keys changed; every
/// key is checked as a scene file's would be, and named in the error).
pub fn compare(
    scene: &Scene,
    origin: &str,
    opts: &BenchOptions,
    variants: &[Vec<(String, String)>],
) -> Result<Comparison> {
    let mut scenes = Vec::new();
    for set in variants {
        let mut s = scene.clone();
        for (k, v) in set {
            s.set_param_str(k, v)
                .map_err(|e| anyhow::anyhow!("--compare {k}={v}: {e}"))?;
        }
        s.validate()
            .map_err(|e| anyhow::anyhow!("--compare {set:?}: {e}"))?;
        scenes.push(s);
    }
    let base = bench(scene, origin, opts)?;
    let mut out = Vec::new();
    for (set, s) in variants.iter().zip(&scenes) {
        let report = bench(s, origin, opts)?;
        out.push(Variant {
            set: set.iter().map(|(k, v)| format!("{k}={v}")).collect(),
            relative_cost: report.wall_s_per_sim_s / base.wall_s_per_sim_s,
            report,
        });
    }
    Ok(Comparison {
        base,
        variants: out,
    })
}

impl Comparison {
    /// The human-readable table.
    pub fn text(&self) -> String {
        let mut t = format!("{}\n\n", self.base.text());
        t += "| variant | grains | particle-steps/s | wall s per simulated s | cost vs the scene |\n";
        t += "| --- | --- | --- | --- | --- |\n";
        let row = |name: &str, r: &BenchReport, rel: f64| {
            format!(
                "| {name} | {} | {:.3e} | {:.3} | {:.2}x |\n",
                r.grains, r.particle_steps_per_s, r.wall_s_per_sim_s, rel
            )
        };
        t += &row("the scene as written", &self.base, 1.0);
        for v in &self.variants {
            t += &row(&v.set.join(", "), &v.report, v.relative_cost);
        }
        t
    }
}

impl BenchReport {
    /// The human-readable report.
    pub fn text(&self) -> String {
        let s = &self.stages;
        if self.model == "ndt" {
            return format!(
                "{} ({}D, model: ndt): {} implicit steps (mean {:.3e} s) covering {:.3} s \
                 simulated in {:.3} s wall: {:.4} wall s per simulated s ({:.0}x faster than \
                 real time); solver {:.3} s, output {:.3} s\npeak memory: {}",
                self.scene,
                self.dimension,
                self.steps,
                self.dt_s,
                self.steps as f64 * self.dt_s,
                self.wall_s,
                self.wall_s_per_sim_s,
                1.0 / self.wall_s_per_sim_s,
                s.integration,
                s.output,
                self.peak_memory_mib
                    .map_or("unknown".to_string(), |m| format!("{m:.1} MiB")),
            );
        }
        let total = s.neighbours + s.forces + s.integration + s.base + s.checks + s.output;
        let pct = |x: f64| 100.0 * x / total.max(1e-12);
        format!(
            "{} ({}D): {} grains ({} at the end), {} contacts, {} neighbour pairs\n\
             {} steps of {:.3e} s on {} thread(s) in {:.3} s wall: {:.3e} particle-steps/s, \
             {:.2} wall s per simulated s, {} neighbour rebuilds, {} near rebuilds \
             ({} near pairs)\n\
             stages: neighbours {:.1} %, forces {:.1} %, integration {:.1} %, base {:.1} %, \
             checks {:.1} %, output {:.1} %\n\
             peak memory: {}\n\
             pile: {} ({})",
            self.scene,
            self.dimension,
            self.grains,
            self.grains_at_end,
            self.contacts,
            self.neighbour_pairs,
            self.steps,
            self.dt_s,
            self.threads,
            self.wall_s,
            self.particle_steps_per_s,
            self.wall_s_per_sim_s,
            self.rebuilds,
            self.near_rebuilds,
            self.near_pairs,
            pct(s.neighbours),
            pct(s.forces),
            pct(s.integration),
            pct(s.base),
            pct(s.checks),
            pct(s.output),
            self.peak_memory_mib
                .map_or("unknown".to_string(), |m| format!("{m:.1} MiB")),
            self.pile_path,
            match (self.pile_cached, self.ramp_cached) {
                (_, true) => "cached, resumed after the ramp",
                (true, false) => "cached",
                (false, false) => "settled now",
            }
        ) + &self.comm.as_ref().map_or(String::new(), |c| {
            format!(
                "\nranks: {} (stages and pairs of rank 0): exchange {:.1} % of rank 0's \
                 steps; {:.0} bytes and {:.1} us of communication per step, {} repartitions",
                self.ranks,
                100.0 * s.exchange / (total + s.exchange).max(1e-12),
                c.bytes_per_step,
                c.s_per_step * 1e6,
                c.repartitions
            )
        })
    }
}
