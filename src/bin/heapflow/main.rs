//! The `heapflow` command line: a thin adapter over the library.
//!
//! `heapflow` with no arguments runs the embedded default scene (`launch_configs/
//! default.yaml`) and records it into a new bag under `bags/`.

use anyhow::{Context, Result, bail};
use clap::Parser;
use cli::{AnalyzeArgs, BagAction, CampaignArgs, Cli, Command, NodeArgs, ParamAction, SimArgs};
use heapflow::ros::context::RosEnv;
use heapflow::ros::foxglove::{LiveServer, RunningBridge};
use heapflow::ros::sim_node::{SimNode, SimNodeOptions};
use heapflow::run::{RunOptions, run_to_bag};
use heapflow::scene::{ParamValue, Scene};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

mod cli;
mod print;

/// The default scene, embedded so the binary runs without the source tree.
const DEFAULT_SCENE: &str = include_str!("../../../launch_configs/default.yaml");

fn load_scene(path: Option<&Path>) -> Result<Scene> {
    let (scene, origin) = match path {
        Some(p) => (Scene::from_file(p)?, p.display().to_string()),
        None => (
            Scene::from_yaml_str(DEFAULT_SCENE, "embedded default.yaml")?,
            "embedded default.yaml".to_string(),
        ),
    };
    checked_scene(scene, &origin)
}

/// A scene as read, with its fidelity note printed and the time-step rule checked (it
/// needs the collision time), so that the error names the file.
fn checked_scene(scene: Scene, origin: &str) -> Result<Scene> {
    if let Some(n) = &scene.fidelity_note {
        eprintln!("{n}");
    }
    heapflow::tier::time_step::time_step(&scene).map_err(|mut e| {
        e.origin = origin.to_string();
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
    chrono::Utc::now().format("%Y%m%d-%H%M%S").to_string()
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
    use heapflow::ros::launch_file::LaunchFile;
    let (text, origin) = launch_text(file)?;
    let dir = file
        .and_then(|f| f.parent())
        .map(Path::to_path_buf)
        .unwrap_or_default();
    let LaunchFile {
        plan,
        scene,
        analysis,
    } = LaunchFile::parse(&text, &origin, &dir)?;
    let scene = match scene.filter(|_| plan.sim) {
        Some(scene) => {
            let mut scene = checked_scene(scene, &origin)?;
            apply_overrides(&mut scene, a.duration, a.seed)?;
            heapflow::run::check_memory(&scene, a.force.force)?;
            Some(scene)
        }
        None => None,
    };
    let out = match plan.recorder {
        true => bag_dir(bag)?,
        false if bag.is_some() => bail!("--bag-dir given, but the launch file starts no recorder"),
        false => PathBuf::new(),
    };
    if !plan.sim {
        eprintln!("[heapflow] no simulation node in this launch: running until Ctrl-C");
    }
    let live = live_server(a)?;
    let r = heapflow::ros::launch_file::launch(
        &plan,
        scene.as_ref(),
        &analysis,
        &out,
        &node_options(a),
        stop_flag()?,
        live.clone(),
    )?;
    drop(live);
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

/// The Foxglove server `--foxglove` asks for, listening before any node starts.
fn live_server(a: &NodeArgs) -> Result<Option<Arc<LiveServer>>> {
    let Some(addr) = &a.foxglove else {
        return Ok(None);
    };
    let server = LiveServer::start_live(heapflow::ros::foxglove::parse_addr(addr)?)?;
    if !a.quiet {
        eprintln!(
            "[heapflow_foxglove] live view on {}: in Foxglove, Open connection → Foxglove \
             WebSocket → {}, then import assets/foxglove/heapflow.json as the layout",
            server.addr(),
            server.url()
        );
    }
    Ok(Some(Arc::new(server)))
}

fn sim_node(file: Option<&Path>, a: &NodeArgs) -> Result<()> {
    let mut scene = load_scene(file)?;
    apply_overrides(&mut scene, a.duration, a.seed)?;
    heapflow::run::check_memory(&scene, a.force.force)?;
    let env = RosEnv::from_env()?;
    let live = live_server(a)?;
    let node = SimNode::new(&env.context()?, &scene)?;
    let bridge = match &live {
        Some(server) => {
            let b = RunningBridge::start(&env.context()?, server.clone())?;
            // The view starts with the first profile.
            node.wait_for_subscribers(1, false, std::time::Duration::from_secs(10))?;
            Some(b)
        }
        None => None,
    };
    let stop = stop_flag()?;
    let r = node.run(&scene, &node_options(a), &stop);
    node.shutdown();
    if let Some(b) = bridge {
        b.finish()?;
    }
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
    unshare.arg(if nix::unistd::getuid().is_root() {
        "-n"
    } else {
        "-rn"
    });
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
    let cfg = heapflow::ros::launch_file::LaunchFile::analysis_only(&text, &origin)?;
    let stop = stop_flag()?;
    let ctx = RosEnv::from_env()?.context()?;
    let mut node = heapflow::ros::analysis_node::AnalysisNode::new(&ctx, cfg)?;
    eprintln!("[heapflow_analysis] analysing /profile into /flow and /ndt_fit; Ctrl-C to stop");
    while !stop.load(Ordering::SeqCst) {
        if node.poll()? == 0 {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }
    // What is waiting, for at most half a second: Ctrl-C ends a busy node too.
    let draining = std::time::Instant::now();
    while node.poll()? > 0 && draining.elapsed() < std::time::Duration::from_millis(500) {}
    node.flush()?;
    eprintln!(
        "[heapflow_analysis] received {} profiles, analysed {} ({} refused), published {} \
         /ndt_fit; {} input samples did not decode; {} velocity profiles received, {} \
         dropped waiting for their /profile",
        node.received,
        node.analysed,
        node.rejected,
        node.fits_published,
        node.undecodable.count,
        node.velocity_profiles_received,
        node.velocity_profiles_dropped()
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
    let bad = rec.undecodable();
    let s = rec.finish()?;
    eprintln!(
        "bag: {} ({} messages); {bad} samples did not decode and were dropped",
        s.dir.display(),
        s.message_count
    );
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
        times,
        protocol,
        shear_band_depth,
    } = a;
    let (input, out) = (input.as_path(), out.as_path());
    let opts = heapflow::studies::analyze::AnalyzeOptions {
        geometry: geometry.map(Into::into),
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
        flux_form: flux_form.map(Into::into),
        fit_start,
        times: times.map(Into::into),
        protocol: protocol.map(Into::into),
        shear_band_window: shear_band_depth
            .map(heapflow::analysis::shear_band::FitWindow::depth)
            .transpose()
            .map_err(|e| anyhow::anyhow!("--shear-band-depth: {e}"))?,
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
        "protocol {}, times {}: the estimates of {} scans enter the fits",
        r.protocol.map_or("none", |p| p.name()),
        r.times.name(),
        r.fit_scans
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
    if let Some(m) = &r.mu_free {
        if m.valid {
            eprintln!(
                "Eq. (1), mu free, same points: c = {:.4} ± {:.4}, mu = {:.3} ± {:.3} ({} points)",
                m.c, m.c_err, m.mu, m.mu_err, m.n_points
            );
        } else {
            eprintln!(
                "Eq. (1), mu free, same points: not fitted ({} points)",
                m.n_points
            );
        }
    }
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
    // Ctrl-C or SIGTERM: before the bag exists, exit at once; after, the run stops at
    // its next output step and finalizes the bag, and the process exits 130 below.
    let interrupt = Arc::new(heapflow::run::Interrupt::default());
    let i = interrupt.clone();
    ctrlc::set_handler(move || {
        if i.signal() {
            eprintln!(
                "heapflow: {}",
                heapflow::run::RunError::InterruptedBeforeBag
            );
            std::process::exit(130);
        }
    })
    .context("installing the Ctrl-C handler")?;
    let opts = RunOptions {
        interrupt: Some(interrupt),
        threads: args.threads,
        quiet: args.quiet,
        load_pile: args.pile,
        save_pile: args.save_pile,
        overwrite: args.force.force,
        checkpoint_every_s: args.checkpoint_every,
        stop_after_checkpoint: args.stop_after_checkpoint,
    };
    let result = match &args.resume {
        Some(dir) => {
            let given = match args.scene.as_deref() {
                Some(p) => Some(load_scene(Some(p))?),
                None => None,
            };
            heapflow::run::resume_run(dir, given.as_ref(), &opts)
        }
        None => {
            let mut scene = load_scene(args.scene.as_deref())?;
            apply_overrides(&mut scene, args.duration, args.seed)?;
            heapflow::run::check_memory(&scene, args.force.force)?;
            let out = bag_dir(args.out)?;
            run_to_bag(&scene, &out, &opts).map(|r| (scene, r))
        }
    };
    match result {
        Ok((scene, r)) => {
            // Under mpirun rank 0 reports; the others wrote nothing.
            if heapflow::ranks::is_root() {
                print::run_summary(&scene, &r);
            }
            Ok(())
        }
        // Asked for (tests): not a failure.
        Err(e @ heapflow::run::RunError::Stopped { .. }) => {
            eprintln!("note: {e}");
            Ok(())
        }
        // Ctrl-C or SIGTERM: the bag is finalized; exit as an interrupted program does.
        Err(e @ heapflow::run::RunError::Interrupted { .. }) => {
            eprintln!("heapflow: {e}");
            std::process::exit(130);
        }
        Err(heapflow::run::RunError::InterruptedBeforeBag) => std::process::exit(130),
        Err(e) => Err(e.into()),
    }
}

fn campaign(a: CampaignArgs) -> Result<()> {
    use heapflow::studies::campaign as c;
    if let Some(dirs) = &a.aggregate {
        let files = c::aggregate(dirs, &a.out)?;
        println!(
            "merged {} campaign directories into {} ({} files)",
            dirs.len(),
            a.out.display(),
            files.len()
        );
        return Ok(());
    }
    let path = a.campaign.as_deref().context("a campaign file is needed")?;
    let campaign = c::Campaign::from_file(path)?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let opts = c::CampaignOptions {
        exe: std::env::current_exe().context("finding the heapflow binary")?,
        jobs: a.jobs.unwrap_or(cores),
        threads: a.threads,
        shard: a.shard,
        resume: a.resume,
        retry_failed: a.retry_failed,
        cache_dir: a
            .cache_dir
            .clone()
            .unwrap_or_else(heapflow::io::pile_cache::default_cache_dir),
        quiet: a.quiet,
        store: a.store.clone(),
    };
    if a.dry_run {
        let runs = a.store.clone().unwrap_or_else(|| a.out.join("runs"));
        print!("{}", c::dry_run(&campaign, &runs, opts.shard)?);
        return Ok(());
    }
    let stop = stop_flag()?;
    let r = c::run_campaign(&campaign, &a.out, &opts, stop)?;
    println!(
        "campaign {}: {} runs in this shard: {} finished before, {} analysed again, {} done, \
         {} failed now; tables in {}",
        campaign.name,
        r.runs,
        r.skipped,
        r.reanalysed,
        r.done,
        r.failed,
        a.out.display()
    );
    if r.stopped {
        std::process::exit(130);
    }
    Ok(())
}

fn main() {
    // Under mpirun: join the other ranks (or refuse, in a build without MPI).
    let _ranks = match heapflow::ranks::init() {
        Ok(g) => g,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    };
    // HEAPFLOW_LOG=rustdds=info (env_logger's filter syntax): the DDS layer's log lines
    // on stderr, e.g. why a matched reader was lost. Unset: no logger, nothing printed.
    if let Ok(spec) = std::env::var("HEAPFLOW_LOG") {
        env_logger::Builder::new()
            .parse_filters(&spec)
            .format_timestamp_millis()
            .init();
    }
    // Errors are for users: the message and its causes, no backtrace.
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e:#}");
        // The other ranks may wait for this one in a collective operation.
        heapflow::ranks::abort_others(1);
        std::process::exit(1);
    }
    // `_ranks` finalizes MPI as it goes out of scope here.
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
            checkpoint_every,
            resume,
            stop_after_checkpoint,
            threads,
            quiet,
            force,
        }) => {
            let (n, t, out) = if let Some(pile) = resume {
                let (_, n, t) =
                    heapflow::run::resume_pile(&pile, threads, quiet, stop_after_checkpoint)?;
                (n, t, pile)
            } else {
                let out = out.expect("clap requires --out without --resume");
                let mut scene = load_scene(scene.as_deref())?;
                if let Some(s) = seed {
                    let v = i64::try_from(s).context("--seed is too large")?;
                    override_key(&mut scene, "seed", "--seed", ParamValue::Integer(v))?;
                }
                if scene.grains.is_some() {
                    bail!("this scene places explicit grains (`grains:`); it has no pile to build");
                }
                heapflow::run::check_memory(&scene, force.force)?;
                let ck = heapflow::run::PileCheckpoints {
                    every_s: checkpoint_every,
                    stop_after: stop_after_checkpoint,
                };
                let (n, t) =
                    heapflow::run::build_pile(&scene, &out, threads, quiet, force.force, ck)?;
                (n, t, out)
            };
            eprintln!(
                "pile: {n} grains settled in {t:.3} s simulated; saved to {}",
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
            if isolated && node.foxglove.is_some() {
                bail!(
                    "--foxglove with --isolated: the private namespace has a loopback of its \
                     own, which Foxglove on this machine cannot reach; run without --isolated \
                     and with ROS_LOCALHOST_ONLY=1 to keep DDS on this machine"
                );
            }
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
            match (action, value) {
                (ParamAction::Get, None) => {
                    println!("{:?}", pc.get(&node, &name, t)?);
                    Ok(())
                }
                (ParamAction::Set, Some(v)) => {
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
        Some(Command::Bag {
            action: BagAction::Repair { dir },
        }) => bag_repair(&dir),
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
        Some(Command::View {
            bag,
            foxglove,
            rate,
            quiet,
        }) => {
            let opts = heapflow::ros::foxglove::ViewOptions {
                addr: heapflow::ros::foxglove::parse_addr(
                    foxglove
                        .as_deref()
                        .unwrap_or(heapflow::ros::foxglove::DEFAULT_ADDR),
                )?,
                rate,
                quiet,
            };
            let stop = stop_flag()?;
            let n = heapflow::ros::foxglove::view(&bag, &opts, &stop)?;
            if !quiet {
                eprintln!(
                    "[heapflow_foxglove] sent {n} messages from {}",
                    bag.display()
                );
            }
            Ok(())
        }
        Some(Command::Analyze(a)) => analyze(a),
        Some(Command::Campaign(a)) => campaign(a),
        Some(Command::CampaignRun { dir, reanalyse }) => match reanalyse {
            true => heapflow::studies::campaign::reanalyse_worker(&dir),
            false => heapflow::studies::campaign::run_worker(&dir),
        },
        Some(Command::Bench {
            scene,
            steps,
            json,
            after_ramp,
            compare,
            study,
            force,
        }) => {
            let sc = load_scene(Some(&scene))?;
            heapflow::run::check_memory(&sc, force.force)?;
            let opts = heapflow::studies::bench::BenchOptions {
                steps,
                threads: study.threads,
                cache_dir: study.cache_dir(),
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
            // Under mpirun rank 0 reports.
            if !heapflow::ranks::is_root() {
                return Ok(());
            }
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
            study,
        }) => {
            let sc = load_scene(Some(&scene))?;
            let mut opts = heapflow::studies::tradeoff::TradeoffOptions::new(study.cache_dir());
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
            opts.threads = study.threads;
            let r = heapflow::studies::tradeoff::tradeoff(
                &sc,
                &scene.display().to_string(),
                &out,
                &opts,
            )?;
            print::study(&r.summary, &r.files);
            Ok(())
        }
        Some(Command::CompareTiers {
            scene,
            out,
            vib_s,
            every_s,
            ndt_start,
            study,
        }) => {
            let sc = load_scene(Some(&scene))?;
            let opts = heapflow::studies::compare_tiers::CompareOptions {
                vib_s,
                every_s,
                ndt_start: heapflow::studies::compare_tiers::NdtStart::from(ndt_start),
                threads: study.threads,
                cache_dir: study.cache_dir(),
            };
            let r = heapflow::studies::compare_tiers::compare_tiers(
                &sc,
                &scene.display().to_string(),
                &out,
                &opts,
            )?;
            print::study(&r.summary, &r.files);
            Ok(())
        }
        Some(Command::SceneKeys) => {
            print!("{}", heapflow::scene::markdown_table());
            Ok(())
        }
    }
}

/// `heapflow bag repair DIR`.
fn bag_repair(dir: &std::path::Path) -> Result<()> {
    use heapflow::io::bag::{Repaired, repair};
    match repair(dir)? {
        Repaired::AlreadyFinished => {
            println!("{} is already finished; nothing to repair", dir.display());
        }
        Repaired::Rewritten {
            recovery,
            dropped,
            backup,
            summary,
        } => {
            if let Some(r) = recovery {
                println!("{r}");
            }
            for d in &dropped {
                println!("{d}");
            }
            println!(
                "repaired {}: {} messages in {} ({} s of log time); the old file is {}",
                dir.display(),
                summary.message_count,
                summary.mcap_path.display(),
                summary.duration_ns as f64 * 1e-9,
                backup.display()
            );
        }
    }
    Ok(())
}
