//! The `heapflow` command line: a thin adapter over the library.
//!
//! `heapflow` with no arguments runs the embedded default scene (`launch_configs/
//! default.yaml`) and records it into a new bag under `bags/`.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use heapflow::ros::analysis_node::AnalysisConfig;
use heapflow::ros::context::RosEnv;
use heapflow::ros::sim_node::{SimNode, SimNodeOptions};
use heapflow::run::{RunOptions, run_to_bag};
use heapflow::scene::{ParamValue, Scene};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// The default scene, embedded so the binary runs without the source tree.
const DEFAULT_SCENE: &str = include_str!("../../../launch_configs/default.yaml");

#[derive(Parser)]
#[command(
    name = "heapflow",
    version,
    about = "DEM digital twin of a granular heap relaxing on a vibrated disk"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scene (build and settle its pile, vibrate) and record a rosbag2 MCAP bag.
    Sim(SimArgs),
    /// Build and settle a scene's pile and save it for later runs (`sim --pile`).
    Pile {
        /// Scene file (YAML, ROS 2 parameter-file form); default: the embedded default.
        scene: Option<PathBuf>,
        /// Where to write the pile.
        #[arg(long)]
        out: PathBuf,
        /// Override the scene's seed.
        #[arg(long)]
        seed: Option<u64>,
        /// Worker threads (default: one per core).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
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
        /// Worker threads (default: one per core).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// Pile cache directory (default: $HEAPFLOW_CACHE_DIR, else ~/.cache/heapflow).
        #[arg(long)]
        cache_dir: Option<PathBuf>,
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
        /// Worker threads (default: one per core).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// Pile cache directory (default: $HEAPFLOW_CACHE_DIR, else ~/.cache/heapflow).
        #[arg(long)]
        cache_dir: Option<PathBuf>,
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
        #[arg(long, default_value = "fill")]
        ndt_start: String,
        /// Worker threads of the DEM (default: one per core).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// Pile cache directory (default: $HEAPFLOW_CACHE_DIR, else ~/.cache/heapflow).
        #[arg(long)]
        cache_dir: Option<PathBuf>,
    },
    /// The paper's analysis of a recorded run: slope, flux, depth-averaged and surface
    /// velocity, NDT fits, shear band (DEM bags), with the paper's figures. Writes
    /// flow.csv, fit.json and PNG/SVG plots into a new directory.
    Analyze(AnalyzeArgs),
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
    /// Read or change a parameter of a running node, as `ros2 param get|set` does.
    Param {
        /// `get` or `set`.
        action: String,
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

/// Arguments of `heapflow analyze`.
#[derive(clap::Args)]
struct AnalyzeArgs {
    /// A bag directory (or .mcap file), or a profile CSV (see README).
    input: PathBuf,
    /// Output directory to create.
    #[arg(long)]
    out: PathBuf,
    /// Flux geometry: planar (2D piles) or axisymmetric (3D piles, laboratory);
    /// default: from the bag's scene.
    #[arg(long)]
    geometry: Option<String>,
    /// Maximum vibration velocity A 2 pi f [m/s]; default: the bag's /vibration
    /// (required for CSV input).
    #[arg(long = "v-vib", value_name = "M_S")]
    v_vib: Option<f64>,
    /// mu in the NDT fits: `free` (fitted with c, the DEM convention; default) or a
    /// value (e.g. tan theta_c, the laboratory convention).
    #[arg(long)]
    mu: Option<String>,
    /// Analysis positions [mm], comma-separated (default: 10,20,30 for bags, scaled
    /// to the disk; 5,15,25,35 for CSV).
    #[arg(long = "positions-mm", value_delimiter = ',')]
    positions_mm: Option<Vec<f64>>,
    /// Flux integrand: signed (mass conservation; default) or absolute (Eq. 15's
    /// |dh| literally).
    #[arg(long = "flux-form")]
    flux_form: Option<String>,
    /// Paper time [s] from which estimates enter the fits (default 0, the end of
    /// the ramp; a CSV's times count as paper time).
    #[arg(long = "fit-start")]
    fit_start: Option<f64>,
}

/// Options of the ROS 2 nodes.
#[derive(clap::Args)]
struct NodeArgs {
    /// Simulated time after the ramp [s] (overrides duration_s).
    #[arg(long)]
    duration: Option<f64>,
    /// Random seed (overrides seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Pace simulated time to the wall clock (like the hardware profiler).
    #[arg(long)]
    realtime: bool,
    /// Worker threads (default: one per core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Start from a saved pile.
    #[arg(long)]
    pile: Option<PathBuf>,
    /// No progress bar or log lines on stderr.
    #[arg(long)]
    quiet: bool,
}

#[derive(clap::Args, Default)]
struct SimArgs {
    /// Scene file (YAML, ROS 2 parameter-file form); default: the embedded default.
    scene: Option<PathBuf>,
    /// Bag directory to create (default: bags/<UTC time>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Simulated time after the ramp [s] (overrides duration_s).
    #[arg(long)]
    duration: Option<f64>,
    /// Random seed (overrides seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Worker threads (default: one per core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Start from a pile saved by `heapflow pile` or `--save-pile`.
    #[arg(long)]
    pile: Option<PathBuf>,
    /// Save the settled pile to this file.
    #[arg(long)]
    save_pile: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

fn load_scene(path: Option<&Path>) -> Result<Scene> {
    let (scene, origin) = match path {
        Some(p) => (Scene::from_file(p)?, p.display().to_string()),
        None => (
            Scene::from_yaml_str(DEFAULT_SCENE, "embedded default.yaml")?,
            "embedded default.yaml".to_string(),
        ),
    };
    if let Some(n) = &scene.fidelity_note {
        eprintln!("{n}");
    }
    // The time-step rule needs the collision time; check it here so the error names
    // the file.
    heapflow::tier::time_step::time_step(&scene).map_err(|mut e| {
        e.origin = origin;
        e
    })?;
    Ok(scene)
}

fn override_key(scene: &mut Scene, key: &str, flag: &str, v: ParamValue) -> Result<()> {
    scene.set_param(key, v).map_err(|mut e| {
        e.origin = flag.to_string();
        anyhow::Error::new(e)
    })
}

/// UTC time as YYYYmmdd-HHMMSS, for default bag names.
fn utc_stamp() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

fn apply_overrides(scene: &mut Scene, duration: Option<f64>, seed: Option<u64>) -> Result<()> {
    if let Some(d) = duration {
        override_key(scene, "duration_s", "--duration", ParamValue::Double(d))?;
    }
    if let Some(s) = seed {
        let v = i64::try_from(s).context("--seed is too large")?;
        override_key(scene, "seed", "--seed", ParamValue::Integer(v))?;
    }
    Ok(())
}

/// The bag directory: the one given, or a new time-stamped one under bags/.
fn bag_dir(given: Option<PathBuf>) -> Result<PathBuf> {
    let out =
        given.unwrap_or_else(|| PathBuf::from("bags").join(format!("heapflow-{}", utc_stamp())));
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    Ok(out)
}

/// A flag set by Ctrl-C or SIGTERM, for clean shutdown.
fn stop_flag() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::SeqCst))
        .context("installing the Ctrl-C handler")?;
    Ok(stop)
}

fn node_options(a: &NodeArgs) -> SimNodeOptions {
    SimNodeOptions {
        realtime: a.realtime,
        quiet: a.quiet,
        threads: a.threads,
        load_pile: a.pile.clone(),
    }
}

fn launch(file: Option<&Path>, a: &NodeArgs, bag: Option<PathBuf>) -> Result<()> {
    use heapflow::ros::launch_file::LaunchPlan;
    let (text, origin) = launch_text(file)?;
    let dir = file
        .and_then(|f| f.parent())
        .map(Path::to_path_buf)
        .unwrap_or_default();
    let plan = LaunchPlan::from_launch_yaml(&text, &origin, &dir)?;
    let scene = match plan.sim {
        true => {
            let mut scene = load_scene(file)?;
            apply_overrides(&mut scene, a.duration, a.seed)?;
            Some(scene)
        }
        false => None,
    };
    let analysis = AnalysisConfig::from_launch_yaml(&text, &origin)?;
    let out = match plan.recorder {
        true => bag_dir(bag)?,
        false if bag.is_some() => bail!("--bag-dir given, but the launch file starts no recorder"),
        false => PathBuf::new(),
    };
    if !plan.sim {
        eprintln!("[heapflow] no simulation node in this launch: running until Ctrl-C");
    }
    let r = heapflow::ros::launch_file::launch(
        &plan,
        scene.as_ref(),
        &analysis,
        &out,
        &node_options(a),
        stop_flag()?,
    )?;
    if let Some(p) = &r.published {
        eprintln!("heapflow_sim published {} messages", p.total());
    }
    if let Some(f) = r.flows {
        eprintln!("heapflow_analysis published {f} /flow");
    }
    if let Some(b) = &r.bag {
        eprintln!(
            "bag: {} ({} messages{})",
            b.dir.display(),
            b.message_count,
            if r.published.is_some() {
                "; every message published is in it"
            } else {
                ""
            }
        );
    }
    debug_assert_eq!(r.recorded, r.recorded.and(r.published));
    Ok(())
}

fn sim_node(file: Option<&Path>, a: &NodeArgs) -> Result<()> {
    let mut scene = load_scene(file)?;
    apply_overrides(&mut scene, a.duration, a.seed)?;
    let ctx = RosEnv::from_env()?.context()?;
    let node = SimNode::new(&ctx, &scene)?;
    let stop = stop_flag()?;
    let r = node.run(&scene, &node_options(a), &stop);
    node.shutdown();
    r.map(|_| ())
}

/// Set in the environment of a heapflow that runs inside its own loopback-only
/// namespace, so it does not try to make another.
const IN_NETNS: &str = "HEAPFLOW_IN_NETNS";

/// Runs `heapflow launch --isolated ARGS` (or the default launch when `args` is empty)
/// again inside a fresh network namespace with only the loopback interface, multicast
/// routed through it. Fails, and says why, when no such namespace can be made: it never
/// falls back to the real network.
fn isolated_launch(args: &[String]) -> Result<()> {
    let exe = std::env::current_exe().context("finding the heapflow executable")?;
    let mut unshare = std::process::Command::new("unshare");
    // A user namespace as well when not root: unprivileged users may make those.
    unshare.arg(if nix_is_root() { "-n" } else { "-rn" });
    let setup = "ip link set lo up && ip link set lo multicast on && \
                 ip route add 224.0.0.0/4 dev lo && exec \"$0\" \"$@\"";
    unshare.args(["bash", "-c", setup]).arg(&exe);
    if args.is_empty() {
        unshare.args(["launch", "--isolated"]);
    } else {
        unshare.args(args);
    }
    unshare.env(IN_NETNS, "1");
    eprintln!(
        "heapflow: running in a loopback-only network namespace (see `heapflow launch --help`)"
    );
    let status = unshare.status().context(
        "starting `unshare` to make a loopback-only network namespace (install util-linux and \
         iproute2, or run `heapflow launch` on the network you mean)",
    )?;
    if !status.success() {
        bail!(
            "the isolated run failed ({status}); if the namespace could not be made, run \
             `heapflow launch` on the network you mean instead"
        );
    }
    Ok(())
}

fn nix_is_root() -> bool {
    // The real uid, from /proc: no libc binding needed for one number.
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("Uid:"))
                .and_then(|l| l.split_whitespace().nth(1).map(|u| u == "0"))
        })
        .unwrap_or(false)
}

fn launch_text(file: Option<&Path>) -> Result<(String, String)> {
    Ok(match file {
        Some(p) => (
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
            p.display().to_string(),
        ),
        None => (
            DEFAULT_SCENE.to_string(),
            "embedded default.yaml".to_string(),
        ),
    })
}

fn analysis_node(file: Option<&Path>) -> Result<()> {
    let (text, origin) = launch_text(file)?;
    let cfg = AnalysisConfig::from_launch_yaml(&text, &origin)?;
    let stop = stop_flag()?;
    let ctx = RosEnv::from_env()?.context()?;
    let mut node = heapflow::ros::analysis_node::AnalysisNode::new(&ctx, cfg)?;
    eprintln!("[heapflow_analysis] analysing /profile into /flow and /ndt_fit; Ctrl-C to stop");
    while !stop.load(Ordering::SeqCst) {
        if node.poll()? == 0 {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }
    node.poll()?;
    node.flush()?;
    eprintln!(
        "[heapflow_analysis] received {} profiles, analysed {} ({} refused), published {} \
         /ndt_fit; {} input samples did not decode",
        node.received, node.analysed, node.rejected, node.fits_published, node.undecodable.count
    );
    node.shutdown();
    Ok(())
}

fn record(bag: Option<PathBuf>, cfg: &heapflow::ros::launch_file::RecorderConfig) -> Result<()> {
    let resolver = cfg.resolver()?;
    let out = bag_dir(bag)?;
    heapflow::run::check_output_dir(&out)?;
    let stop = stop_flag()?;
    let ctx = RosEnv::from_env()?.context()?;
    let mut rec =
        heapflow::ros::recorder::Recorder::with_extra_topics(&ctx, &out, &cfg.topics, resolver)?;
    eprintln!(
        "[heapflow_recorder] recording into {}; Ctrl-C to stop",
        out.display()
    );
    while !stop.load(Ordering::SeqCst) {
        if rec.poll()? == 0 {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }
    rec.poll()?;
    for (t, n) in rec.extra_topics() {
        match n {
            Some(n) => eprintln!("[heapflow_recorder] {t}: {n} messages"),
            None => {
                eprintln!("[heapflow_recorder] warning: {t} was never published; not in the bag")
            }
        }
    }
    let s = rec.finish()?;
    eprintln!("bag: {} ({} messages)", s.dir.display(), s.message_count);
    Ok(())
}

fn analyze(a: AnalyzeArgs) -> Result<()> {
    use heapflow::analysis::MuMode;
    let AnalyzeArgs {
        input,
        out,
        geometry,
        v_vib,
        mu,
        positions_mm,
        flux_form,
        fit_start,
    } = a;
    let (input, out) = (input.as_path(), out.as_path());
    let opts = heapflow::studies::analyze::AnalyzeOptions {
        geometry: geometry
            .map(|g| g.parse().map_err(|e| anyhow::anyhow!("--geometry: {e}")))
            .transpose()?,
        v_vib: match v_vib {
            Some(v) if !(v.is_finite() && v > 0.0) => bail!("--v-vib {v}: not a speed > 0 in m/s"),
            v => v,
        },
        mu: match mu.as_deref() {
            None => None,
            Some("free") => Some(MuMode::Free),
            Some(t) => match t.parse::<f64>() {
                Ok(x) if x.is_finite() && x > 0.0 => Some(MuMode::Fixed(x)),
                _ => bail!("--mu {t}: neither `free` nor a positive number"),
            },
        },
        positions: match positions_mm {
            Some(p) => {
                if let Some(bad) = p.iter().find(|x| !(x.is_finite() && **x > 0.0)) {
                    bail!("--positions-mm: {bad} is not a position > 0 mm");
                }
                Some(p.iter().map(|mm| mm * 1e-3).collect())
            }
            None => None,
        },
        flux_form: flux_form
            .map(|f| f.parse().map_err(|e| anyhow::anyhow!("--flux-form: {e}")))
            .transpose()?,
        fit_start,
    };
    let r = heapflow::studies::analyze::analyze(input, out, &opts)?;
    let f = &r.fit;
    eprintln!(
        "{} scans, {} flow estimates at r = {:?} mm ({:?})",
        r.scans,
        r.estimates,
        r.positions.iter().map(|x| x * 1e3).collect::<Vec<_>>(),
        r.geometry
    );
    eprintln!(
        "Eq. (1):  c  = {:.4} ± {:.4}, mu  = {:.3} ± {:.3} ({} points, |grad h| {:.3}..{:.3}, t {:.2}..{:.2} s, v_vib {:.1} mm/s)",
        f.c,
        f.c_err,
        f.mu,
        f.mu_err,
        f.n_points,
        f.slope_min,
        f.slope_max,
        f.t_start,
        f.t_end,
        f.v_vib * 1e3
    );
    if f.surface_valid {
        eprintln!(
            "Eq. (16): c0 = {:.4} ± {:.4}, mu0 = {:.3} ± {:.3} ({} points)",
            f.c0, f.c0_err, f.mu0, f.mu0_err, f.n_points_surface
        );
    } else {
        eprintln!(
            "Eq. (16): not fitted ({} surface points)",
            f.n_points_surface
        );
    }
    if let Some((c0, e, n)) = r.c0_profiles {
        eprintln!(
            "Eq. (16) on the velocity profiles' v_t0 (Fig. 4f): c0 = {c0:.4} ± {e:.4} ({n} points)"
        );
    }
    if let Some((a, a_err, n)) = r.a {
        eprintln!("Eq. (19): a = {a:.2} ± {a_err:.2} ({n} profiles)");
    }
    eprintln!("wrote {} files into {}", r.files.len(), out.display());
    Ok(())
}

fn sim(args: SimArgs) -> Result<()> {
    let mut scene = load_scene(args.scene.as_deref())?;
    apply_overrides(&mut scene, args.duration, args.seed)?;
    let out = bag_dir(args.out)?;
    let opts = RunOptions {
        threads: args.threads,
        quiet: args.quiet,
        load_pile: args.pile,
        save_pile: args.save_pile,
    };
    let r = run_to_bag(&scene, &out, &opts)?;
    if let Some(c) = &r.continuum {
        eprintln!(
            "{}D model: ndt (c = {}, mu = {}, {} cells): vibrated {:.3} s in {} implicit steps \
             ({} retried, {} Newton iterations) in {:.3} s wall ({:.4} wall s per simulated s); volume as filled \
             {:.6e}, relaxed {:.6e}, at the end {:.6e}, {:.6e} over the rim during the run, \
             balance drift {:.1e}",
            r.dimension,
            c.c,
            c.mu,
            c.cells,
            scene.vibration.ramp_s + scene.duration_s,
            c.steps,
            c.retries,
            c.newton_iterations,
            r.run_wall_s,
            c.wall_s_per_sim_s,
            c.volume_filled,
            c.volume_relaxed,
            c.volume_end,
            c.outflow_run,
            c.balance_drift
        );
    } else {
        print_dem_run(&r);
    }
    eprintln!(
        "bag: {} ({} messages)",
        r.bag.dir.display(),
        r.bag.message_count
    );
    for t in &r.bag.topics {
        eprintln!(
            "  {:12} {:36} {:7} messages",
            t.name, t.type_name, t.message_count
        );
    }
    Ok(())
}

fn print_dem_run(r: &heapflow::run::RunReport) {
    eprintln!(
        "{}D: {} grains settled in {:.3} s simulated ({} steps, {:.1} s wall); vibrated {:.3} s \
         ({} steps of {:.3e} s, t_col {:.3e} s) in {:.1} s wall, {:.3e} particle-steps/s; \
         {} grains left on the disk",
        r.dimension,
        r.grains_at_start,
        r.settle_s,
        r.settle_steps,
        r.settle_wall_s,
        r.steps as f64 * r.dt_s,
        r.steps,
        r.dt_s,
        r.t_col_s,
        r.run_wall_s,
        r.particle_steps_per_s,
        r.grains_at_end
    );
    let t = &r.timers;
    let total = t.total().as_secs_f64().max(1e-9);
    let pct = |d: std::time::Duration| 100.0 * d.as_secs_f64() / total;
    eprintln!(
        "stages (settling + run, {:.1} s): integrate {:.0} %, neighbours {:.0} %, forces {:.0} %, \
         boundary {:.0} %, checks {:.0} %, output {:.0} %",
        total,
        pct(t.integrate),
        pct(t.neighbours),
        pct(t.forces),
        pct(t.boundary),
        pct(t.checks),
        pct(t.output)
    );
}

fn main() {
    // Errors are for users: the message and its causes, no backtrace.
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        // The whole twin on the embedded default scene, kept off the network: a first
        // run must not start multicasting DDS discovery on a lab's network unasked.
        None => isolated_launch(&[]),
        Some(Command::Sim(a)) => sim(a),
        Some(Command::Pile {
            scene,
            out,
            seed,
            threads,
            quiet,
        }) => {
            let mut scene = load_scene(scene.as_deref())?;
            if let Some(s) = seed {
                let v = i64::try_from(s).context("--seed is too large")?;
                override_key(&mut scene, "seed", "--seed", ParamValue::Integer(v))?;
            }
            if scene.grains.is_some() {
                bail!("this scene places explicit grains (`grains:`); it has no pile to build");
            }
            let r = heapflow::run::build_pile(&scene, &out, threads, quiet)?;
            eprintln!(
                "pile: {} grains settled in {:.3} s simulated; saved to {}",
                r.0,
                r.1,
                out.display()
            );
            Ok(())
        }
        Some(Command::Launch {
            launch: f,
            node,
            bag_dir,
            isolated,
        }) => {
            if isolated && std::env::var_os(IN_NETNS).is_none() {
                let args: Vec<String> = std::env::args().skip(1).collect();
                isolated_launch(&args)
            } else {
                launch(f.as_deref(), &node, bag_dir)
            }
        }
        Some(Command::SimNode { scene, node }) => sim_node(scene.as_deref(), &node),
        Some(Command::Record {
            bag_dir,
            topics,
            msg_path,
        }) => record(
            bag_dir,
            &heapflow::ros::launch_file::RecorderConfig { topics, msg_path },
        ),
        Some(Command::Param {
            action,
            node,
            name,
            value,
            timeout,
        }) => {
            use heapflow::ros::param_client;
            let ctx = RosEnv::from_env()?.context()?;
            let t = std::time::Duration::from_secs_f64(timeout);
            let mut pc = param_client::ParamClient::new(&ctx)?;
            match (action.as_str(), value) {
                ("get", None) => {
                    println!("{:?}", pc.get(&node, &name, t)?);
                    Ok(())
                }
                ("set", Some(v)) => {
                    let current = pc.get(&node, &name, t)?;
                    let value = param_client::parse_as(&current, &v)
                        .with_context(|| format!("{name} is {current:?}"))?;
                    match pc.set(&node, &name, value, t)? {
                        Ok(()) => {
                            println!("Set parameter successful");
                            Ok(())
                        }
                        Err(reason) => bail!("setting {name} on {node} was refused: {reason}"),
                    }
                }
                _ => bail!(
                    "usage: heapflow param get NODE NAME | heapflow param set NODE NAME VALUE"
                ),
            }
        }
        Some(Command::AnalysisNode { launch }) => analysis_node(launch.as_deref()),
        Some(Command::Play {
            bag,
            rate,
            wait_for_subscribers,
            topics,
        }) => {
            let ctx = RosEnv::from_env()?.context()?;
            let opts = heapflow::ros::player::PlayOptions {
                topics,
                rate,
                wait_for_subscribers,
            };
            let stop = stop_flag()?;
            let n = heapflow::ros::player::play(&ctx, &bag, &opts, &stop)?;
            eprintln!(
                "[heapflow_player] published {n} messages from {}",
                bag.display()
            );
            Ok(())
        }
        Some(Command::Analyze(a)) => analyze(a),
        Some(Command::Bench {
            scene,
            steps,
            threads,
            json,
            cache_dir,
            after_ramp,
            compare,
        }) => {
            let sc = load_scene(Some(&scene))?;
            let opts = heapflow::studies::bench::BenchOptions {
                steps,
                threads,
                cache_dir: cache_dir.unwrap_or_else(heapflow::io::pile_cache::default_cache_dir),
                after_ramp,
            };
            let origin = scene.display().to_string();
            if !compare.is_empty() {
                let sets = compare
                    .iter()
                    .map(|c| heapflow::studies::bench::parse_set(c))
                    .collect::<anyhow::Result<Vec<_>>>()?;
                let c = heapflow::studies::bench::compare(&sc, &origin, &opts, &sets)?;
                if json {
                    println!("{}", serde_json::to_string(&c).expect("plain JSON"));
                } else {
                    println!("{}", c.text());
                }
                return Ok(());
            }
            let r = heapflow::studies::bench::bench(&sc, &origin, &opts)?;
            if json {
                println!("{}", serde_json::to_string(&r).expect("plain JSON"));
            } else {
                println!("{}", r.text());
            }
            Ok(())
        }
        Some(Command::Tradeoff {
            scene,
            out,
            knobs,
            kn_values,
            dt_values,
            kt_values,
            vib_s,
            fit,
            seeds,
            dim_radius_mm,
            dt_scene_pile,
            threads,
            cache_dir,
        }) => {
            let sc = load_scene(Some(&scene))?;
            let mut opts = heapflow::studies::tradeoff::TradeoffOptions::new(
                cache_dir.unwrap_or_else(heapflow::io::pile_cache::default_cache_dir),
            );
            opts.knobs = heapflow::studies::tradeoff::Knob::parse_list(&knobs)?;
            if let Some(v) = kn_values {
                opts.kn_values = v;
            }
            if let Some(v) = dt_values {
                opts.dt_values = v;
            }
            if let Some(v) = kt_values {
                opts.kt_values = v;
            }
            opts.vib_s = vib_s;
            opts.fit = fit;
            opts.seeds = seeds;
            opts.dim_radius_mm = dim_radius_mm;
            opts.dt_scene_pile = dt_scene_pile;
            opts.threads = threads;
            let r = heapflow::studies::tradeoff::tradeoff(
                &sc,
                &scene.display().to_string(),
                &out,
                &opts,
            )?;
            print!("{}", r.summary);
            for f in &r.files {
                println!("wrote {}", f.display());
            }
            Ok(())
        }
        Some(Command::CompareTiers {
            scene,
            out,
            vib_s,
            every_s,
            ndt_start,
            threads,
            cache_dir,
        }) => {
            let sc = load_scene(Some(&scene))?;
            let opts = heapflow::studies::compare_tiers::CompareOptions {
                vib_s,
                every_s,
                ndt_start: heapflow::studies::compare_tiers::NdtStart::parse(&ndt_start)?,
                threads,
                cache_dir: cache_dir.unwrap_or_else(heapflow::io::pile_cache::default_cache_dir),
            };
            let r = heapflow::studies::compare_tiers::compare_tiers(
                &sc,
                &scene.display().to_string(),
                &out,
                &opts,
            )?;
            print!("{}", r.summary);
            for f in &r.files {
                println!("wrote {}", f.display());
            }
            Ok(())
        }
        Some(Command::SceneKeys) => {
            print!("{}", heapflow::scene::markdown_table());
            Ok(())
        }
    }
}
