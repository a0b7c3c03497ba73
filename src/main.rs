//! The `heapflow` command line: a thin adapter over the library.
//!
//! `heapflow` with no arguments runs the embedded default scene (`launch_configs/
//! default.yaml`) and records it into a new bag under `bags/`.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use heapflow::run::{RunOptions, run_to_bag};
use heapflow::scene::{ParamValue, Scene};
use std::path::{Path, PathBuf};

/// The default scene, embedded so the binary runs without the source tree.
const DEFAULT_SCENE: &str = include_str!("../launch_configs/default.yaml");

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
    // The time-step rule needs the collision time; check it here so the error names
    // the file.
    heapflow::sim::time_step(&scene).map_err(|mut e| {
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

fn sim(args: SimArgs) -> Result<()> {
    let mut scene = load_scene(args.scene.as_deref())?;
    if let Some(d) = args.duration {
        override_key(
            &mut scene,
            "duration_s",
            "--duration",
            ParamValue::Double(d),
        )?;
    }
    if let Some(s) = args.seed {
        let v = i64::try_from(s).context("--seed is too large")?;
        override_key(&mut scene, "seed", "--seed", ParamValue::Integer(v))?;
    }
    let out = args
        .out
        .unwrap_or_else(|| PathBuf::from("bags").join(format!("heapflow-{}", utc_stamp())));
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    let opts = RunOptions {
        threads: args.threads,
        quiet: args.quiet,
        load_pile: args.pile,
        save_pile: args.save_pile,
    };
    let r = run_to_bag(&scene, &out, &opts)?;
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

fn main() {
    // Errors are for users: the message and its causes, no backtrace.
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        None => sim(SimArgs::default()),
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
        Some(Command::SceneKeys) => {
            print!("{}", heapflow::scene::markdown_table());
            Ok(())
        }
    }
}
