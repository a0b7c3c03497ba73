//! What the commands print about a finished run or study.

use heapflow::run::{ContinuumReport, DemReport, RunReport};
use heapflow::scene::Scene;
use std::path::PathBuf;

/// A study's summary on stdout, then the files it wrote.
pub fn study(summary: &str, files: &[PathBuf]) {
    print!("{summary}");
    for f in files {
        println!("wrote {}", f.display());
    }
}

/// The run's summary on stderr: the tier's account, then the bag's topics.
pub fn run_summary(scene: &Scene, r: &RunReport) {
    if let Some(c) = r.continuum() {
        ndt_run(scene, r, c);
    } else if let Some(d) = r.dem() {
        dem_run(r, d);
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
}

/// A DEM run: settling, the vibration run and the stages' split.
fn dem_run(r: &RunReport, d: &DemReport) {
    eprintln!(
        "{}D: {} grains settled in {:.3} s simulated ({} steps, {:.1} s wall); vibrated {:.3} s \
         ({} steps of {:.3e} s, t_col {:.3e} s) in {:.1} s wall, {:.3e} particle-steps/s; \
         {} grains left on the disk",
        r.dimension,
        d.grains_at_start,
        d.settle_s,
        d.settle_steps,
        r.settle_wall_s,
        d.steps as f64 * d.dt_s,
        d.steps,
        d.dt_s,
        d.t_col_s,
        r.run_wall_s,
        d.particle_steps_per_s,
        d.grains_at_end
    );
    let t = &d.timers;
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

/// A `model: ndt` run: the continuum tier's account.
fn ndt_run(scene: &Scene, r: &RunReport, c: &ContinuumReport) {
    eprintln!(
        "{}D model: ndt (c = {}, mu = {}, {} cells): vibrated {:.3} s in {} implicit steps \
         ({} retried, {} Newton iterations) in {:.3} s wall ({:.4} wall s per simulated s); \
         volume as filled {:.6e}, relaxed {:.6e}, at the end {:.6e}, {:.6e} over the rim \
         during the run, balance drift {:.1e}",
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
}
