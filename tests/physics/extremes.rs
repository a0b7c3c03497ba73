//! Numerical stability at the extremes of the scene table (issue 5, part 4): every
//! scene parameter at both ends of its accepted range runs without NaN, without grains
//! tunnelling through the base or each other, and with bounded energy; where the
//! physics ends, heapflow says so in words.
//!
//! Every run goes through the library's [`Simulation`] (as `heapflow sim` does) on a
//! small scene, and [`Watch`] checks the grain state at every output step:
//! - positions, velocities and spins are finite;
//! - no free grain's centre lies more than [`BELOW_BASE_TOL`] below the vibrating base's
//!   surface (over the disk, away from its rim): none has passed through the base;
//! - no two grains overlap by more than heapflow's limit, 10 % of d, counted by brute
//!   force here, independently of the neighbour list: none has passed through another;
//! - energy balance: the free grains' kinetic + potential + elastic energy never exceeds
//!   what they started with plus the work the vibrating base has done on them (summed
//!   step by step from the base grains' contact forces and velocities), within 0.1 %;
//! - the grain count adds up: on the disk + removed = at the start, every removed id is
//!   gone from the store and removed once, and `/vibration` says the same.
//!
//! The accepted ranges (from `src/scene/params.rs`): restitution [0.01, 1], friction
//! [0, 10], k_n [1e2, 1e8] m g/d, amplitude [0, 10] mm, frequency (0, 1e4] Hz,
//! dt_over_tcol (0, 0.5] (above 0.05 only with `integrator.allow_large_dt`). Γ is no key:
//! it follows from A and f.
//!
//! Slow tests are `#[ignore]`d with their measured wall time (2 cores, `--release`)
//! and listed in docs/testing.md; run them with `cargo test --release --test physics --
//! --ignored extremes::`.

use crate::common;
use heapflow::Simulation;
use heapflow::dem::dim::{Dim, Dim2, Dim3, Quantity};
use heapflow::scene::{GrainSpec, Scene};
use heapflow::tier::core::{Output, Quiet, SimError, Start};
use heapflow::{RunOptions, run_to_bag};
use std::f64::consts::PI;
use std::time::Instant;

/// Grain diameter of every scene here [mm] (the default d).
const D_MM: f64 = 0.5;

/// How far a free grain's centre may lie below the base surface [d]: a small grain in
/// a pocket of the 3D base's square lattice sits with its centre 0.02 d below z = 0;
/// one that has passed through the base is at least half a diameter below.
const BELOW_BASE_TOL: f64 = 0.1;

/// heapflow's overlap limit [d] (`CheckLimits::max_overlap`).
const MAX_OVERLAP: f64 = 0.1;

/// A small scene: the default one with a 3 mm disk (a 2D pile of ~30 grains), short
/// settling, a 0.05 s ramp and 0.1 s of vibration, then `overrides` (dotted key, text).
fn small_scene(overrides: &[(&str, &str)]) -> Scene {
    let mut s = Scene::default();
    for (k, v) in [
        ("base.radius_mm", "3.0"),
        ("pile.min_settle_s", "0.02"),
        ("pile.max_settle_s", "3.0"),
        ("vibration.ramp_s", "0.05"),
        ("duration_s", "0.1"),
    ]
    .iter()
    .chain(overrides)
    {
        s.set_param_str(k, v)
            .unwrap_or_else(|e| panic!("small scene, {k} = {v}: {e}"));
    }
    s
}

/// A hexagonally packed 2D heap of explicit grains of diameter d resting in the grooves
/// of the base (whose grains sit at half-integer x for an even count across, as on every
/// disk here): rows of `width`, `width - 1`, ... grains, `rows` of them, the bottom row
/// in the grooves at integer x, each row 1e-3 d above contact. Returns the grains in mm.
fn hex_heap(width: usize, rows: usize) -> Vec<GrainSpec> {
    let gap = 1e-3;
    // A grain of diameter 1 in a groove of the base (base grains of diameter 1 at
    // z = -1/2, 1 apart) has its centre at sqrt(1 - 1/4) - 1/2.
    let z0 = (0.75f64).sqrt() - 0.5 + gap;
    let dz = (0.75f64).sqrt() + gap;
    let x0 = -((width / 2) as f64);
    let mut out = Vec::new();
    for k in 0..rows.min(width) {
        for j in 0..width - k {
            let x = x0 + 0.5 * k as f64 + j as f64;
            out.push(GrainSpec::at(x * D_MM, (z0 + k as f64 * dz) * D_MM, D_MM));
        }
    }
    out
}

/// A scene of explicit grains on the vibrated base of radius `radius_mm`, then
/// `overrides`.
fn explicit_scene(grains: Vec<GrainSpec>, radius_mm: f64, overrides: &[(&str, &str)]) -> Scene {
    let mut s = small_scene(&[("base.radius_mm", &radius_mm.to_string())]);
    s.grains = Some(grains);
    s.base.enabled = true;
    for (k, v) in overrides {
        s.set_param_str(k, v)
            .unwrap_or_else(|e| panic!("explicit scene, {k} = {v}: {e}"));
    }
    s.validate().expect("explicit scene is valid");
    s
}

/// Mechanical energy of the free grains: kinetic (translation + rotation) +
/// potential (relative to z = 0) + elastic (the contact springs) [m g d].
fn energy<D: Dim>(sim: &Simulation<D>) -> f64 {
    let g = &sim.world.grains;
    g.kinetic_energy() + g.potential_energy(&sim.world.gravity) + sim.world.elastic_energy()
}

/// Power the vibrating base delivers to the grains now [m g d / sqrt(d/g)]: minus the
/// contact force on each base grain (its force less its weight) dotted with its velocity.
fn base_power<D: Dim>(sim: &Simulation<D>) -> f64 {
    let g = &sim.world.grains;
    let gravity = sim.world.gravity;
    (0..g.n_static)
        .map(|i| -(g.force[i] - gravity * g.mass[i]).dot(&g.vel[i]))
        .sum()
}
/// What a checked run saw.
#[derive(Debug, Default)]
struct Watch {
    /// Free grains at the start of the vibration run.
    n_start: usize,
    /// Free grains at the end.
    n_end: usize,
    /// Grains removed during the vibration run, and before it (settling).
    removed: usize,
    n_removed_before: usize,
    /// Energy at the start, and the largest seen [m g d].
    e0: f64,
    e_max: f64,
    /// Work the base has done on the grains so far [m g d].
    work: f64,
    /// Largest excess seen of the energy over the balance, E(t) - (E(0) + W(t)) [m g d]
    /// (negative: dissipation; None when the run's energy was not balanced: runs driven
    /// output by output).
    excess: Option<f64>,
    /// Largest overlap seen [d].
    max_overlap: f64,
    /// Lowest free grain centre relative to the base surface [d] (over the disk).
    min_above_base: f64,
    /// Highest grain top at the start, and the highest seen during the run [d].
    top0: f64,
    top_max: f64,
    /// Largest grain speed seen [sqrt(g d)].
    max_speed: f64,
    /// State checks made, and outputs seen.
    checks: usize,
    profiles: usize,
    velocity_profiles: usize,
    vibration: usize,
    /// Steps and wall time of the vibration run [s].
    steps: u64,
    wall_s: f64,
    warnings: Vec<String>,
}

/// Highest grain top [d].
fn top<D: Dim>(sim: &Simulation<D>) -> f64 {
    let g = &sim.world.grains;
    (g.n_static..g.len())
        .map(|i| D::z(&g.pos[i]) + g.radius[i])
        .fold(f64::NEG_INFINITY, f64::max)
}

impl Watch {
    /// Checks the state of `sim` now; panics naming the check, the grain and the time.
    fn check<D: Dim>(&mut self, sim: &Simulation<D>, what: &str, all_pairs: bool) {
        self.checks += 1;
        let w = &sim.world;
        let g = &w.grains;
        let t = sim.bag_time_s();
        let zb = w.drive.displacement(w.time);
        let rim = w.edge.map_or(f64::INFINITY, |e| e - 1.0);
        for i in g.n_static..g.len() {
            assert!(
                g.pos[i].is_finite() && g.vel[i].is_finite() && g.omega[i].is_finite(),
                "{what}: grain {} is not finite at t = {t} s: {:?} {:?}",
                g.id[i],
                g.pos[i],
                g.vel[i]
            );
            self.max_speed = self.max_speed.max(g.vel[i].norm2().sqrt());
            if D::radial(&g.pos[i]) < rim {
                let above = D::z(&g.pos[i]) - zb;
                self.min_above_base = self.min_above_base.min(above);
                assert!(
                    above > -BELOW_BASE_TOL,
                    "{what}: grain {} tunnelled into the base at t = {t} s: centre {above:.3} d \
                     below the base surface at r = {:.3} d",
                    g.id[i],
                    -D::radial(&g.pos[i])
                );
            }
        }
        if all_pairs {
            let worst = max_overlap::<D>(&g.pos, &g.radius, g.n_static);
            self.max_overlap = self.max_overlap.max(worst.0);
            assert!(
                worst.0 <= MAX_OVERLAP,
                "{what}: grains {} and {} overlap by {:.3} d at t = {t} s (limit {MAX_OVERLAP})",
                g.id[worst.1],
                g.id[worst.2],
                worst.0
            );
        }
        let e = energy(sim);
        self.e_max = self.e_max.max(e);
        if let Some(x) = self.excess {
            // Energy balance: the grains have at most what they started with plus what
            // the base gave them (collisions and friction only dissipate; grains that
            // left took theirs along). The tolerance covers the step's O(dt^2) error.
            let tol = 1e-3 * (self.e0.abs() + self.work.abs()) + 1e-4 * self.n_start as f64;
            let excess = e - (self.e0 + self.work);
            self.excess = Some(x.max(excess));
            assert!(
                excess <= tol,
                "{what}: energy {e:.6e} m g d at t = {t} s exceeds start {:.6e} + base work \
                 {:.6e} (+ tolerance {tol:.1e}): energy is being created",
                self.e0,
                self.work
            );
        }
        self.top_max = self.top_max.max(top(sim));
        // The count adds up, and removed grains are really gone.
        let gone = w.removed.len();
        assert_eq!(
            g.n_free() + gone,
            self.n_start + self.n_removed_before,
            "{what}: grains on the disk + removed != at the start"
        );
        let mut ids: Vec<u32> = w.removed.iter().map(|r| r.0).collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), gone, "{what}: a grain was removed twice");
        assert!(
            g.id.iter().all(|i| ids.binary_search(i).is_err()),
            "{what}: a removed grain is still in the store"
        );
        self.removed = gone - self.n_removed_before;
    }
}

/// The largest overlap among all pairs but static-static, as (overlap [d], i, j):
/// brute force when small, else a sweep along x (only pairs closer than 2 r_max in x
/// can touch).
fn max_overlap<D: Dim>(pos: &[D::V], radius: &[f64], n_static: usize) -> (f64, usize, usize) {
    let n = pos.len();
    let mut worst = (0.0, 0, 0);
    let mut consider = |i: usize, j: usize| {
        if i < n_static && j < n_static {
            return;
        }
        let o = radius[i] + radius[j] - (pos[i] - pos[j]).norm2().sqrt();
        if o > worst.0 {
            worst = (o, i, j);
        }
    };
    if n <= 3000 {
        for i in 0..n {
            for j in i + 1..n {
                consider(i, j);
            }
        }
    } else {
        let r_max = radius.iter().copied().fold(0.0, f64::max);
        let x = |i: usize| D::comp(&pos[i], 0);
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| x(a).total_cmp(&x(b)));
        for a in 0..n {
            for b in a + 1..n {
                let (i, j) = (order[a], order[b]);
                if x(j) - x(i) > 2.0 * r_max {
                    break;
                }
                consider(i, j);
            }
        }
    }
    worst
}

fn start_watch<D: Dim>(sim: &Simulation<D>) -> Watch {
    let mut w = Watch {
        n_start: sim.world.grains.n_free(),
        n_removed_before: sim.world.removed.len(),
        min_above_base: f64::INFINITY,
        warnings: sim.warnings.clone(),
        e0: energy(sim),
        top0: top(sim),
        ..Watch::default()
    };
    w.top_max = w.top0;
    w.e_max = w.e0;
    w
}

/// Runs `scene` from its pile (or explicit grains) to the end, step by step, adding up
/// the base's work and checking the state and the energy balance about every
/// millisecond simulated and at the end (all-pairs overlaps too when `all_pairs`).
/// Errors are heapflow's own refusals and blow-ups, in its words.
fn run_checked<D: Dim>(scene: &Scene, all_pairs: bool) -> Result<Watch, SimError> {
    let mut sim = Simulation::<D>::prepare(scene, Start::Build, &mut Quiet)?;
    // The first call starts the drive (and gives the outputs at t = 0).
    sim.advance()?;
    // Starting the drive widened the base's cut-off and invalidated the neighbour list,
    // which the elastic energy is counted over; build it now (the same list the first
    // step would build, history re-attached by id) so the start energy holds the
    // springs' energy.
    if !sim.world.nlist.valid {
        let w = &mut sim.world;
        w.nlist.build(&w.grains);
    }
    let mut w = start_watch(&sim);
    w.excess = Some(f64::NEG_INFINITY);
    let what = format!("{}D scene", scene.dimension);
    let dt = sim.world.dt;
    let every = ((1e-3 / (dt * sim.units.time_s)) as u64).max(1);
    let t0 = Instant::now();
    // Trapezoidal rule over the steps (second order, as the integrator).
    let mut p_prev = 0.0;
    while !sim.finished() {
        sim.world.step().map_err(|b| {
            SimError::BlowUp(heapflow::tier::dem::describe_blowup::<D>(
                &b,
                &sim.units,
                0.0,
                sim.world.law.variant,
            ))
        })?;
        let p = base_power(&sim);
        w.work += 0.5 * (p + p_prev) * dt;
        p_prev = p;
        if sim.world.steps.is_multiple_of(every) {
            w.check(&sim, &what, all_pairs);
        }
    }
    w.wall_s = t0.elapsed().as_secs_f64();
    w.steps = sim.run_steps();
    w.n_end = sim.world.grains.n_free();
    w.check(&sim, &what, true);
    eprintln!("{what}: {w:?}");
    Ok(w)
}

/// Runs `scene` as `heapflow sim` does, output by output ([`Simulation::advance`]),
/// checking every output and the grain state at each (no energy balance: the base's
/// work is not seen between outputs).
fn run_outputs<D: Dim>(scene: &Scene) -> Result<Watch, SimError> {
    let mut sim = Simulation::<D>::prepare(scene, Start::Build, &mut Quiet)?;
    let mut w = start_watch(&sim);
    let what = format!("{}D scene", scene.dimension);
    let t0 = Instant::now();
    loop {
        let outs = sim.advance()?;
        if outs.is_empty() && sim.finished() {
            break;
        }
        for o in &outs {
            match o {
                Output::Profile(p) => {
                    w.profiles += 1;
                    assert!(
                        p.heights.iter().all(|h| !h.is_infinite()),
                        "{what}: infinite profile height"
                    );
                }
                Output::VelocityProfile(v) => {
                    w.velocity_profiles += 1;
                    assert!(
                        v.height.iter().all(|h| h.is_finite())
                            && v.v_t.iter().all(|x| !x.is_infinite())
                            && v.occupancy.iter().all(|x| x.is_finite()),
                        "{what}: velocity profile with infinite values: {v:?}"
                    );
                }
                Output::Vibration(v) => {
                    w.vibration += 1;
                    assert_eq!(
                        v.grains_on_disk as usize,
                        sim.world.grains.n_free(),
                        "{what}: /vibration grains_on_disk"
                    );
                    assert_eq!(
                        v.grains_on_disk as usize + v.grains_removed as usize,
                        w.n_start,
                        "{what}: /vibration on disk + removed"
                    );
                    assert!(v.gamma.is_finite() && v.displacement.is_finite());
                }
                _ => {}
            }
        }
        w.check(&sim, &what, true);
    }
    w.wall_s = t0.elapsed().as_secs_f64();
    w.steps = sim.run_steps();
    w.n_end = sim.world.grains.n_free();
    eprintln!("{what}: {w:?}");
    Ok(w)
}

/// Builds, settles and vibrates the small pile with `overrides`, checked as
/// [`run_checked`] does; panics on heapflow's errors.
fn pile_run(overrides: &[(&str, &str)]) -> Watch {
    let s = small_scene(overrides);
    run_checked::<Dim2>(&s, true).unwrap_or_else(|e| panic!("{overrides:?}: {e}"))
}

// --- restitution: issue 0.05 and 0.999, table [0.01, 1] ---------------------------

#[test]
fn restitution_0_05_pile_vibrates_without_nan_tunnelling_or_energy_growth() {
    let w = pile_run(&[("contact.restitution", "0.05")]);
    assert!(w.n_start > 20 && w.checks > 100, "{w:?}");
}

#[test]
fn restitution_0_999_pile_vibrates_without_nan_tunnelling_or_energy_growth() {
    let w = pile_run(&[("contact.restitution", "0.999")]);
    // Nearly elastic grains settle as a gas: how many of the 28 stay on this small disk
    // is chaotic (any round-off change moves it; 20 and 21 have been seen).
    assert!(w.n_start > 10, "{w:?}");
}

#[test]
fn restitution_table_ends_0_01_and_1_run_clean() {
    pile_run(&[("contact.restitution", "0.01")]);
    pile_run(&[("contact.restitution", "1.0")]);
}

#[test]
fn restitution_outside_the_table_is_refused_naming_the_key() {
    for v in ["0.005", "1.01"] {
        let e = Scene::default()
            .set_param_str("contact.restitution", v)
            .unwrap_err();
        assert_eq!(e.key.as_deref(), Some("contact.restitution"), "{e}");
        assert!(e.to_string().contains("[0.01, 1]"), "{e}");
    }
}

// --- friction: issue 0 and 2, table [0, 10] ----------------------------------------

#[test]
fn friction_0_pile_vibrates_clean() {
    pile_run(&[("contact.friction", "0.0")]);
}

#[test]
fn friction_2_and_table_end_10_piles_vibrate_clean() {
    pile_run(&[("contact.friction", "2.0")]);
    pile_run(&[("contact.friction", "10.0")]);
}

// --- k_n: issue 1e3 and 1e7 (with its dt), table [1e2, 1e8] --------------------------

/// A 38-grain hexagonal heap (rows of 11, 10, 9, 8) on a 3 mm disk: explicit grains
/// need no settling, which at k_n = 1e7 would take most of a minute.
fn heap_scene(overrides: &[(&str, &str)]) -> Scene {
    let mut o = vec![("duration_s", "0.03"), ("vibration.ramp_s", "0.01")];
    o.extend_from_slice(overrides);
    explicit_scene(hex_heap(11, 4), 3.0, &o)
}

#[test]
fn k_n_1e3_pile_vibrates_clean() {
    pile_run(&[("contact.k_n", "1e3")]);
}

#[test]
fn k_n_table_end_1e2_pile_stops_in_words_but_a_single_layer_runs() {
    // At k_n = 1e2 the pile's own weight and the settling impacts press grains more
    // than 10 % of d into each other: heapflow stops while settling and says why; the
    // prepare-time warning would have said so for the drive as well.
    let s = small_scene(&[("contact.k_n", "1e2")]);
    assert!(heapflow::tier::warnings::impact_warning(&s).is_some());
    let e = Simulation::<Dim2>::prepare(&s, Start::Build, &mut Quiet)
        .err()
        .expect("a k_n = 1e2 pile cannot settle")
        .to_string();
    assert!(
        e.contains("while settling") && e.contains("contact springs are too soft"),
        "{e}"
    );
    // One layer of grains on the base, gently driven (Γ = 2), is within its reach.
    let a = format!("{}", amplitude_mm(2.0, 200.0));
    let s = explicit_scene(
        hex_heap(11, 1),
        3.0,
        &[("contact.k_n", "1e2"), ("vibration.amplitude_mm", &a)],
    );
    let w = run_checked::<Dim2>(&s, true).unwrap();
    assert!(w.max_overlap < MAX_OVERLAP, "{w:?}");
}

#[test]
fn k_n_1e7_heap_vibrates_clean_with_a_step_scaled_to_its_collision_time() {
    let soft = heapflow::tier::time_step::time_step(&heap_scene(&[])).unwrap();
    let stiff_scene = heap_scene(&[("contact.k_n", "1e7")]);
    let stiff = heapflow::tier::time_step::time_step(&stiff_scene).unwrap();
    // t_col ~ 1/sqrt(k_n) (the damping factor depends on e only).
    let ratio = soft.dt / stiff.dt;
    assert!(
        (ratio / 1e3f64.sqrt() - 1.0).abs() < 1e-9,
        "dt ratio {ratio}"
    );
    let w = run_checked::<Dim2>(&stiff_scene, true).unwrap();
    assert!(w.max_overlap < 1e-3, "k_n = 1e7 keeps overlaps tiny: {w:?}");
}

#[test]
fn k_n_table_end_1e8_heap_vibrates_clean() {
    let w = run_checked::<Dim2>(
        &heap_scene(&[("contact.k_n", "1e8"), ("duration_s", "0.01")]),
        true,
    )
    .unwrap();
    assert!(w.max_overlap < 1e-3, "{w:?}");
}

#[test]
fn k_n_1e7_with_dt_of_a_fifth_of_t_col_is_refused_in_words_unless_allowed() {
    let s = heap_scene(&[("contact.k_n", "1e7"), ("integrator.dt_over_tcol", "0.2")]);
    let e = Simulation::<Dim2>::prepare(&s, Start::Build, &mut Quiet)
        .err()
        .expect("dt = t_col/5 must be refused");
    let text = e.to_string();
    assert!(
        text.contains("integrator.dt_over_tcol")
            && text.contains("t_col/20")
            && text.contains("allow_large_dt"),
        "{text}"
    );
}

/// The heap at k_n = 1e7 with dt = `ratio` t_col, allowed.
fn large_dt_heap(ratio: &str) -> Scene {
    heap_scene(&[
        ("contact.k_n", "1e7"),
        ("integrator.dt_over_tcol", ratio),
        ("integrator.allow_large_dt", "true"),
    ])
}

#[test]
fn k_n_1e7_with_dt_of_a_fifth_of_t_col_allowed_warns_in_words_and_stays_balanced() {
    let s = large_dt_heap("0.2");
    let sim = Simulation::<Dim2>::prepare(&s, Start::Build, &mut Quiet).unwrap();
    assert!(
        sim.warnings
            .iter()
            .any(|w| w.contains("only 5.0 steps") && w.contains("restitution")),
        "{:?}",
        sim.warnings
    );
    assert!(!sim.warnings.iter().any(|w| w.contains("unstable")));
    let w = run_checked::<Dim2>(&s, true).unwrap();
    assert!(w.max_overlap < MAX_OVERLAP, "{w:?}");
    // What the warning says is lost: the restitution of a head-on collision.
    let e_ok = head_on_restitution("0.05");
    assert!((e_ok - 0.8).abs() < 0.01, "{e_ok}");
    for ratio in ["0.2", "0.5"] {
        let e = head_on_restitution(ratio);
        eprintln!("dt = {ratio} t_col: e = {e:.4} (at 0.05: {e_ok:.4}, asked 0.8)");
        assert!(
            (e - 0.8).abs() > 2.0 * (e_ok - 0.8).abs(),
            "{ratio}: e = {e}"
        );
    }
}

#[test]
fn dt_of_half_t_col_warns_that_a_dense_packing_may_go_unstable() {
    let sim = Simulation::<Dim2>::prepare(&large_dt_heap("0.5"), Start::Build, &mut Quiet).unwrap();
    assert!(
        sim.warnings
            .iter()
            .any(|w| w.contains("unstable") && w.contains("create energy")),
        "{:?}",
        sim.warnings
    );
}

/// Found here: the table accepts dt_over_tcol up to 0.5 (with allow_large_dt), but in
/// a dense monodisperse packing (each grain with up to 6 contacts) the stiffest lattice
/// mode is faster than a lone pair's collision, and velocity Verlet goes unstable above
/// dt ~ 0.3 t_col: at 0.5 the heap gained 34 m g d (0.9 per grain) in the first
/// millisecond while the base had done 2.3 m g d of work; 0.35 failed too. heapflow's
/// energy check was off while the base was driven, so the run ended normally with wrong
/// energetics. The core now balances the energy against the base's work while driven,
/// and stops such a run with a message that says what to change.
#[test]
fn dt_of_half_t_col_in_a_dense_heap_is_stopped_by_the_energy_balance() {
    for ratio in ["0.35", "0.5"] {
        let mut s = large_dt_heap(ratio);
        // The unstable mode grows from the rounding noise of a perfect lattice, so how
        // soon it shows depends on the order of summation: at 0.35 t_col it took more
        // than 0.1 s of the drive with the store in spatial order (0.03 s before).
        s.duration_s = 0.3;
        let mut sim = Simulation::<Dim2>::prepare(&s, Start::Build, &mut Quiet).unwrap();
        sim.advance().unwrap();
        let blowup = loop {
            if sim.finished() {
                break None;
            }
            if let Err(b) = sim.world.step() {
                break Some(b);
            }
        };
        let b = blowup.unwrap_or_else(|| panic!("dt = {ratio} t_col: the run was not stopped"));
        assert!(
            matches!(
                b.kind,
                heapflow::dem::world::BlowUpKind::EnergyGrowth { .. }
            ),
            "{ratio}: {b:?}"
        );
        let msg = heapflow::tier::dem::describe_blowup::<Dim2>(
            &b,
            &sim.units,
            0.0,
            sim.world.law.variant,
        );
        eprintln!("dt = {ratio} t_col: {msg}");
        assert!(
            msg.contains("creating energy") && msg.contains("integrator.dt_over_tcol"),
            "{msg}"
        );
    }
}

/// Restitution of two grains of diameter d meeting head-on at 40 mm/s (k_n = 1e4,
/// e = 0.8 asked) at the step `dt_over_tcol` t_col.
fn head_on_restitution(dt_over_tcol: &str) -> f64 {
    let mut a = GrainSpec::at(-0.26, 10.0, D_MM);
    a.vx_mm_s = 20.0;
    let mut b = GrainSpec::at(0.26, 10.0, D_MM);
    b.vx_mm_s = -20.0;
    let mut s = small_scene(&[
        ("vibration.amplitude_mm", "0.0"),
        ("vibration.ramp_s", "0.0"),
        ("duration_s", "0.005"),
        ("integrator.dt_over_tcol", dt_over_tcol),
        ("integrator.allow_large_dt", "true"),
        ("velocity_profile.enabled", "false"),
    ]);
    s.grains = Some(vec![a, b]);
    s.base.enabled = false;
    s.validate().unwrap();
    let mut sim = Simulation::<Dim2>::prepare(&s, Start::Build, &mut Quiet).unwrap();
    let rel = |sim: &Simulation<Dim2>| {
        let g = &sim.world.grains;
        Dim2::comp(&(g.vel[1] - g.vel[0]), 0)
    };
    sim.advance().unwrap();
    let before = rel(&sim);
    while !sim.finished() {
        sim.world.step().unwrap();
    }
    let g = &sim.world.grains;
    assert!(
        (g.pos[1] - g.pos[0]).norm2().sqrt() > 1.0,
        "the grains must have parted"
    );
    -rel(&sim) / before
}

// --- Γ = A (2πf)²/g from 1 to 20 ------------------------------------------------------

/// The amplitude giving `gamma` at `f_hz` [mm].
fn amplitude_mm(gamma: f64, f_hz: f64) -> f64 {
    gamma * 9.8 / (2.0 * PI * f_hz).powi(2) * 1e3
}

#[test]
fn gamma_1_pile_barely_moves_and_the_user_is_told_it_will_not_fluidise() {
    let a = format!("{}", amplitude_mm(1.0, 200.0));
    let w = pile_run(&[("vibration.amplitude_mm", &a)]);
    assert!(
        w.warnings
            .iter()
            .any(|m| m.contains("Γ = A(2πf)²/g = 1.000") && m.contains("fluidise")),
        "{:?}",
        w.warnings
    );
    // The base's peak acceleration is g: nothing is thrown up.
    assert!(w.top_max - w.top0 < 0.1, "{w:?}");
}

#[test]
fn gamma_in_the_papers_range_gives_no_warning() {
    // Both ends just inside the range (A a millionth inside), and the default.
    for (g, inside) in [(2.0, 1.000_001), (6.4, 1.0), (10.0, 0.999_999)] {
        let s = small_scene(&[(
            "vibration.amplitude_mm",
            &format!("{}", amplitude_mm(g, 200.0) * inside),
        )]);
        assert_eq!(heapflow::tier::warnings::gamma_warning(&s), None, "Γ = {g}");
    }
    // And just outside, each end warns.
    for (g, outside) in [(2.0, 0.999_999), (10.0, 1.000_001)] {
        let s = small_scene(&[(
            "vibration.amplitude_mm",
            &format!("{}", amplitude_mm(g, 200.0) * outside),
        )]);
        assert!(
            heapflow::tier::warnings::gamma_warning(&s).is_some(),
            "Γ just past {g}"
        );
    }
    let w = pile_run(&[]);
    assert!(w.warnings.is_empty(), "{:?}", w.warnings);
}

#[test]
fn gamma_20_pile_becomes_a_gas_and_the_user_is_told_so() {
    let a = format!("{}", amplitude_mm(20.0, 200.0));
    let w = pile_run(&[("vibration.amplitude_mm", &a)]);
    let warn = w
        .warnings
        .iter()
        .find(|m| m.contains("granular gas"))
        .unwrap_or_else(|| panic!("no gas warning: {:?}", w.warnings));
    assert!(
        warn.contains("Γ = A(2πf)²/g = 20.000")
            && warn.contains("thrown")
            && warn.contains("NDT analysis assumes a dense flow"),
        "{warn}"
    );
    // Grains are thrown well above the settled pile's top.
    assert!(w.top_max > w.top0 + 1.0, "{w:?}");
}

// --- f from 20 to 2000 Hz, A from 1e-4 to 2 mm; table f (0, 1e4], A [0, 10] ------------

#[test]
fn f_20_hz_with_a_2_mm_runs_clean() {
    // Γ = 3.2: two drive periods in 0.1 s.
    pile_run(&[
        ("vibration.frequency_hz", "20.0"),
        ("vibration.amplitude_mm", "2.0"),
    ]);
}

#[test]
fn f_2000_hz_with_a_1e_4_mm_runs_clean_and_warns_of_the_weak_drive() {
    // Γ = 1.6: below the paper's range.
    let w = pile_run(&[
        ("vibration.frequency_hz", "2000.0"),
        ("vibration.amplitude_mm", "1e-4"),
    ]);
    assert!(
        w.warnings
            .iter()
            .any(|m| m.contains("may fluidise only partly")),
        "{:?}",
        w.warnings
    );
}

#[test]
fn f_table_end_1e4_hz_runs_clean() {
    // Γ = 6.4 at 1e4 Hz: A = 16 nm; a drive period is ~18 steps.
    let a = format!("{}", amplitude_mm(6.4, 1e4));
    pile_run(&[
        ("vibration.frequency_hz", "10000.0"),
        ("vibration.amplitude_mm", &a),
    ]);
}

#[test]
fn a_table_end_0_is_undriven_and_energy_never_grows() {
    let w = pile_run(&[("vibration.amplitude_mm", "0.0")]);
    // Without a drive the energy can only fall (to round-off).
    assert_eq!(w.work, 0.0);
    assert!(
        w.e_max <= w.e0 + 1e-9 * (w.e0.abs() + w.n_start as f64),
        "{w:?}"
    );
}

#[test]
fn a_table_end_10_mm_at_20_hz_is_too_violent_for_soft_springs_and_says_so() {
    // Γ = 16 and v_vib = 1.26 m/s: the gas warning and the too-soft warning come first,
    // and at the default k_n = 1e4 the run stops with an overlap blow-up in words.
    let o = [
        ("vibration.frequency_hz", "20.0"),
        ("vibration.amplitude_mm", "10.0"),
    ];
    let s = small_scene(&o);
    let sim = Simulation::<Dim2>::prepare(&s, Start::Build, &mut Quiet).unwrap();
    let warned = |key: &str| sim.warnings.iter().any(|m| m.contains(key));
    assert!(
        warned("granular gas") && warned("too soft for this drive") && warned("raise contact.k_n"),
        "{:?}",
        sim.warnings
    );
    let e = run_checked::<Dim2>(&s, true).unwrap_err().to_string();
    assert!(e.contains("overlap of") && e.contains("too soft"), "{e}");
}

#[test]
fn a_table_end_10_mm_at_20_hz_with_stiff_springs_throws_grains_off_without_losing_count() {
    // With the k_n the warning asks for (~5e5), the gas runs: grains thrown centimetres
    // high and off the disk, the count adding up.
    let o = [
        ("vibration.frequency_hz", "20.0"),
        ("vibration.amplitude_mm", "10.0"),
        ("contact.k_n", "1e6"),
        ("duration_s", "0.05"),
    ];
    let s = small_scene(&o);
    assert!(heapflow::tier::warnings::impact_warning(&s).is_none());
    let w = run_checked::<Dim2>(&s, true).unwrap();
    assert!(w.top_max > w.top0 + 10.0, "{w:?}");
}

#[test]
fn drive_outside_the_table_is_refused_naming_the_key() {
    for (k, v, range) in [
        ("vibration.frequency_hz", "0.0", "(0, 10000]"),
        ("vibration.frequency_hz", "10001.0", "(0, 10000]"),
        ("vibration.amplitude_mm", "-1e-4", "[0, 10]"),
        ("vibration.amplitude_mm", "10.5", "[0, 10]"),
        ("contact.k_n", "50.0", "[100, 1e8]"),
        ("contact.k_n", "2e8", "[100, 1e8]"),
        ("contact.friction", "10.5", "[0, 10]"),
        ("contact.friction", "-0.1", "[0, 10]"),
    ] {
        let e = Scene::default().set_param_str(k, v).unwrap_err();
        assert_eq!(e.key.as_deref(), Some(k), "{e}");
        assert!(e.to_string().contains(range), "{e}");
    }
}

// --- 1 grain and 1e5 grains -----------------------------------------------------------

#[test]
fn one_grain_on_the_vibrating_base_bounces_and_stays_on_the_disk_2d_and_3d() {
    // A grain in a groove (2D) or a pocket (3D) of the base, at the paper's Γ = 6.4.
    let o = [("duration_s", "0.3"), ("vibration.ramp_s", "0.05")];
    let s2 = explicit_scene(hex_heap(1, 1), 3.0, &o);
    let w = run_checked::<Dim2>(&s2, true).unwrap();
    assert_eq!((w.n_start, w.n_end), (1, 1), "{w:?}");
    assert!(
        w.top_max > w.top0,
        "the base must have moved the grain: {w:?}"
    );

    let mut g = GrainSpec::at(0.0, 0.0, D_MM);
    // Over the centre of a pocket of the square base lattice (sites at half-integers
    // for an even count across): resting height sqrt(1 - 1/2) - 1/2 d, 1e-3 d above.
    g.z_mm = ((0.5f64).sqrt() - 0.5 + 1e-3) * D_MM;
    let mut s3 = explicit_scene(vec![g], 3.0, &o);
    s3.dimension = 3;
    s3.validate().unwrap();
    let w = run_checked::<Dim3>(&s3, true).unwrap();
    assert_eq!((w.n_start, w.n_end), (1, 1), "{w:?}");
}

#[test]
#[ignore = "1e5 grains: 8 s wall on 2 cores (release)"]
fn hundred_thousand_grains_vibrate_clean() {
    // A 2D hexagonal trapezoid: 50 rows from 2 100 grains down to 2 051 (103 775 grains)
    // on a 525.5 mm disk, 0.01 s ramp + 0.02 s of vibration.
    let grains = hex_heap(2100, 50);
    assert!(grains.len() > 100_000);
    let s = explicit_scene(
        grains,
        525.5,
        &[
            ("duration_s", "0.02"),
            ("vibration.ramp_s", "0.01"),
            ("velocity_profile.enabled", "false"),
        ],
    );
    let t0 = Instant::now();
    let w = run_checked::<Dim2>(&s, false).unwrap();
    eprintln!(
        "1e5 grains: {:.1} s wall in all",
        t0.elapsed().as_secs_f64()
    );
    assert_eq!(w.n_end + w.removed, w.n_start);
    assert!(w.max_overlap < MAX_OVERLAP, "{w:?}");
}

// --- a grain exactly at a cell boundary -------------------------------------------------

#[test]
fn grains_touching_across_an_exact_cell_boundary_find_each_other() {
    // The cell list's cells have side 2 r_max + skin (+ the drive amplitude, 0 here)
    // from the lowest corner of the grains' bounding box (src/dem/neighbours.rs). Grain
    // C fixes that corner; B sits exactly on the boundary between cells 0 and 1 in
    // every coordinate, A overlaps B by 1e-2 d from inside the lower cell. If the pair
    // were missed, A and B would stay overlapped; found, they push apart.
    let skin = 0.3;
    let cell = 1.0 + skin;
    let corner = [0.0, 0.0, 0.0];
    let b = [corner[0] + cell, corner[1] + cell, corner[2] + cell];
    for dim in [2u8, 3] {
        let spec = |p: [f64; 3]| {
            let mut g = GrainSpec::at(p[0] * D_MM, p[2] * D_MM, D_MM);
            if dim == 3 {
                g.y_mm = p[1] * D_MM;
            }
            g
        };
        let a = [b[0] - 0.99, b[1], b[2]];
        let far = [b[0] + 3.0, b[1], b[2]];
        let grains = vec![spec(corner), spec(a), spec(b), spec(far)];
        // B is on the boundary to the last bit, as the cell list computes it.
        for k in [0usize, 2] {
            assert_eq!(((b[k] * D_MM) / D_MM - corner[k]) / cell, 1.0);
        }
        let mut s = small_scene(&[
            ("duration_s", "0.005"),
            ("vibration.ramp_s", "0.0"),
            ("vibration.amplitude_mm", "0.0"),
            ("integrator.skin_d", &skin.to_string()),
        ]);
        s.dimension = dim;
        s.grains = Some(grains);
        s.base.enabled = false;
        s.validate().unwrap();
        let check = |sep: f64, what: &str| {
            assert!(
                sep > 1.0,
                "{dim}D: A and B still overlap ({sep} d apart): the pair across the cell \
                 boundary was {what}"
            )
        };
        if dim == 2 {
            let mut sim = Simulation::<Dim2>::prepare(&s, Start::Build, &mut Quiet).unwrap();
            while !sim.finished() {
                sim.advance().unwrap();
            }
            let g = &sim.world.grains;
            check((g.pos[1] - g.pos[2]).norm2().sqrt(), "missed");
        } else {
            let mut sim = Simulation::<Dim3>::prepare(&s, Start::Build, &mut Quiet).unwrap();
            while !sim.finished() {
                sim.advance().unwrap();
            }
            let g = &sim.world.grains;
            check((g.pos[1] - g.pos[2]).norm2().sqrt(), "missed");
        }
    }
}

// --- grains starting overlapped ---------------------------------------------------------

#[test]
fn grains_starting_overlapped_below_the_limit_are_pushed_apart_with_bounded_energy() {
    // Two grains side by side just above the base, overlapping by 5 % of d: the spring
    // releases 1/2 k_n delta^2 = 12.5 m g d, counted in the start energy, and the grains
    // fly apart without ever overlapping more.
    let mut g = hex_heap(2, 1);
    for (s, x) in g.iter_mut().zip([-0.475, 0.475]) {
        (s.x_mm, s.z_mm) = (x * D_MM, 0.6 * D_MM);
    }
    let s = explicit_scene(g, 3.0, &[("duration_s", "0.1")]);
    let w = run_checked::<Dim2>(&s, true).unwrap();
    assert!(w.max_overlap <= 0.05 + 1e-12, "{w:?}");
    assert!(w.e0 > 10.0, "the start energy counts the spring's: {w:?}");
}

#[test]
fn grains_starting_overlapped_beyond_the_limit_are_refused_naming_them() {
    let mut g = hex_heap(2, 1);
    for (s, x) in g.iter_mut().zip([-0.4, 0.4]) {
        (s.x_mm, s.z_mm) = (x * D_MM, 0.6 * D_MM);
    }
    let s = explicit_scene(g, 3.0, &[]);
    let e = Simulation::<Dim2>::prepare(&s, Start::Build, &mut Quiet)
        .err()
        .expect("a 20 % overlap must be refused");
    let t = e.to_string();
    assert!(
        t.contains("grains[0]") && t.contains("grains[1]") && t.contains("20.0 % of d"),
        "{t}"
    );
    // A grain pushed into the base is named too.
    let mut g = hex_heap(1, 1);
    g[0].z_mm = 0.1 * D_MM;
    let s = explicit_scene(g, 3.0, &[]);
    let t = Simulation::<Dim2>::prepare(&s, Start::Build, &mut Quiet)
        .err()
        .expect("a grain inside the base must be refused")
        .to_string();
    assert!(t.contains("grains[0]") && t.contains("the base"), "{t}");
}

// --- all grains removed ------------------------------------------------------------------

#[test]
fn all_grains_leaving_the_disk_end_the_run_cleanly_with_valid_outputs() {
    // Six grains in the grooves near the rim of a 3 mm disk slide outwards at 300 mm/s: all are gone
    // within milliseconds, and the run carries on with an empty disk.
    let z = hex_heap(1, 1)[0].z_mm;
    let g: Vec<GrainSpec> = [-5.0, -4.0, -3.0, 3.0, 4.0, 5.0]
        .iter()
        .map(|&x: &f64| {
            let mut s = GrainSpec::at(x * D_MM, z, D_MM);
            s.vx_mm_s = 300.0 * x.signum();
            s
        })
        .collect();
    let o = [("duration_s", "0.35"), ("vibration.ramp_s", "0.05")];
    let s = explicit_scene(g, 3.0, &o);
    let w = run_outputs::<Dim2>(&s).unwrap();
    assert_eq!((w.n_start, w.n_end, w.removed), (6, 0, 6), "{w:?}");
    assert!(w.profiles >= 20 && w.velocity_profiles >= 19, "{w:?}");

    // The bag and its analysis: no panic, no division by zero; an analysis that has
    // nothing to fit says so.
    let work = common::ScratchDir::new("extremes_all_removed");
    let bag = work.path().join("bag");
    let opts = RunOptions {
        quiet: true,
        ..RunOptions::default()
    };
    let r = run_to_bag(&s, &bag, &opts).unwrap();
    let d = r.dem().unwrap();
    assert_eq!((d.grains_at_start, d.grains_at_end), (6, 0));
    // An empty disk has no flow to fit: refused, saying how many points it had from
    // how many scans.
    let e = heapflow::studies::analyze::analyze(
        &bag,
        &work.path().join("analysis"),
        &heapflow::studies::analyze::AnalyzeOptions::default(),
    )
    .expect_err("an analysis of an empty disk has nothing to fit");
    let t = format!("{e:#}");
    assert!(
        t.contains("cannot be fitted") && t.contains("0 valid") && t.contains("scans"),
        "{t}"
    );
}

#[test]
fn heapflow_sim_prints_the_gas_warning_on_stderr() {
    let work = common::ScratchDir::new("extremes_gas_cli");
    let a = format!("{}", amplitude_mm(20.0, 200.0));
    let s = small_scene(&[("vibration.amplitude_mm", &a), ("duration_s", "0.02")]);
    let scene = work.path().join("gas.yaml");
    std::fs::write(&scene, s.to_yaml()).unwrap();
    let bag = work.path().join("bag");
    let run = common::heapflow_run(&[
        "sim".as_ref(),
        scene.as_os_str(),
        "--quiet".as_ref(),
        "--out".as_ref(),
        bag.as_os_str(),
    ]);
    let err = run.stderr();
    assert!(run.ok(), "{err}");
    assert!(
        err.contains("warning: Γ = A(2πf)²/g = 20.000") && err.contains("granular gas"),
        "{err}"
    );
}
