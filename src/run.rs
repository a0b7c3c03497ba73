//! `heapflow sim`: runs a scene from its pile to the end of the vibration run and records
//! every output into a rosbag2 MCAP bag. A run that fails (blow-up) still finalizes the
//! bag with everything written before the failure, so it stays readable, and so does a
//! run stopped by Ctrl-C or SIGTERM ([`Interrupt`]).

use crate::dem::dim::Dim;
use crate::io::atomic::Replace;
use crate::io::bag::{BagPosition, BagSummary, BagWriter, TopicHandle};
use crate::io::msgs::{
    Clock, PointCloud2, ProfileScan, VelocityProfile, VibrationState, profile_points,
};
use crate::io::topics;
use crate::io::topics::SCENE_CUSTOM_DATA_KEY;
use crate::io::topics::TOPIC_QOS;
use crate::par::pool::in_pool;
use crate::scene::{Model, Scene};
use crate::tier::core::{Output, Progress, SimError, Start, Tier};
use crate::tier::dem::{SettleSaver, Simulation};
use crate::tier::ndt::ContinuumSim;
use crate::tier::select::{TierJob, tier_for};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};
use std::time::Instant;

/// Options of a run.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Worker threads (0: rayon's default, one per core).
    pub threads: usize,
    /// No progress bar.
    pub quiet: bool,
    /// Start from this saved pile instead of building one.
    pub load_pile: Option<PathBuf>,
    /// Save the settled pile here before vibrating.
    pub save_pile: Option<PathBuf>,
    /// Replace a file already at `save_pile` (`--force`); else it is refused before
    /// the run starts.
    pub overwrite: bool,
    /// [s] simulated time of the vibration run between checkpoints
    /// (`--checkpoint-every`, [`crate::io::checkpoint`]); `None`: no checkpoints.
    pub checkpoint_every_s: Option<f64>,
    /// Stop right after writing this checkpoint, leaving the bag as a kill would (no
    /// metadata.yaml, no MCAP footer): `--stop-after-checkpoint`, for tests.
    pub stop_after_checkpoint: Option<u64>,
    /// Ctrl-C/SIGTERM of the process (`heapflow sim`): once signalled, the run stops at
    /// the next output step and finalizes the bag ([`RunError::Interrupted`]).
    pub interrupt: Option<Arc<Interrupt>>,
}

/// A Ctrl-C or SIGTERM as a run sees it. Before the bag exists there is nothing to keep,
/// so the signal handler may end the process at once ([`Interrupt::signal`] says so);
/// once recording has started, the run stops at its next output step and finalizes the
/// bag (metadata.yaml and the MCAP summary), as `heapflow launch` does.
#[derive(Debug, Default)]
pub struct Interrupt {
    state: AtomicU8,
}

/// [`Interrupt`] states.
const PREPARING: u8 = 0;
const RECORDING: u8 = 1;
const EXITING: u8 = 2;
const STOP: u8 = 3;

impl Interrupt {
    /// Records a signal (call it from the handler). Returns true when no bag has been
    /// started, so the process may exit at once without losing anything; false when the
    /// run will stop and finalize its bag itself.
    pub fn signal(&self) -> bool {
        match self
            .state
            .compare_exchange(PREPARING, EXITING, Ordering::SeqCst, Ordering::SeqCst)
        {
            Ok(_) | Err(EXITING) => true,
            Err(_) => {
                self.state.store(STOP, Ordering::SeqCst);
                false
            }
        }
    }

    /// Marks the start of recording; false when a signal came first (the process is
    /// exiting: create nothing).
    fn start_recording(&self) -> bool {
        self.state
            .compare_exchange(PREPARING, RECORDING, Ordering::SeqCst, Ordering::SeqCst)
            .is_ok()
    }

    /// Whether the run has been asked to stop.
    fn stop_requested(&self) -> bool {
        self.state.load(Ordering::SeqCst) == STOP
    }
}

/// What a run did.
#[derive(Clone, Debug)]
pub struct RunReport {
    /// Dimension.
    pub dimension: u8,
    /// Wall time of preparing (settling the pile, or relaxing the continuum fill) [s].
    pub settle_wall_s: f64,
    /// Wall time of the vibration run [s].
    pub run_wall_s: f64,
    /// Bag contents.
    pub bag: BagSummary,
    /// The warnings printed before the run ([`crate::tier::warnings::scene_warnings`]).
    pub warnings: Vec<String>,
    /// What the tier itself did.
    pub tier: TierReport,
}

/// The tier's own account of a run.
#[derive(Clone, Debug)]
pub enum TierReport {
    /// The DEM.
    Dem(DemReport),
    /// The continuum tier (`model: ndt`).
    Ndt(ContinuumReport),
}

/// What a DEM run did.
#[derive(Clone, Debug)]
pub struct DemReport {
    /// Free grains at the start of the vibration run.
    pub grains_at_start: usize,
    /// Free grains at the end.
    pub grains_at_end: usize,
    /// Steps of the vibration run.
    pub steps: u64,
    /// Steps spent settling (0 when loaded or explicit).
    pub settle_steps: u64,
    /// Settling simulated time [s].
    pub settle_s: f64,
    /// Time step [s].
    pub dt_s: f64,
    /// Shortest collision time [s].
    pub t_col_s: f64,
    /// Particle-steps per second over the vibration run (free grains x steps / wall).
    pub particle_steps_per_s: f64,
    /// Stage timers of the whole run (settling included).
    pub timers: crate::dem::world::StageTimers,
}

impl RunReport {
    /// The DEM's account, when the run was a DEM run.
    pub fn dem(&self) -> Option<&DemReport> {
        match &self.tier {
            TierReport::Dem(d) => Some(d),
            TierReport::Ndt(_) => None,
        }
    }
    /// The continuum tier's account, when the run was `model: ndt`.
    pub fn continuum(&self) -> Option<&ContinuumReport> {
        match &self.tier {
            TierReport::Ndt(c) => Some(c),
            TierReport::Dem(_) => None,
        }
    }
}

/// What a `model: ndt` run did.
#[derive(Clone, Debug)]
pub struct ContinuumReport {
    /// [1] c and mu used.
    pub c: f64,
    /// [1] mu used.
    pub mu: f64,
    /// Finite-volume cells.
    pub cells: usize,
    /// Implicit steps of the vibration run, and steps retried with half the step.
    pub steps: u64,
    /// Steps retried with half the step.
    pub retries: u64,
    /// Newton iterations over all steps (relaxing included).
    pub newton_iterations: u64,
    /// Volumes (m^2 planar, m^3 per radian axisymmetric): as filled, after relaxing,
    /// at the end, over the rim during the run, and the balance drift
    /// |filled - (end + all outflow - clamped)| / filled.
    pub volume_filled: f64,
    /// After relaxing the fill.
    pub volume_relaxed: f64,
    /// At the end.
    pub volume_end: f64,
    /// Over the rim during the vibration run.
    pub outflow_run: f64,
    /// Relative balance error over the whole life of the pile [1].
    pub balance_drift: f64,
    /// [s] wall time of the run per simulated second.
    pub wall_s_per_sim_s: f64,
}

/// Error of a run; when the bag was written up to the failure, it says so.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Scene, pile or numerics.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The failure happened during the run; the bag holds everything before it.
    #[error(
        "{error}\nthe bag {bag} was finalized with the {messages} messages written before the failure"
    )]
    Partial {
        /// The failure.
        error: Box<SimError>,
        /// Bag directory.
        bag: String,
        /// Messages in it.
        messages: u64,
    },
    /// Writing the bag failed.
    #[error(transparent)]
    Bag(#[from] crate::io::bag::BagError),
    /// The thread pool could not be built.
    #[error(transparent)]
    Threads(#[from] crate::par::pool::PoolError),
    /// The output directory cannot take a bag.
    #[error("{0}")]
    Output(String),
    /// A checkpoint could not be written or read.
    #[error(transparent)]
    Checkpoint(#[from] crate::io::checkpoint::CheckpointError),
    /// A run cannot be resumed (finished, another scene, another tier).
    #[error("{0}")]
    Resume(String),
    /// The run stopped after a checkpoint, as `--stop-after-checkpoint` asked.
    #[error(
        "stopped after checkpoint {index} as --stop-after-checkpoint asked; the bag {bag} \
         is unfinished: continue it with `heapflow sim --resume {bag}`"
    )]
    Stopped {
        /// The checkpoint's number.
        index: u64,
        /// Bag directory.
        bag: String,
    },
    /// A pile's settling stopped after a checkpoint, as `--stop-after-checkpoint` asked.
    #[error(
        "stopped after settling checkpoint {index} as --stop-after-checkpoint asked; the \
         pile {pile} is not written yet: continue it with `heapflow pile --resume {pile}`"
    )]
    SettlingStopped {
        /// The checkpoint's number.
        index: u64,
        /// The pile file.
        pile: String,
    },
    /// Ctrl-C or SIGTERM ([`Interrupt`]) stopped the run; the bag was finalized.
    #[error(
        "interrupted at t = {t_s:.3} s of {total_s:.3} s: the bag {bag} was finalized with \
         {messages} messages ({bytes} bytes)"
    )]
    Interrupted {
        /// Bag directory.
        bag: String,
        /// [1] messages in it.
        messages: u64,
        /// [bytes] size of its MCAP file.
        bytes: u64,
        /// [s] bag time reached.
        t_s: f64,
        /// [s] bag time the run would have reached (ramp plus duration).
        total_s: f64,
    },
    /// Ctrl-C or SIGTERM came before the bag was created: nothing was written.
    #[error("interrupted before the run started: no bag was written")]
    InterruptedBeforeBag,
}

/// The checkpoints of a run as it goes.
#[derive(Clone, Debug)]
struct Checkpointing {
    /// [s] simulated time between checkpoints.
    every_s: f64,
    /// Checkpoints written so far (by this run and those it resumes).
    done: u64,
    /// Stop after this checkpoint.
    stop_after: Option<u64>,
    /// Free grains at the start of the vibration run.
    grains_at_start: u64,
}

/// The progress bar on stderr (none when quiet). A clone shows on the same bar.
#[derive(Clone)]
pub(crate) struct Bar {
    bar: Option<ProgressBar>,
    phase: &'static str,
}

impl Bar {
    pub(crate) fn new(quiet: bool) -> Bar {
        let bar = (!quiet).then(|| {
            let b = ProgressBar::new(1000);
            b.set_style(
                ProgressStyle::with_template("{prefix:>8} [{bar:30}] {msg} (wall {elapsed})")
                    .unwrap()
                    .progress_chars("=> "),
            );
            b
        });
        Bar { bar, phase: "" }
    }
    fn set(&mut self, phase: &'static str, frac: f64, msg: String) {
        if let Some(b) = &self.bar {
            if self.phase != phase {
                b.set_prefix(phase);
                b.reset_elapsed();
                self.phase = phase;
            }
            b.set_position((frac.clamp(0.0, 1.0) * 1000.0) as u64);
            b.set_message(msg);
        }
    }
    /// Prints a note on stderr, above the bar when one is shown.
    pub(crate) fn note(&self, msg: &str) {
        match &self.bar {
            Some(b) => b.suspend(|| eprintln!("note: {msg}")),
            None => eprintln!("note: {msg}"),
        }
    }
    /// Prints a warning on stderr, above the bar when one is shown.
    pub(crate) fn warn(&self, msg: &str) {
        match &self.bar {
            Some(b) => b.suspend(|| eprintln!("warning: {msg}")),
            None => eprintln!("warning: {msg}"),
        }
    }
    pub(crate) fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// [`Progress`] shown on a [`Bar`].
pub(crate) struct BarProgress<'a> {
    bar: &'a mut Bar,
    start: Instant,
}

impl<'a> BarProgress<'a> {
    pub(crate) fn new(bar: &'a mut Bar) -> Self {
        BarProgress {
            bar,
            start: Instant::now(),
        }
    }
}

impl Progress for BarProgress<'_> {
    fn settling(&mut self, t: f64, ke: f64, max_s: f64) {
        self.bar.set(
            "settling",
            t / max_s,
            format!("t = {t:.3} s, KE/grain = {ke:.2e} m g d"),
        );
    }
    fn running(&mut self, t: f64, total: f64) {
        let wall = self.start.elapsed().as_secs_f64();
        self.bar.set(
            "vibrating",
            t / total,
            format!(
                "t = {t:.3} / {total:.3} s sim, {:.2} s sim per s wall",
                t / wall.max(1e-9)
            ),
        );
    }
}

/// Runs `scene` and writes the bag into `out` (which must not exist or be empty).
pub fn run_to_bag(scene: &Scene, out: &Path, opts: &RunOptions) -> Result<RunReport, RunError> {
    struct Job<'a>(&'a Scene, &'a Path, &'a RunOptions);
    impl TierJob for Job<'_> {
        type Output = Result<RunReport, RunError>;
        fn dem<D: Dim>(self) -> Self::Output {
            run_dim::<D>(self.0, self.1, self.2)
        }
        fn ndt(self) -> Self::Output {
            run_ndt(self.0, self.1, self.2)
        }
    }
    in_pool(opts.threads, || tier_for(scene, Job(scene, out, opts)))?
}

struct Topics {
    profile: TopicHandle<ProfileScan>,
    vibration: TopicHandle<VibrationState>,
    clock: TopicHandle<Clock>,
    grains: Option<TopicHandle<PointCloud2>>,
    velocity_profile: Option<TopicHandle<VelocityProfile>>,
    points: Option<TopicHandle<PointCloud2>>,
}

/// Refuses an output directory that exists and is not empty, before any work is done.
pub fn check_output_dir(out: &Path) -> Result<(), RunError> {
    match std::fs::read_dir(out) {
        Ok(entries) => {
            let mut entries = entries;
            if entries.next().is_some() {
                return Err(RunError::Output(format!(
                    "bag directory {} already exists and is not empty; choose a new --out",
                    out.display()
                )));
            }
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(RunError::Output(format!(
            "bag directory {}: {e}",
            out.display()
        ))),
    }
}

fn run_dim<D: Dim>(scene: &Scene, out: &Path, opts: &RunOptions) -> Result<RunReport, RunError> {
    // A bad output directory should fail before minutes of settling, but the bag is
    // only created once the scene has been accepted and the pile is ready, so a refused
    // run leaves nothing behind. Under mpirun only rank 0 writes.
    if crate::ranks::is_root() {
        check_output_dir(out)?;
        if let Some(p) = &opts.save_pile {
            check_pile_target(p, opts.overwrite)?;
        }
    }
    let mut ck = checkpointing(opts, 0, 0)?;
    let mut bar = Bar::new(opts.quiet);
    let t_settle = Instant::now();
    let start = Start::from_pile(opts.load_pile.as_deref());
    let sim = {
        let mut prog = BarProgress::new(&mut bar);
        Simulation::<D>::prepare(scene, start, &mut prog)?
    };
    let settle_wall_s = t_settle.elapsed().as_secs_f64();
    for w in &sim.warnings {
        bar.warn(w);
    }
    if let Some(p) = &opts.save_pile {
        sim.save_pile(p, replace(opts.overwrite))?;
    }
    if let Some(c) = &mut ck {
        c.grains_at_start = sim.grains_on_disk() as u64;
    }
    let interrupt = opts.interrupt.as_deref();
    let report = finish_dem(sim, scene, out, &mut bar, ck, None, interrupt)?;
    Ok(RunReport {
        settle_wall_s,
        ..report
    })
}

/// The checkpoints `opts` ask for, after `done` of them.
fn checkpointing(
    opts: &RunOptions,
    done: u64,
    grains_at_start: u64,
) -> Result<Option<Checkpointing>, RunError> {
    let Some(every_s) = opts.checkpoint_every_s else {
        return Ok(None);
    };
    if !(every_s.is_finite() && every_s > 0.0) {
        return Err(RunError::Output(format!(
            "--checkpoint-every must be a positive number of seconds, got {every_s}"
        )));
    }
    Ok(Some(Checkpointing {
        every_s,
        done,
        stop_after: opts.stop_after_checkpoint,
        grains_at_start,
    }))
}

/// Runs a prepared (or resumed) DEM simulation into its bag and reports.
fn finish_dem<D: Dim>(
    mut sim: Simulation<D>,
    scene: &Scene,
    out: &Path,
    bar: &mut Bar,
    ck: Option<Checkpointing>,
    resume: Option<&BagPosition>,
    interrupt: Option<&Interrupt>,
) -> Result<RunReport, RunError> {
    let on_disk = sim.grains_on_disk();
    let grains_at_start = ck.as_ref().map_or(on_disk, |c| c.grains_at_start as usize);
    let steps_before = sim.run_steps();
    let (summary, run_wall_s) = if sim.is_root() {
        record(&mut sim, scene, out, bar, ck, resume, interrupt)?
    } else {
        follow(&mut sim, out, ck)?
    };
    let grains_at_end = sim.grains_on_disk();
    let steps = sim.run_steps();
    let settled = sim.settled;
    Ok(RunReport {
        dimension: scene.dimension,
        // The caller's (settling or resuming happened before).
        settle_wall_s: 0.0,
        run_wall_s,
        bag: summary,
        warnings: sim.warnings.clone(),
        tier: TierReport::Dem(DemReport {
            grains_at_start,
            grains_at_end,
            steps,
            settle_steps: settled.map_or(0, |s| s.steps),
            settle_s: settled.map_or(0.0, |s| s.time * sim.units.time_s),
            dt_s: sim.world.dt * sim.units.time_s,
            t_col_s: sim.step.t_col_min * sim.units.time_s,
            particle_steps_per_s: (grains_at_start + grains_at_end) as f64
                * 0.5
                * (steps - steps_before) as f64
                / run_wall_s.max(1e-9),
            timers: sim.world.timers,
        }),
    })
}

/// Continues the run whose bag directory is `dir` from its last checkpoint
/// (`heapflow sim --resume DIR`) and returns its scene and report: the scene is the
/// checkpoint's (`scene`, when given,
/// must be the same), the bag is cut back to the checkpoint and continued, and the run
/// goes on checkpointing at the same interval. Refuses a finished run, a damaged
/// checkpoint or one of another heapflow version, naming the file and the reason.
pub fn resume_run(
    dir: &Path,
    scene: Option<&Scene>,
    opts: &RunOptions,
) -> Result<(Scene, RunReport), RunError> {
    use crate::io::checkpoint;
    let meta = dir.join(crate::io::bag::METADATA_FILE);
    if meta.exists() {
        return Err(RunError::Resume(format!(
            "{} holds a finished bag ({} is written when a run ends): there is nothing to \
             resume",
            dir.display(),
            meta.display()
        )));
    }
    let path = checkpoint::path_in(dir);
    let ck = checkpoint::read(dir)?;
    let saved = Scene::from_yaml_str(&ck.scene_yaml, &path.display().to_string())
        .map_err(SimError::from)?;
    if let Some(given) = scene
        && given.to_yaml() != ck.scene_yaml
    {
        let theirs: Vec<(String, String)> = saved
            .params()
            .into_iter()
            .map(|(k, v)| (k, v.to_string()))
            .collect();
        let ours: Vec<(String, String)> = given
            .params()
            .into_iter()
            .map(|(k, v)| (k, v.to_string()))
            .collect();
        let diff = ours
            .iter()
            .find(|o| !theirs.contains(o))
            .map(|(k, v)| {
                let t = theirs
                    .iter()
                    .find(|(tk, _)| tk == k)
                    .map_or("(absent)".to_string(), |(_, tv)| tv.clone());
                format!("scene key `{k}` = {v} here, {t} in the checkpoint's run")
            })
            .unwrap_or_else(|| "the scenes differ".to_string());
        return Err(RunError::Resume(format!(
            "checkpoint {}: made for another scene ({diff}); resume without a scene \
             argument (the checkpoint holds the run's) or with the run's own",
            path.display()
        )));
    }
    if opts.load_pile.is_some() || opts.save_pile.is_some() || opts.checkpoint_every_s.is_some() {
        return Err(RunError::Resume(
            "--resume takes the state and the checkpoint interval from the checkpoint; \
             --pile, --save-pile and --checkpoint-every do not apply"
                .to_string(),
        ));
    }
    struct Job<'a>(
        &'a Scene,
        &'a Path,
        &'a RunOptions,
        &'a checkpoint::Checkpoint,
        &'a Path,
    );
    impl TierJob for Job<'_> {
        type Output = Result<RunReport, RunError>;
        fn dem<D: Dim>(self) -> Self::Output {
            let Job(scene, dir, opts, ck, path) = self;
            let t0 = Instant::now();
            let sim = Simulation::<D>::resume(scene, &ck.tier)
                .map_err(|e| RunError::Resume(format!("checkpoint {}: {e}", path.display())))?;
            let mut bar = Bar::new(opts.quiet);
            let c = Checkpointing {
                every_s: ck.every_s,
                done: ck.index,
                stop_after: opts.stop_after_checkpoint,
                grains_at_start: ck.grains_at_start,
            };
            let wall = t0.elapsed().as_secs_f64();
            let interrupt = opts.interrupt.as_deref();
            let report = finish_dem(sim, scene, dir, &mut bar, Some(c), Some(&ck.bag), interrupt)?;
            Ok(RunReport {
                settle_wall_s: wall,
                ..report
            })
        }
        fn ndt(self) -> Self::Output {
            Err(RunError::Resume(format!(
                "checkpoint {}: its scene is model: ndt, which has no checkpoints",
                self.4.display()
            )))
        }
    }
    let report = in_pool(opts.threads, || {
        tier_for(&saved, Job(&saved, dir, opts, &ck, &path))
    })??;
    Ok((saved, report))
}

/// Records a prepared simulation of `scene` into a new bag at `out` until it is
/// finished. Returns the bag's summary and the wall time of the run [s]; a failure of
/// the simulation finalizes the bag and says so ([`RunError::Partial`]).
///
/// With `ck`, a checkpoint is written at the first output step at or after each
/// multiple of `ck.every_s` of bag time ([`crate::io::checkpoint`]); with `resume`, the
/// bag in `out` is cut back to that position and continued ([`BagWriter::reopen`]).
fn record(
    sim: &mut dyn Tier,
    scene: &Scene,
    out: &Path,
    bar: &mut Bar,
    mut ck: Option<Checkpointing>,
    resume: Option<&BagPosition>,
    interrupt: Option<&Interrupt>,
) -> Result<(BagSummary, f64), RunError> {
    if interrupt.is_some_and(|i| !i.start_recording()) {
        return Err(RunError::InterruptedBeforeBag);
    }
    let mut bag = match resume {
        Some(pos) => BagWriter::reopen(out, pos)?,
        None => BagWriter::create(out)?,
    };
    bag.set_custom_data(SCENE_CUSTOM_DATA_KEY, &scene.to_yaml())?;
    let topics = Topics {
        profile: bag.add_topic(topics::PROFILE, TOPIC_QOS)?,
        vibration: bag.add_topic(topics::VIBRATION, TOPIC_QOS)?,
        clock: bag.add_topic(topics::CLOCK, TOPIC_QOS)?,
        grains: if scene.grains_topic_rate_hz > 0.0 {
            Some(bag.add_topic(topics::GRAINS, TOPIC_QOS)?)
        } else {
            None
        },
        velocity_profile: if scene.velocity_profile_enabled() {
            Some(bag.add_topic(topics::VELOCITY_PROFILE, TOPIC_QOS)?)
        } else {
            None
        },
        points: if scene.profiler.points {
            Some(bag.add_topic(topics::PROFILE_POINTS, TOPIC_QOS)?)
        } else {
            None
        },
    };
    bag.replay()?;
    let total_s = scene.vibration.ramp_s + scene.duration_s;
    let t_run = Instant::now();
    let mut prog = BarProgress::new(bar);
    let mut last_report = Instant::now();
    let mut interrupted = false;
    let result: Result<(), RunError> = loop {
        if interrupt.is_some_and(Interrupt::stop_requested) {
            interrupted = true;
            break Ok(());
        }
        let outs = match sim.advance() {
            Ok(o) => o,
            Err(e) => break Err(RunError::Sim(e)),
        };
        if outs.is_empty() && sim.finished() {
            break Ok(());
        }
        let mut w = || -> Result<(), crate::io::bag::BagError> {
            for o in &outs {
                match o {
                    Output::Profile(m) => {
                        let t = m.header.stamp.to_nanos() as u64;
                        bag.write(&topics.profile, t, m)?;
                        if let Some(p) = &topics.points {
                            bag.write(p, t, &profile_points(m))?
                        }
                    }
                    Output::Vibration(m) => {
                        bag.write(&topics.vibration, m.header.stamp.to_nanos() as u64, m)?
                    }
                    Output::Clock(m) => bag.write(&topics.clock, m.clock.to_nanos() as u64, m)?,
                    Output::Grains(m) => {
                        if let Some(t) = &topics.grains {
                            bag.write(t, m.header.stamp.to_nanos() as u64, m)?
                        }
                    }
                    Output::VelocityProfile(m) => {
                        if let Some(t) = &topics.velocity_profile {
                            bag.write(t, m.header.stamp.to_nanos() as u64, m)?
                        }
                    }
                }
            }
            Ok(())
        };
        if let Err(e) = w() {
            break Err(RunError::Bag(e));
        }
        if let Some(c) = &mut ck
            && !sim.finished()
            && sim.bag_time_s() >= (c.done + 1) as f64 * c.every_s
        {
            let t0 = Instant::now();
            match write_checkpoint(&mut bag, sim, scene, out, c) {
                Err(e) => break Err(e),
                Ok(bytes) => prog.bar.note(&format!(
                    "checkpoint {} at t = {:.3} s: {bytes} bytes in {:.1} ms",
                    c.done,
                    sim.bag_time_s(),
                    t0.elapsed().as_secs_f64() * 1e3
                )),
            }
            if c.stop_after == Some(c.done) {
                prog.bar.finish();
                bag.abandon()?;
                return Err(RunError::Stopped {
                    index: c.done,
                    bag: out.display().to_string(),
                });
            }
        }
        if last_report.elapsed().as_millis() > 100 {
            prog.running(sim.bag_time_s(), total_s);
            last_report = Instant::now();
        }
    };
    prog.bar.finish();
    let run_wall_s = t_run.elapsed().as_secs_f64();
    let summary = bag.finish()?;
    if ck.is_some() {
        // The bag is finished (an interrupted one too: metadata.yaml marks it so), and a
        // resume has nothing left to do.
        let path = crate::io::checkpoint::path_in(out);
        match std::fs::remove_file(&path) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                return Err(RunError::Output(format!("{}: {e}", path.display())));
            }
            _ => {}
        }
    }
    match result {
        Err(RunError::Sim(error)) => {
            return Err(RunError::Partial {
                error: Box::new(error),
                bag: out.display().to_string(),
                messages: summary.message_count,
            });
        }
        Err(e) => return Err(e),
        Ok(()) if interrupted => {
            return Err(RunError::Interrupted {
                bag: out.display().to_string(),
                messages: summary.message_count,
                bytes: std::fs::metadata(&summary.mcap_path).map_or(0, |m| m.len()),
                t_s: sim.bag_time_s(),
                total_s,
            });
        }
        Ok(()) => {}
    }
    Ok((summary, run_wall_s))
}

/// A rank other than 0 under mpirun: takes its part in every step, gather and
/// checkpoint of rank 0's [`record`], and writes nothing. Returns an empty summary of
/// the bag that rank 0 writes at `out`, and the run's wall time [s].
fn follow<D: Dim>(
    sim: &mut Simulation<D>,
    out: &Path,
    mut ck: Option<Checkpointing>,
) -> Result<(BagSummary, f64), RunError> {
    let t_run = Instant::now();
    while !sim.finished() {
        sim.advance().map_err(RunError::Sim)?;
        if let Some(c) = &mut ck
            && !sim.finished()
            && sim.bag_time_s() >= (c.done + 1) as f64 * c.every_s
        {
            // Rank 0 writes the gathered state; this rank sends its share.
            let _ = sim.encode_state();
            c.done += 1;
            if c.stop_after == Some(c.done) {
                return Err(RunError::Stopped {
                    index: c.done,
                    bag: out.display().to_string(),
                });
            }
        }
    }
    let summary = BagSummary {
        dir: out.to_path_buf(),
        mcap_path: out.to_path_buf(),
        message_count: 0,
        starting_time_ns: 0,
        duration_ns: 0,
        topics: Vec::new(),
    };
    Ok((summary, t_run.elapsed().as_secs_f64()))
}

/// Writes checkpoint number `c.done + 1`: the bag made durable up to now, then the
/// state beside it, atomically. Returns the checkpoint's size [bytes].
fn write_checkpoint(
    bag: &mut BagWriter,
    sim: &dyn Tier,
    scene: &Scene,
    out: &Path,
    c: &mut Checkpointing,
) -> Result<usize, RunError> {
    let tier = sim.encode_state().ok_or_else(|| {
        RunError::Output("--checkpoint-every: this tier has no checkpoints".to_string())
    })?;
    let position = bag.checkpoint()?;
    let ck = crate::io::checkpoint::Checkpoint {
        heapflow_version: env!("CARGO_PKG_VERSION").to_string(),
        scene_yaml: scene.to_yaml(),
        every_s: c.every_s,
        index: c.done + 1,
        grains_at_start: c.grains_at_start,
        bag: position,
        tier,
    };
    let bytes = crate::io::checkpoint::write(out, &ck)?;
    c.done += 1;
    Ok(bytes)
}

/// Runs a `model: ndt` scene into a bag.
fn run_ndt(scene: &Scene, out: &Path, opts: &RunOptions) -> Result<RunReport, RunError> {
    check_output_dir(out)?;
    if opts.checkpoint_every_s.is_some() {
        return Err(RunError::Output(
            "--checkpoint-every: checkpoints are DEM-only (model: dem); model: ndt runs \
             cannot be checkpointed or resumed"
                .to_string(),
        ));
    }
    if opts.load_pile.is_some() || opts.save_pile.is_some() {
        return Err(RunError::Output(
            "--pile / --save-pile: model: ndt has no grain pile to load or save (its heap \
             is the scene's fill surface, relaxed)"
                .to_string(),
        ));
    }
    let mut bar = Bar::new(opts.quiet);
    let t_prep = Instant::now();
    let mut sim = ContinuumSim::prepare(scene)?;
    let settle_wall_s = t_prep.elapsed().as_secs_f64();
    for n in &sim.notes {
        bar.note(n);
    }
    for w in &sim.warnings {
        bar.warn(w);
    }
    let volume_relaxed = sim.pile.volume();
    let outflow0 = sim.pile.outflow;
    let interrupt = opts.interrupt.as_deref();
    let (summary, run_wall_s) = record(&mut sim, scene, out, &mut bar, None, None, interrupt)?;
    let p = &sim.pile;
    let sim_s = sim.bag_time_s();
    Ok(RunReport {
        dimension: scene.dimension,
        settle_wall_s,
        run_wall_s,
        bag: summary,
        warnings: sim.warnings.clone(),
        tier: TierReport::Ndt(ContinuumReport {
            c: sim.choice.c,
            mu: sim.choice.mu,
            cells: p.h.len(),
            steps: p.steps,
            retries: p.retries,
            newton_iterations: p.newton_iterations,
            volume_filled: sim.volume_filled,
            volume_relaxed,
            volume_end: p.volume(),
            outflow_run: p.outflow - outflow0,
            balance_drift: (p.balance() - sim.volume_filled).abs() / sim.volume_filled,
            wall_s_per_sim_s: run_wall_s / sim_s.max(1e-12),
        }),
    })
}

/// [bytes] `MemAvailable` of /proc/meminfo: what the machine can give a new run
/// without swapping; `None` where it cannot be read (not Linux).
pub fn mem_available() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024.0)
}

/// Refuses `scene` when building its world ([`crate::tier::dem::footprint`]) would
/// take more memory than the machine has available, naming the estimate and the key
/// that sets it, unless `force`. Returns the estimate.
pub fn check_memory(scene: &Scene, force: bool) -> Result<crate::tier::dem::Footprint, RunError> {
    let f = crate::tier::dem::footprint(scene);
    let Some(avail) = mem_available() else {
        return Ok(f);
    };
    if f.bytes > avail && !force {
        let value = match f.key {
            "grains" => format!("{} grains", scene.grains.as_ref().map_or(0, |g| g.len())),
            "pile.fill_radius_mm" => format!("{} mm", scene.fill_radius_mm()),
            _ => format!("{} mm", scene.base.radius_mm),
        };
        return Err(RunError::Output(format!(
            "scene key `{}` = {value} ({}D, grain.diameter_mm = {}) makes about {:.2e} grains, \
             an estimated {:.1} GB to build and run; this machine has {:.1} GB available \
             (MemAvailable); choose a smaller `{}`, or pass --force to try anyway",
            f.key,
            scene.dimension,
            scene.grain.diameter_mm,
            f.grains,
            f.bytes / 1e9,
            avail / 1e9,
            f.key
        )));
    }
    Ok(f)
}

/// How `heapflow pile` saves its settling as it goes.
#[derive(Clone, Copy, Debug, Default)]
pub struct PileCheckpoints {
    /// [s] simulated settling time between checkpoints (`--checkpoint-every`); `None`:
    /// none.
    pub every_s: Option<f64>,
    /// For tests: stop right after writing checkpoint N, as a kill would.
    pub stop_after: Option<u64>,
}

/// Builds and settles the scene's pile and saves it to `out`, checkpointing the settling
/// to `OUT.settling` as `ck` asks. Returns (grains, settling time [s]).
pub fn build_pile(
    scene: &Scene,
    out: &Path,
    threads: usize,
    quiet: bool,
    overwrite: bool,
    ck: PileCheckpoints,
) -> Result<(usize, f64), RunError> {
    struct Job<'a>(&'a Scene, &'a Path, bool, bool, PileCheckpoints);
    impl TierJob for Job<'_> {
        type Output = Result<(usize, f64), RunError>;
        fn dem<D: Dim>(self) -> Self::Output {
            build_pile_dim::<D>(self.0, self.1, self.2, self.3, self.4, None)
        }
        fn ndt(self) -> Self::Output {
            unreachable!("the pile is built on the scene as model: dem")
        }
    }
    // A pile is the DEM's, whatever tier the scene file names: the grains it describes.
    let mut dem = scene.clone();
    if dem.model() == Model::Ndt {
        dem.set_param_str("model", "dem").map_err(SimError::from)?;
    }
    if let Some(every) = ck.every_s
        && !(every.is_finite() && every > 0.0)
    {
        return Err(RunError::Output(format!(
            "--checkpoint-every must be a positive number of seconds, got {every}"
        )));
    }
    let settling = crate::io::checkpoint::settling_path(out);
    if ck.every_s.is_some() && settling.exists() && !overwrite {
        return Err(RunError::Output(format!(
            "{} holds an unfinished settling of this pile: continue it with `heapflow pile \
             --resume {}`, or start afresh with --force",
            settling.display(),
            out.display()
        )));
    }
    in_pool(threads, || {
        tier_for(&dem, Job(&dem, out, quiet, overwrite, ck))
    })?
}

/// Continues the settling saved beside the pile file `pile` (`heapflow pile --resume`)
/// and saves the pile there. The scene and the interval are the checkpoint's. Returns
/// (scene, grains, settling time [s]).
pub fn resume_pile(
    pile: &Path,
    threads: usize,
    quiet: bool,
    stop_after: Option<u64>,
) -> Result<(Scene, usize, f64), RunError> {
    use crate::io::checkpoint;
    let path = checkpoint::settling_path(pile);
    if !path.exists() {
        return Err(RunError::Resume(if pile.exists() {
            format!(
                "{} is a finished pile ({} is absent): there is nothing to resume",
                pile.display(),
                path.display()
            )
        } else {
            format!(
                "no settling checkpoint {} (`heapflow pile --out {} --checkpoint-every S` \
                 writes it): there is nothing to resume",
                path.display(),
                pile.display()
            )
        }));
    }
    let c = checkpoint::read_at(&path)?;
    let scene =
        Scene::from_yaml_str(&c.scene_yaml, &path.display().to_string()).map_err(SimError::from)?;
    struct Job<'a>(
        &'a Scene,
        &'a Path,
        bool,
        PileCheckpoints,
        checkpoint::Checkpoint,
    );
    impl TierJob for Job<'_> {
        type Output = Result<(usize, f64), RunError>;
        fn dem<D: Dim>(self) -> Self::Output {
            build_pile_dim::<D>(self.0, self.1, self.2, true, self.3, Some(self.4))
        }
        fn ndt(self) -> Self::Output {
            unreachable!("a settling checkpoint holds a model: dem scene")
        }
    }
    let ck = PileCheckpoints {
        every_s: Some(c.every_s),
        stop_after,
    };
    let (n, t) = in_pool(threads, || {
        tier_for(&scene, Job(&scene, pile, quiet, ck, c))
    })??;
    Ok((scene, n, t))
}

/// Saves a settling to `OUT.settling` every `every_s` (the [`SettleSaver`] of
/// `heapflow pile`).
struct PileSaver {
    path: PathBuf,
    scene_yaml: String,
    every_s: f64,
    done: u64,
    stop_after: Option<u64>,
    /// [m g d] the scene's `pile.settle_ke`, for the notes.
    settle_ke: f64,
    /// For its notes.
    bar: Bar,
}

impl SettleSaver for PileSaver {
    fn every_s(&self) -> f64 {
        self.every_s
    }
    fn save(&mut self, state: Vec<u8>, settled_s: f64, ke: f64) -> Result<bool, SimError> {
        let t0 = Instant::now();
        let c = crate::io::checkpoint::Checkpoint {
            heapflow_version: env!("CARGO_PKG_VERSION").into(),
            scene_yaml: self.scene_yaml.clone(),
            every_s: self.every_s,
            index: self.done + 1,
            grains_at_start: 0,
            bag: BagPosition::default(),
            tier: state,
        };
        let bytes = crate::io::checkpoint::write_at(&self.path, &c)
            .map_err(|e| SimError::State(e.to_string()))?;
        self.done += 1;
        self.bar.note(&format!(
            "settling checkpoint {} at t = {settled_s:.3} s, KE/grain = {ke:.2e} m g d \
             (settled below {:.0e}): {bytes} bytes in {:.1} ms",
            self.done,
            self.settle_ke,
            t0.elapsed().as_secs_f64() * 1e3
        ));
        Ok(self.stop_after != Some(self.done))
    }
}

/// [`Replace`] for an output the user named: replaced only with `--force`.
fn replace(overwrite: bool) -> Replace {
    if overwrite {
        Replace::Allow
    } else {
        Replace::Refuse
    }
}

/// Refuses, before settling, a pile output that would be refused after it.
fn check_pile_target(path: &Path, overwrite: bool) -> Result<(), RunError> {
    crate::io::atomic::check_target(path, replace(overwrite))
        .map_err(|e| RunError::Output(format!("pile file {}: {e}", path.display())))
}

fn build_pile_dim<D: Dim>(
    scene: &Scene,
    out: &Path,
    quiet: bool,
    overwrite: bool,
    ck: PileCheckpoints,
    resume: Option<crate::io::checkpoint::Checkpoint>,
) -> Result<(usize, f64), RunError> {
    check_pile_target(out, overwrite)?;
    let mut bar = Bar::new(quiet);
    let settling = crate::io::checkpoint::settling_path(out);
    let sim = match ck.every_s {
        None => {
            let mut prog = BarProgress::new(&mut bar);
            Simulation::<D>::prepare(scene, Start::Build, &mut prog)?
        }
        Some(every_s) => {
            let done = resume.as_ref().map_or(0, |c| c.index);
            let mut saver = PileSaver {
                path: settling.clone(),
                scene_yaml: scene.to_yaml(),
                every_s,
                done,
                stop_after: ck.stop_after,
                settle_ke: scene.pile.settle_ke,
                bar: bar.clone(),
            };
            let mut prog = BarProgress::new(&mut bar);
            let sim = match &resume {
                None => Simulation::<D>::build_settling(scene, &mut saver, &mut prog)?,
                Some(c) => {
                    Simulation::<D>::continue_settling(scene, &c.tier, &mut saver, &mut prog)?
                }
            };
            let done = saver.done;
            match sim {
                Some(sim) => sim,
                None => {
                    bar.finish();
                    return Err(RunError::SettlingStopped {
                        index: done,
                        pile: out.display().to_string(),
                    });
                }
            }
        }
    };
    bar.finish();
    sim.save_pile(out, replace(overwrite || resume.is_some()))?;
    if ck.every_s.is_some() {
        match std::fs::remove_file(&settling) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                return Err(RunError::Output(format!("{}: {e}", settling.display())));
            }
            _ => {}
        }
    }
    let t = sim.settled.map_or(0.0, |s| s.time * sim.units.time_s);
    Ok((sim.world.grains.n_free(), t))
}
