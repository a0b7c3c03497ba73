//! Regression tests, each named after what broke or what must never break.

use crate::law;
use heapflow::dem::base::base_grains;
use heapflow::dem::contact::{ContactLaw, collision_time};
use heapflow::dem::dim::{Dim, Dim2, Dim3, Quantity};
use heapflow::dem::pile::{FillSpec, random_fill};
use heapflow::dem::{GrainInit, Grains, Kind, World};

/// A small random pile collapsing on a base of half-width `r`, grains falling off.
fn collapsing_pile<D: Dim>(r: f64, skin: f64, seed: u64) -> World<D> {
    let mut init = base_grains::<D>(r, 0);
    let spec = FillSpec {
        radius: r,
        slope: 0.9,
        packing_fraction: if D::D == 2 { 0.75 } else { 0.55 },
        size_ratio: std::f64::consts::FRAC_1_SQRT_2,
        seed,
    };
    let first = init.len() as u32;
    init.extend(random_fill::<D>(&spec, first).unwrap());
    let l = law(0.8, 0.8);
    let dt = 0.05 * collision_time(l.kn, l.eta_n, 0.25).unwrap();
    let mut w = World::new(Grains::new(&init), l, dt, skin);
    w.edge = Some(r);
    w
}

/// Found on paper_2d.yaml: right after grains fell off the edge the neighbour list was
/// stale, the energy check counted no elastic energy, took that as its reference and
/// called the next check's (correct) energy a blow-up.
#[test]
fn energy_check_after_edge_removal_is_not_a_blowup() {
    let mut w = collapsing_pile::<Dim2>(12.0, 0.3, 3);
    w.limits.energy_every = 1;
    for _ in 0..40_000 {
        w.step().unwrap();
    }
    assert!(
        !w.removed.is_empty(),
        "the test needs grains to fall off the edge"
    );
}

/// Contact history is keyed by grain ids, so rebuilding the list every step (a tiny skin)
/// or rarely (a large one), with grains removed on the way, gives the same trajectory
/// to the last bit.
#[test]
fn contact_history_survives_rebuilds_and_removals() {
    fn run<D: Dim>(skin: f64) -> (World<D>, u64) {
        let mut w = collapsing_pile::<D>(10.0, skin, 5);
        for _ in 0..15_000 {
            w.step().unwrap();
        }
        let builds = w.nlist.builds;
        (w, builds)
    }
    fn same<D: Dim>() {
        let (a, ba) = run::<D>(0.5);
        let (b, bb) = run::<D>(0.01);
        assert!(
            bb > 5 * ba,
            "{}D: the small skin must rebuild far more often ({bb} vs {ba})",
            D::D
        );
        assert!(
            !a.removed.is_empty(),
            "{}D: grains must have been removed",
            D::D
        );
        assert_eq!(a.removed, b.removed);
        assert_eq!(a.grains.id, b.grains.id);
        for i in 0..a.grains.len() {
            assert!(
                a.grains.pos[i] == b.grains.pos[i] && a.grains.vel[i] == b.grains.vel[i],
                "{}D: grain {} differs: {:?} vs {:?}",
                D::D,
                a.grains.id[i],
                a.grains.pos[i],
                b.grains.pos[i]
            );
        }
        // And the history really was in use.
        assert!(a.nlist.active_history() > a.grains.n_free() / 2);
    }
    same::<Dim2>();
    same::<Dim3>();
}

/// Found on a small 3D pile: a grain slipped off the jagged rim of the square-lattice
/// base at r < R, fell forever and ended the run as a "runaway". Anything below the
/// base has left the disk.
#[test]
fn grain_falling_below_the_3d_base_is_removed() {
    let mut init = base_grains::<Dim3>(5.0, 0);
    init.push(GrainInit {
        id: 1000,
        pos: Dim3::vec(0.0, 0.0, -3.0),
        vel: Dim3::vec(0.0, 0.0, -1.0),
        omega: Dim3::ang(0.0, 0.0, 0.0),
        diameter: 1.0,
        kind: Kind::Free,
    });
    let mut w = World::new(Grains::new(&init), law(0.8, 0.8), 1e-3, 0.3);
    w.edge = Some(5.0);
    w.step().unwrap();
    assert_eq!(w.grains.n_free(), 0);
    assert_eq!(w.removed.len(), 1);
    assert_eq!(w.removed[0].0, 1000);
}

/// 1, 2 and 3 threads give the same state to the last bit (no order-dependent sums, and
/// no dependence on which thread of the team ran which block).
#[test]
fn thread_count_does_not_change_results() {
    fn run<D: Dim>(threads: usize) -> World<D> {
        let pool = heapflow::par::pool::pool(threads).unwrap();
        pool.install(|| {
            let mut w = collapsing_pile::<D>(14.0, 0.3, 9);
            // Split the work finely, so two threads really share every stage, and
            // re-sort often, so the layout changes under the run.
            w.par = heapflow::dem::world::Parallelism {
                grains_per_task: 64,
            };
            w.force_block = 64;
            w.sort_every = 50;
            for _ in 0..5_000 {
                w.step().unwrap();
            }
            w
        })
    }
    let a = run::<Dim3>(1);
    for threads in [2, 3] {
        let b = run::<Dim3>(threads);
        assert_eq!(a.grains.id, b.grains.id, "{threads} threads");
        let same = |x: &[_], y: &[_]| x.iter().zip(y).all(|(p, q)| p == q);
        assert!(same(&a.grains.pos, &b.grains.pos), "{threads} threads");
        assert!(same(&a.grains.vel, &b.grains.vel), "{threads} threads");
        assert!(same(&a.grains.omega, &b.grains.omega), "{threads} threads");
        assert!(
            same(&a.nlist.history, &b.nlist.history),
            "{threads} threads"
        );
        assert_eq!(a.energy_input.to_bits(), b.energy_input.to_bits());
    }
    let moved: f64 = a.grains.vel.iter().map(|v| v.norm2()).sum();
    assert!(moved > 0.0);
}

/// The force stage sweeps only the pairs within the near list's thin skin, kept across
/// steps, removals and the vibrating base's motion; the forces must be those of the whole
/// Verlet list, to the last bit, or a pair was left out that touched.
#[test]
fn near_list_gives_the_trajectory_of_the_whole_list() {
    fn run<D: Dim>(near_skin: f64) -> World<D> {
        let mut w = collapsing_pile::<D>(10.0, 0.3, 11);
        // A base shaking at Gamma = 3, so that the base's rows move under the near pairs.
        w.start_drive(0.05, (3.0f64 / 0.05).sqrt(), 0.5);
        w.near.skin = near_skin;
        w.force_block = 64;
        w.sort_every = 700;
        for _ in 0..8_000 {
            w.step().unwrap();
        }
        w
    }
    fn same<D: Dim>() {
        let whole = run::<D>(0.0);
        for skin in [0.005, 0.05] {
            let near = run::<D>(skin);
            assert!(
                near.near.builds > 20 && near.near_pairs() < near.nlist.len(),
                "{}D: the near list must have been in use ({} builds, {} of {} pairs)",
                D::D,
                near.near.builds,
                near.near_pairs(),
                near.nlist.len()
            );
            assert!(!near.removed.is_empty(), "{}D: grains must have left", D::D);
            assert_eq!(whole.removed, near.removed);
            assert_eq!(whole.grains.id, near.grains.id);
            let g = (&whole.grains, &near.grains);
            for i in 0..g.0.len() {
                assert!(
                    g.0.pos[i] == g.1.pos[i]
                        && g.0.vel[i] == g.1.vel[i]
                        && g.0.omega[i] == g.1.omega[i],
                    "{}D, near skin {skin}: grain {} differs",
                    D::D,
                    g.0.id[i]
                );
            }
            // By ids: the lists themselves differ (the near list's bound on the
            // displacement rebuilds the Verlet list at other steps).
            let by_id = |w: &World<D>| w.nlist.extract_history(&w.grains);
            let (hw, hn) = (by_id(&whole), by_id(&near));
            assert!(hw.len() > 10, "{}D: the history must be in use", D::D);
            let same_history = hw.len() == hn.len()
                && hw
                    .iter()
                    .zip(&hn)
                    .all(|(a, b)| a.key == b.key && a.u == b.u);
            assert!(
                same_history,
                "{}D, near skin {skin}: the history differs",
                D::D
            );
        }
        assert_eq!(whole.near.builds, 0);
    }
    same::<Dim2>();
    same::<Dim3>();
}

/// A grain at rest just above the vibrating base: the base, not the grain, closes the
/// gap, which the near list's displacement check does not see; the base's rows are
/// measured from its rest position with its reach added, so the hit is not missed.
#[test]
fn near_list_sees_the_base_rise_to_a_grain_at_rest() {
    fn run(near_skin: f64) -> World<Dim3> {
        let mut init = base_grains::<Dim3>(3.0, 0);
        // Base grains: centres at z = -1/2, radius 1/2; a gap of 0.04 d above one.
        init.push(GrainInit {
            id: 1000,
            pos: Dim3::vec(0.5, 0.5, 0.54),
            vel: Dim3::vec(0.0, 0.0, 0.0),
            omega: Dim3::ang(0.0, 0.0, 0.0),
            diameter: 1.0,
            kind: Kind::Free,
        });
        let mut w = World::new(Grains::new(&init), law(0.8, 0.8), 1e-3, 0.3);
        w.gravity = Dim3::vec(0.0, 0.0, 0.0);
        w.start_drive(0.05, 10.0, 0.0);
        w.near.skin = near_skin;
        for _ in 0..400 {
            w.step().unwrap();
        }
        w
    }
    let (whole, near) = (run(0.0), run(0.02));
    let v = whole.grains.vel[whole.grains.n_static];
    assert!(v.z > 0.01, "the base must have kicked the grain: v = {v:?}");
    assert_eq!(v, near.grains.vel[near.grains.n_static]);
}

fn two_grains(v: f64, kn: f64, eta_n: f64) -> World<Dim2> {
    let gs = [
        GrainInit::<Dim2> {
            id: 7,
            pos: Dim2::vec(-0.6, 0.0, 0.0),
            vel: Dim2::vec(v, 0.0, 0.0),
            omega: 0.0,
            diameter: 1.0,
            kind: Kind::Free,
        },
        GrainInit::<Dim2> {
            id: 8,
            pos: Dim2::vec(0.6, 0.0, 0.0),
            vel: Dim2::vec(-v, 0.0, 0.0),
            omega: 0.0,
            diameter: 1.0,
            kind: Kind::Free,
        },
    ];
    let l = ContactLaw {
        kn,
        kt: 0.0,
        eta_n,
        mu: 0.0,
        variant: Default::default(),
    };
    let mut w = World::new(Grains::new(&gs), l, 1e-4, 0.3);
    w.gravity = Dim2::vec(0.0, 0.0, 0.0);
    w
}

fn first_blowup(w: &mut World<Dim2>, steps: usize) -> heapflow::dem::BlowUp {
    for _ in 0..steps {
        if let Err(b) = w.step() {
            return b;
        }
    }
    panic!("no blow-up in {steps} steps");
}

/// Each blow-up check fires, and names the step and a grain.
#[test]
fn blowup_checks_stop_the_run_and_name_the_grain() {
    use heapflow::dem::BlowUpKind;
    // Soft springs and a fast impact: the overlap passes 10 % of d.
    let mut w = two_grains(5.0, 100.0, 0.0);
    let b = first_blowup(&mut w, 10_000);
    assert!(
        matches!(b.kind, BlowUpKind::Overlap { overlap, .. } if overlap > 0.1),
        "{b:?}"
    );
    assert!(b.grain == Some(7) || b.grain == Some(8));
    assert!(b.step > 0 && b.time > 0.0);

    // Negative damping pumps energy in with nothing driving: energy growth.
    let mut w = two_grains(0.5, 1e4, -5.0);
    w.limits.energy_every = 10;
    let b = first_blowup(&mut w, 100_000);
    assert!(
        matches!(
            b.kind,
            BlowUpKind::EnergyGrowth { .. } | BlowUpKind::Runaway { .. }
        ),
        "{b:?}"
    );

    // A non-finite velocity is caught at the end of the step it appears in.
    let mut w = two_grains(0.1, 1e4, 1.0);
    w.step().unwrap();
    w.grains.vel[1] = Dim2::vec(f64::NAN, 0.0, 0.0);
    let b = first_blowup(&mut w, 1);
    assert_eq!(b.kind, BlowUpKind::NonFinite);
    // The NaN reaches its contact partner within the same step; either may be named.
    assert!(b.grain == Some(7) || b.grain == Some(8), "{b:?}");
    assert_eq!(b.step, 2);
}

/// Leaving each step's final kick to the next step's first sweep
/// (`World::step_deferring_kick`, which `heapflow sim` and `bench` use between outputs)
/// must give the trajectory of plain steps to the last bit: positions, velocities, spins,
/// contact history, removals and the energy balance (checked every 7 steps here, where
/// the deferral stops), on two threads so that the team's blocks do the deferred kicks.
#[test]
fn deferred_kicks_give_the_trajectory_of_plain_steps() {
    fn run<D: Dim>(defer: bool) -> World<D> {
        let pool = heapflow::par::pool::pool(2).unwrap();
        pool.install(|| {
            let mut w = collapsing_pile::<D>(10.0, 0.3, 11);
            w.start_drive(0.05, (3.0f64 / 0.05).sqrt(), 0.5);
            w.force_block = 64;
            w.limits.energy_every = 7;
            for s in 0..6_000 {
                if defer && s % 500 != 499 {
                    w.step_deferring_kick().unwrap();
                } else {
                    w.step().unwrap();
                }
                // A sync at odd places leaves nothing behind either.
                if defer && s % 1_234 == 1_000 {
                    w.sync_kick().unwrap();
                }
            }
            w.sync_kick().unwrap();
            assert!(!w.kick_pending());
            w
        })
    }
    fn same<D: Dim>() {
        let (plain, deferred) = (run::<D>(false), run::<D>(true));
        let bits = |x: &[D::V], y: &[D::V]| x.iter().zip(y).all(|(p, q)| p == q);
        assert!(!plain.removed.is_empty(), "the test needs removals");
        assert_eq!(plain.removed, deferred.removed, "{}D", D::D);
        assert_eq!(plain.grains.id, deferred.grains.id, "{}D", D::D);
        assert!(bits(&plain.grains.pos, &deferred.grains.pos), "{}D", D::D);
        assert!(bits(&plain.grains.vel, &deferred.grains.vel), "{}D", D::D);
        assert!(
            plain
                .grains
                .omega
                .iter()
                .zip(&deferred.grains.omega)
                .all(|(p, q)| p == q),
            "{}D",
            D::D
        );
        assert!(
            bits(&plain.nlist.history, &deferred.nlist.history),
            "{}D",
            D::D
        );
        assert_eq!(
            plain.energy_input.to_bits(),
            deferred.energy_input.to_bits()
        );
    }
    same::<Dim2>();
    same::<Dim3>();
}

/// With the final kick deferred, a grain that breaks the speed limit is still reported,
/// the same grain, at most one step later than plain steps report it.
#[test]
fn deferred_kicks_still_report_a_runaway_grain() {
    fn first_error(defer: bool) -> heapflow::dem::BlowUp {
        let mut w = collapsing_pile::<Dim3>(8.0, 0.3, 5);
        // Falling grains pass this speed within a few hundred steps.
        w.limits.max_speed = 0.3;
        for _ in 0..100_000 {
            let r = if defer {
                w.step_deferring_kick()
            } else {
                w.step()
            };
            if let Err(b) = r {
                return b;
            }
        }
        panic!("no grain broke the limit");
    }
    let (plain, deferred) = (first_error(false), first_error(true));
    assert!(matches!(
        plain.kind,
        heapflow::dem::BlowUpKind::Runaway { .. }
    ));
    assert!(matches!(
        deferred.kind,
        heapflow::dem::BlowUpKind::Runaway { .. }
    ));
    assert_eq!(plain.grain, deferred.grain);
    assert!(
        deferred.step == plain.step || deferred.step == plain.step + 1,
        "plain at step {}, deferred at {}",
        plain.step,
        deferred.step
    );
}

/// Issue 16, item 7: two grains colliding with no base fall freely for the whole run
/// (0.25 s of ramp and 0.3 s). The fixed limit `20 + 50 v_vib` stopped them at
/// t = 0.399 s, at exactly g t ("speed 3.913 m/s, above the 3.913 m/s nothing in this
/// scene can produce"); the limit from the scene's physics lets them fall to the end.
#[test]
fn two_grains_in_free_fall_are_not_a_blowup() {
    use heapflow::Simulation;
    use heapflow::scene::{GrainSpec, Scene};
    use heapflow::tier::core::{Quiet, Start};
    let mut s = Scene::default();
    for (k, v) in [
        ("dimension", "2"),
        ("duration_s", "0.3"),
        ("vibration.ramp_s", "0.25"),
    ] {
        s.set_param_str(k, v).unwrap();
    }
    let mut a = GrainSpec::at(-0.5, 10.0, 0.5);
    a.vx_mm_s = 10.0;
    let mut b = GrainSpec::at(0.5, 10.0, 0.5);
    b.vx_mm_s = -10.0;
    s.grains = Some(vec![a, b]);
    s.base.enabled = false;
    s.validate().unwrap();
    let mut sim = Simulation::<Dim2>::prepare(&s, Start::Build, &mut Quiet).unwrap();
    while !sim.finished() {
        sim.advance().unwrap_or_else(|e| panic!("{e}"));
    }
    let v = sim.units.velocity_m_s();
    let g_t = s.gravity_m_s2 * 0.55;
    for vel in &sim.world.grains.vel {
        let vz = Dim2::z(vel) * v;
        assert!(
            (vz + g_t).abs() < 1e-3 * g_t,
            "vz = {vz} m/s, g t = {g_t} m/s"
        );
    }
    // Above the free fall, and not so far above it that it catches nothing.
    let limit = sim.world.limits.max_speed * v;
    eprintln!("limit {limit:.2} m/s, free fall to {g_t:.2} m/s");
    assert!((g_t..3.0 * g_t).contains(&limit), "limit {limit} m/s");
}

/// The speed bound alone (the energy check off) still stops a contact that creates
/// energy: a negative dashpot sends two grains apart at 3.3 times the speed they met
/// with, above twice anything the scene can give them.
#[test]
fn a_contact_that_creates_energy_breaks_the_speed_bound() {
    use heapflow::dem::BlowUpKind;
    use heapflow::dem::base::Drive;
    let mut w = two_grains(0.5, 1e4, -50.0);
    w.limits.energy_every = 0;
    w.limits.max_speed = w.speed_bound(&Drive::off(), 1.0);
    assert!((w.limits.max_speed - 1.0).abs() < 1e-12, "{:?}", w.limits);
    let b = first_blowup(&mut w, 10_000);
    assert!(
        matches!(b.kind, BlowUpKind::Runaway { speed, limit } if speed > limit),
        "{b:?}"
    );
}

/// The bound's parts on a pile at rest over a base: twice the fall from the top grain
/// to the floor below the base, and, with the base driven at up to V, twice the
/// (1 + e) V / (1 - e) that bounces off it can add, e being the restitution of the
/// heaviest grain against a fixed one.
#[test]
fn the_speed_bound_counts_the_fall_and_the_bases_kicks() {
    use heapflow::dem::base::Drive;
    use heapflow::dem::contact::restitution;
    let w = collapsing_pile::<Dim2>(6.0, 0.3, 2);
    let g = &w.grains;
    let free = g.n_static..g.len();
    assert!(free.clone().all(|i| g.vel[i].norm2() == 0.0));
    let top = free
        .clone()
        .map(|i| Dim2::z(&g.pos[i]) + g.radius[i])
        .fold(f64::NEG_INFINITY, f64::max);
    // Base grains' bottoms at -1, the floor 1 d below them.
    let still = w.speed_bound(&Drive::off(), 100.0);
    let fall = (2.0 * (top + 2.0)).sqrt();
    assert!((still - 2.0 * fall).abs() < 1e-9, "{still} for {fall}");

    let drive = Drive::new(0.5, 3.0, 0.0, 0.0);
    assert_eq!(drive.max_speed(), 1.5);
    let m_max = free.map(|i| g.mass[i]).fold(0.0, f64::max);
    let e = restitution(w.law.kn, w.law.eta_n, m_max).unwrap();
    assert!(e > 0.8 && e < 0.9, "{e}");
    // 100 time units hold thousands of contacts: the series has converged.
    let want = 2.0 * ((2.0 * (top + 2.5)).sqrt() + (1.0 + e) * 1.5 / (1.0 - e));
    let driven = w.speed_bound(&drive, 100.0);
    assert!((driven - want).abs() < 1e-9 * want, "{driven}, not {want}");
    // A short run holds few bounces: fewer kicks.
    assert!(w.speed_bound(&drive, 0.1) < driven);
}
