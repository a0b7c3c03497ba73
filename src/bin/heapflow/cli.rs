//! The command line's grammar (clap): every subcommand, its arguments and their help.

use clap::{Parser, Subcommand, ValueEnum};
use heapflow::analysis::{FluxForm, Geometry, TimeSampling};
use heapflow::studies::analyze::Protocol;
use heapflow::studies::compare_tiers::NdtStart;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "heapflow",
    version,
    about = "DEM digital twin of a granular heap relaxing on a vibrated disk"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[derive(Subcommand)]
pub enum Command {
    /// Run a scene (build and settle its pile, vibrate) and record a rosbag2 MCAP bag.
    #[command(
        after_help = "Ctrl-C or SIGTERM stops the run at its next output step, \
                            finalizes the bag (metadata.yaml, MCAP summary), says how \
                            much it holds and exits 130."
    )]
    Sim(SimArgs),
    /// Build and settle a scene's pile and save it for later runs (`sim --pile`).
    #[command(
        allow_negative_numbers = true,
        after_help = "With --checkpoint-every S the settling is saved to OUT.settling every \
                      S s of simulated settling (atomically, so a kill leaves the last one); \
                      `heapflow pile --resume OUT` continues it from there, bit for bit, and \
                      removes OUT.settling once OUT is written."
    )]
    Pile {
        /// Scene file (YAML, ROS 2 parameter-file form); default: the embedded default.
        #[arg(conflicts_with = "resume")]
        scene: Option<PathBuf>,
        /// Where to write the pile.
        #[arg(long, required_unless_present = "resume", conflicts_with = "resume")]
        out: Option<PathBuf>,
        /// Override the scene's seed.
        #[arg(long, conflicts_with = "resume")]
        seed: Option<u64>,
        /// Save the settling every SECS seconds of simulated settling to OUT.settling.
        #[arg(long, value_name = "SECS", conflicts_with = "resume")]
        checkpoint_every: Option<f64>,
        /// Continue the settling saved beside this pile file (PILE.settling) with its
        /// scene and interval, and write the pile.
        #[arg(long, value_name = "PILE")]
        resume: Option<PathBuf>,
        /// For tests: stop right after writing settling checkpoint N, as a kill would.
        #[arg(long, value_name = "N", hide = true)]
        stop_after_checkpoint: Option<u64>,
        /// Worker threads (default: one per core).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        #[command(flatten)]
        force: ForceArg,
    },
    /// Print the scene keys (unit, default, range) as a Markdown table.
    SceneKeys,
    /// Time a scene's vibration phase from its settled pile (cached, so only the first
    /// bench of a pile settles it): grains, contacts, particle-steps/s, wall seconds per
    /// simulated second, the per-stage split and peak memory.
    Bench {
        /// Scene or launch file.
        scene: PathBuf,
        /// Steps to time: at least this many; the run stops at the first output after
        /// them (the report gives the exact count).
        #[arg(long, default_value_t = 2000)]
        steps: u64,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// Run the vibration ramp untimed first and time steps at full amplitude (as
        /// the LAMMPS bench decks do). The state after the ramp is cached too.
        #[arg(long)]
        after_ramp: bool,
        /// Also bench the scene with these keys changed, and print what each change
        /// costs or saves, e.g. `--compare contact.friction=0` or
        /// `--compare velocity_profile.enabled=false` (repeatable; several keys of one
        /// variant separated by commas). A change to a pile key settles a new pile.
        #[arg(long = "compare", value_name = "KEY=VALUE[,KEY=VALUE]")]
        compare: Vec<String>,
        #[command(flatten)]
        study: StudyArgs,
        #[command(flatten)]
        force: ForceArg,
    },
    /// Error against cost: sweep k_n, dt/t_col, k_t/k_n, 2D against 3D and the model
    /// tier one at a time from the scene's settings; for each, settle the pile (cached),
    /// vibrate, and measure wall s per simulated s, settling time, the settled pile's
    /// angle of repose, the height profile at half and all of --vib-s (RMS difference),
    /// the mass flux off the disk and, with --fit, the NDT c and mu. Errors are against
    /// each knob's finest value (k_n 1e6, dt t_col/100, 3D, dem; k_t/k_n: the scene's),
    /// relative (profiles: RMS over the reference's mean height); the scene's setting
    /// repeated with --seeds seeds gives the run-to-run spread. Writes tradeoff.csv,
    /// tradeoff.png/.svg (log-log error against cost, Pareto front) and summary.txt
    /// into a new directory. Only f64 exists (knob `precision` says so, no rows); the
    /// tiers are the table heapflow::studies::tradeoff::TIERS (`dem`, the reference, and the
    /// continuum `ndt`).
    Tradeoff {
        /// Scene or launch file.
        scene: PathBuf,
        /// Output directory to create.
        #[arg(long)]
        out: PathBuf,
        /// Knobs to sweep, comma-separated: kn, dt, kt, dim, precision, tier.
        #[arg(long, default_value = "kn,dt,kt,dim,tier")]
        knobs: String,
        /// k_n values [m g/d] (default 1e3,3e3,1e4,1e5,1e6; the largest is the reference).
        #[arg(long, value_delimiter = ',')]
        kn_values: Option<Vec<f64>>,
        /// dt/t_col values (default 0.1,0.05,0.02,0.01; the smallest is the reference;
        /// values above 0.05 run with integrator.allow_large_dt).
        #[arg(long, value_delimiter = ',')]
        dt_values: Option<Vec<f64>>,
        /// k_t/k_n values (default 2/7,0.5,2/3; the one closest to the scene's is the
        /// reference).
        #[arg(long, value_delimiter = ',')]
        kt_values: Option<Vec<f64>>,
        /// Vibration after the ramp [s]; profiles are compared at half of it and at its end.
        #[arg(long, default_value_t = 1.0)]
        vib_s: f64,
        /// Fit c and mu to each run's profiles (needs --vib-s >= 2).
        #[arg(long)]
        fit: bool,
        /// Seeds to run the scene's own setting with (seed, seed+1, ...): the spread
        /// that "within error" is judged by; 1: none.
        #[arg(long, default_value_t = 2)]
        seeds: usize,
        /// Base radius of the dim knob's 2D and 3D runs [mm] (a paper-size 3D pile is
        /// ~4e5 spheres); the default gives roughly 18 000 spheres at d = 0.5 mm.
        #[arg(long, default_value_t = heapflow::studies::tradeoff::DIM_RADIUS_MM)]
        dim_radius_mm: f64,
        /// Start every dt row from the pile settled at the scene's dt (only the
        /// vibration then sees the step, and the repose angle is the same by
        /// construction) instead of settling each dt's own pile: far cheaper.
        #[arg(long)]
        dt_scene_pile: bool,
        #[command(flatten)]
        study: StudyArgs,
    },
    /// The DEM against the continuum NDT tier on one scene (either model): both run the
    /// ramp and --vib-s of vibration, each from its own initial state (the DEM's
    /// settled pile, cached; the NDT's fill relaxed below mu); compares the smoothed
    /// surface h(r) (RMS difference, at t = 0, the end of the ramp and every --every-s)
    /// and the fraction of the pile that has left the disk (DEM: mass, NDT: volume),
    /// and what each costs. Writes compare.csv, profiles.csv, profiles.png/.svg and
    /// summary.txt into a new directory.
    CompareTiers {
        /// Scene or launch file.
        scene: PathBuf,
        /// Output directory to create.
        #[arg(long)]
        out: PathBuf,
        /// Vibration after the ramp [s].
        #[arg(long, default_value_t = 2.0)]
        vib_s: f64,
        /// Sampling period after the ramp [s] (on the first output stamp at or after).
        #[arg(long, default_value_t = 0.1)]
        every_s: f64,
        /// The NDT's initial state: `fill` (the scene's fill relaxed below mu, the
        /// tier's own start) or `dem` (the DEM's settled smoothed profile, relaxed
        /// below mu where steeper: the same initial surface).
        #[arg(long, value_enum, default_value_t = NdtStartArg::Fill)]
        ndt_start: NdtStartArg,
        #[command(flatten)]
        study: StudyArgs,
    },
    /// The paper's analysis of a recorded run: slope, flux, depth-averaged and surface
    /// velocity, NDT fits, shear band (DEM bags), with the paper's figures. Writes
    /// flow.csv, fit.json and PNG/SVG plots into a new directory.
    Analyze(AnalyzeArgs),
    /// Run a campaign: a grid of scene conditions x seeds (a campaign file, see
    /// docs/campaigns.md), each run simulated by a worker process and analysed with the
    /// paper's protocol, into `runs/<id>/`, then runs.csv, summary.csv, cost.csv and
    /// figures. Resumable (`--resume`), shardable over machines (`--shard K/N`, then
    /// `--aggregate`).
    Campaign(CampaignArgs),
    /// One run of a campaign, in its worker process (started by `campaign`).
    #[command(hide = true)]
    CampaignRun {
        /// The run's directory, holding run.json.
        dir: PathBuf,
        /// Analyse the finished run in DIR again from its bag.
        #[arg(long)]
        reanalyse: bool,
    },
    /// Run the simulation node and the recorder on the ROS 2 graph; the bag is written
    /// from what the recorder receives over DDS.
    Launch {
        /// Launch file (ROS 2 parameter-file form; its `heapflow_sim` section is the
        /// scene); default: the embedded default.
        launch: Option<PathBuf>,
        #[command(flatten)]
        node: NodeArgs,
        /// Bag directory to create (default: bags/<UTC time>).
        #[arg(long)]
        bag_dir: Option<PathBuf>,
        /// Run inside a private network namespace that has only the loopback interface
        /// (needs `unshare` and `ip`): nothing of the run can reach, or be reached from,
        /// the network. What `heapflow` with no arguments does.
        #[arg(long)]
        isolated: bool,
    },
    /// Run only the simulation node `heapflow_sim`, publishing on the ROS 2 graph.
    SimNode {
        /// Scene or launch file; default: the embedded default.
        scene: Option<PathBuf>,
        #[command(flatten)]
        node: NodeArgs,
    },
    /// Run only the analysis node `heapflow_analysis` until Ctrl-C (or SIGTERM).
    AnalysisNode {
        /// Launch file whose `heapflow_analysis` section holds the node's parameters;
        /// default: the embedded default.
        launch: Option<PathBuf>,
    },
    /// Bag maintenance.
    Bag {
        #[command(subcommand)]
        action: BagAction,
    },
    /// Republish a bag on the ROS 2 graph with its original timing.
    Play {
        /// The bag directory (or .mcap file).
        bag: PathBuf,
        /// Speed factor (2 = twice as fast as recorded).
        #[arg(long, default_value_t = 1.0)]
        rate: f64,
        /// Wait (up to 10 s) for this many /profile subscribers before playing.
        #[arg(long, default_value_t = 0)]
        wait_for_subscribers: usize,
        /// Only these topics, comma-separated (default: all), e.g.
        /// /profile,/vibration,/clock to analyse a bag that holds an analysis already.
        #[arg(long, value_delimiter = ',')]
        topics: Vec<String>,
    },
    /// Serve a recorded bag to Foxglove over its WebSocket protocol, with the bag's
    /// timing (as `play` has it), once a client subscribes: in Foxglove, Open connection
    /// → Foxglove WebSocket → ws://localhost:8765, and import
    /// assets/foxglove/heapflow.json as the layout. No DDS: nothing goes on the graph.
    View {
        /// The bag directory (or .mcap file).
        bag: PathBuf,
        /// Listen on ADDR:PORT (default 127.0.0.1:8765: this machine only).
        #[arg(long, value_name = "ADDR:PORT", num_args = 0..=1,
              default_missing_value = heapflow::ros::foxglove::DEFAULT_ADDR)]
        foxglove: Option<String>,
        /// Speed factor (2 = twice as fast as recorded).
        #[arg(long, default_value_t = 1.0)]
        rate: f64,
        /// Print only warnings.
        #[arg(long)]
        quiet: bool,
    },
    /// Read or change a parameter of a running node, as `ros2 param get|set` does.
    // A negative VALUE (-0.04) is a value, not a flag.
    #[command(allow_negative_numbers = true)]
    Param {
        /// What to do.
        #[arg(value_enum)]
        action: ParamAction,
        /// Node name, e.g. heapflow_sim.
        node: String,
        /// Parameter name, e.g. vibration.amplitude_mm.
        name: String,
        /// The new value (for `set`).
        value: Option<String>,
        /// Seconds to wait for the node.
        #[arg(long, default_value_t = 10.0)]
        timeout: f64,
    },
    /// Run only the recorder node `heapflow_recorder` until Ctrl-C (or SIGTERM). It
    /// records heapflow's topics, and any other topic named with --topic.
    Record {
        /// Bag directory to create (default: bags/<UTC time>).
        #[arg(long)]
        bag_dir: Option<PathBuf>,
        /// Also record this topic: `/name` (its type taken from its publishers) or
        /// `/name:pkg/msg/Type`. Repeatable.
        #[arg(long = "topic", value_name = "TOPIC")]
        topics: Vec<heapflow::ros::foreign::TopicRequest>,
        /// A directory holding `<pkg>/msg/<Type>.msg` files, for the definitions of the
        /// --topic types (searched before `$AMENT_PREFIX_PATH`). Repeatable.
        #[arg(long = "msg-path", value_name = "DIR")]
        msg_path: Vec<PathBuf>,
    },
}

/// Arguments of `heapflow campaign`.
#[derive(clap::Args)]
pub struct CampaignArgs {
    /// Campaign file (YAML); not with --aggregate.
    #[arg(required_unless_present = "aggregate")]
    pub campaign: Option<PathBuf>,
    /// Output directory: created, or with --resume the one to go on with.
    #[arg(long)]
    pub out: PathBuf,
    /// Parallel worker processes (default: one per core).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Threads per worker (default: cores / jobs, at least 1).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Take only every N-th run, starting with the K-th (1-based): N machines or
    /// scheduler array jobs share one campaign; merge them with --aggregate.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<heapflow::studies::campaign::Shard>,
    /// Go on with the campaign in --out, skipping the runs that are finished.
    #[arg(long)]
    pub resume: bool,
    /// With --resume: run the failed runs again too.
    #[arg(long, requires = "resume")]
    pub retry_failed: bool,
    /// Merge these campaign output directories (the shards of one campaign) into the
    /// tables and figures in --out, instead of running.
    #[arg(long, num_args = 1.., value_name = "DIR", conflicts_with_all = ["campaign", "resume", "shard", "jobs"])]
    pub aggregate: Option<Vec<PathBuf>>,
    /// A run store shared by several campaigns (default: runs/ inside --out): a run two
    /// campaigns share (the same resolved scene) is made once.
    #[arg(long)]
    pub store: Option<PathBuf>,
    /// List the runs (id, condition, seed, finished or not) and stop.
    #[arg(long)]
    pub dry_run: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Pile cache directory (default: $HEAPFLOW_CACHE_DIR, else ~/.cache/heapflow).
    #[arg(long)]
    pub cache_dir: Option<PathBuf>,
}

/// Arguments of `heapflow analyze`.
#[derive(clap::Args)]
pub struct AnalyzeArgs {
    /// A bag directory (or .mcap file), or a profile CSV (see docs/cli.md).
    pub input: PathBuf,
    /// Output directory to create.
    #[arg(long)]
    pub out: PathBuf,
    /// Flux geometry: planar (2D piles) or axisymmetric (3D piles, laboratory);
    /// default: from the bag's scene.
    #[arg(long, value_enum)]
    pub geometry: Option<GeometryArg>,
    /// Maximum vibration velocity A 2 pi f [m/s]; default: the bag's /vibration
    /// (required for CSV input).
    #[arg(long = "v-vib", value_name = "M_S")]
    pub v_vib: Option<f64>,
    /// mu in the NDT fits: `free` (fitted with c; default) or a value (e.g. tan
    /// theta_c, the laboratory convention; --protocol paper holds 0.28 in 2D, 0.35 in 3D).
    #[arg(long)]
    pub mu: Option<String>,
    /// Analysis positions [mm], comma-separated (default: 10,20,30 for bags, scaled
    /// to the disk; 5,15,25,35 for CSV).
    #[arg(long = "positions-mm", value_delimiter = ',')]
    pub positions_mm: Option<Vec<f64>>,
    /// Flux integrand: signed (mass conservation; default) or absolute (Eq. 15's
    /// |dh| literally).
    #[arg(long = "flux-form", value_enum)]
    pub flux_form: Option<FluxFormArg>,
    /// Paper time [s] from which estimates enter the fits (default 0, the end of
    /// the ramp; a CSV's times count as paper time).
    #[arg(long = "fit-start")]
    pub fit_start: Option<f64>,
    /// Which estimates enter the fits: every scan's (default) or only those of the
    /// scans nearest the paper's t = 0.1 sqrt(2)^n s (within half a scan interval).
    /// Every scan is read either way.
    #[arg(long, value_enum)]
    pub times: Option<TimesArg>,
    /// Take the settings not given from a protocol: `paper` holds mu at 0.28 (2D) or
    /// 0.35 (3D) and fits the paper's times only, and fit.json carries the mu-free
    /// fit of the same points (`mu_free`). Explicit flags override it.
    #[arg(long, value_enum)]
    pub protocol: Option<ProtocolArg>,
    /// Fit Eq. (18) to the depths 0 <= z' < D grain diameters of each velocity profile
    /// (at most its thickness h) instead of its upper half, z' < h/2 (the paper's; the
    /// default).
    #[arg(
        long = "shear-band-depth",
        value_name = "D",
        allow_hyphen_values = true
    )]
    pub shear_band_depth: Option<f64>,
}

/// Options of the ROS 2 nodes.
#[derive(clap::Args)]
pub struct NodeArgs {
    /// Simulated time after the ramp [s] (overrides duration_s).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Random seed (overrides seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Pace simulated time to the wall clock (like the hardware profiler).
    #[arg(long)]
    pub realtime: bool,
    /// Worker threads (default: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Start from a saved pile.
    #[arg(long)]
    pub pile: Option<PathBuf>,
    /// No progress bar or log lines on stderr.
    #[arg(long)]
    pub quiet: bool,
    /// Serve the live view to Foxglove on ADDR:PORT (default 127.0.0.1:8765: this
    /// machine only): every heapflow topic, with its schema, to the clients that
    /// subscribe. In Foxglove: Open connection → Foxglove WebSocket →
    /// ws://localhost:8765, and import assets/foxglove/heapflow.json as the layout. A
    /// client that reads slowly loses messages; the run never waits for it.
    #[arg(long, value_name = "ADDR:PORT", num_args = 0..=1,
          default_missing_value = heapflow::ros::foxglove::DEFAULT_ADDR)]
    pub foxglove: Option<String>,
    #[command(flatten)]
    pub force: ForceArg,
}

/// `--force`: the one definition, for every command that builds a scene's world.
#[derive(clap::Args, Clone, Copy, Debug, Default)]
pub struct ForceArg {
    /// Go on when the scene's estimated memory exceeds what this machine has available
    /// (MemAvailable), and overwrite an existing pile file (`pile --out`,
    /// `--save-pile`).
    #[arg(long)]
    pub force: bool,
}

#[derive(clap::Args, Default)]
pub struct SimArgs {
    /// Scene file (YAML, ROS 2 parameter-file form); default: the embedded default.
    pub scene: Option<PathBuf>,
    /// Bag directory to create (default: bags/<UTC time>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Simulated time after the ramp [s] (overrides duration_s).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Random seed (overrides seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Worker threads (default: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Start from a pile saved by `heapflow pile` or `--save-pile`.
    #[arg(long)]
    pub pile: Option<PathBuf>,
    /// Save the settled pile to this file.
    #[arg(long)]
    pub save_pile: Option<PathBuf>,
    /// Write a checkpoint of the run into the bag directory every S seconds of
    /// simulated time (bag time, from the start of the ramp), so that `--resume` can
    /// continue it after a stop or a kill (DEM only; see docs/checkpoints.md).
    #[arg(long, value_name = "S")]
    pub checkpoint_every: Option<f64>,
    /// Continue the unfinished run in bag directory DIR from its last checkpoint; the
    /// scene, the state and the checkpoint interval come from the checkpoint (a SCENE
    /// given as well must be the run's). Any --threads.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["out", "pile", "save_pile", "duration", "seed", "checkpoint_every"])]
    pub resume: Option<PathBuf>,
    /// For tests: stop right after writing checkpoint N, leaving the bag unfinished as a
    /// kill would.
    #[arg(long, value_name = "N", hide = true)]
    pub stop_after_checkpoint: Option<u64>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    #[command(flatten)]
    pub force: ForceArg,
}

/// `--ndt-start`.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum NdtStartArg {
    /// The scene's fill relaxed below mu.
    Fill,
    /// The DEM's settled smoothed profile.
    Dem,
}

impl From<NdtStartArg> for NdtStart {
    fn from(a: NdtStartArg) -> NdtStart {
        match a {
            NdtStartArg::Fill => NdtStart::Fill,
            NdtStartArg::Dem => NdtStart::Dem,
        }
    }
}

/// `heapflow bag ...`.
#[derive(Subcommand)]
pub enum BagAction {
    /// Finalize a bag whose writer was killed (no metadata.yaml, no MCAP summary): its
    /// MCAP file is kept as `<file>.unfinished`, and a finished MCAP file and
    /// metadata.yaml are written in the directory from every complete message. A chunk
    /// that fails its CRC or length checks, in a killed bag or a finished one, is left
    /// out and reported with its byte offset and message count; every good one is kept.
    Repair {
        /// The bag directory.
        dir: PathBuf,
    },
}

/// `heapflow param get|set`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ParamAction {
    /// Print the parameter's value.
    Get,
    /// Set it to VALUE.
    Set,
}

/// `--geometry`.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum GeometryArg {
    /// 2D piles: flux per unit width.
    Planar,
    /// 3D piles and the laboratory: flux through a circle.
    Axisymmetric,
}

impl From<GeometryArg> for Geometry {
    fn from(a: GeometryArg) -> Geometry {
        match a {
            GeometryArg::Planar => Geometry::Planar,
            GeometryArg::Axisymmetric => Geometry::Axisymmetric,
        }
    }
}

/// `--flux-form`.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum FluxFormArg {
    /// Mass conservation, -dh.
    Signed,
    /// Eq. (15)'s |dh| literally.
    Absolute,
}

impl From<FluxFormArg> for FluxForm {
    fn from(a: FluxFormArg) -> FluxForm {
        match a {
            FluxFormArg::Signed => FluxForm::Signed,
            FluxFormArg::Absolute => FluxForm::Absolute,
        }
    }
}

/// `--times`.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum TimesArg {
    /// Every scan's estimate.
    Every,
    /// The scans nearest t = 0.1 sqrt(2)^n s.
    Paper,
}

impl From<TimesArg> for TimeSampling {
    fn from(a: TimesArg) -> TimeSampling {
        match a {
            TimesArg::Every => TimeSampling::EveryScan,
            TimesArg::Paper => TimeSampling::Paper,
        }
    }
}

/// `--protocol`.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum ProtocolArg {
    /// The paper's: mu 0.28 (2D) / 0.35 (3D) held, its times only.
    Paper,
}

impl From<ProtocolArg> for Protocol {
    fn from(a: ProtocolArg) -> Protocol {
        match a {
            ProtocolArg::Paper => Protocol::Paper,
        }
    }
}

/// What every study command (bench, tradeoff, compare-tiers) takes.
#[derive(clap::Args)]
pub struct StudyArgs {
    /// Worker threads of the DEM (default: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Pile cache directory (default: $HEAPFLOW_CACHE_DIR, else ~/.cache/heapflow).
    #[arg(long)]
    pub cache_dir: Option<PathBuf>,
}

impl StudyArgs {
    /// The pile cache directory to use.
    pub fn cache_dir(&self) -> PathBuf {
        self.cache_dir
            .clone()
            .unwrap_or_else(heapflow::io::pile_cache::default_cache_dir)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn param_set_takes_a_negative_value() {
        let args = [
            "heapflow",
            "param",
            "set",
            "heapflow_sim",
            "vibration.amplitude_mm",
        ];
        for (value, timeout) in [("-0.04", 10.0), ("-3", 2.0)] {
            let cli = Cli::try_parse_from(args.iter().copied().chain([
                value,
                "--timeout",
                &timeout.to_string(),
            ]))
            .unwrap_or_else(|e| panic!("{value}: {e}"));
            match cli.command {
                Some(Command::Param {
                    value: v,
                    timeout: t,
                    ..
                }) => {
                    assert_eq!((v.as_deref(), t), (Some(value), timeout));
                }
                _ => panic!("not parsed as param"),
            }
        }
        // A misspelt flag is still a flag, not a value.
        assert!(Cli::try_parse_from(args.iter().copied().chain(["--timout", "1"])).is_err());
    }
}
