//! Analytic physics invariants of the DEM core: restitution and collision time of a
//! head-on collision (Eq. 11-12), Coulomb's limit in an oblique collision, energy
//! conservation without dissipation, static friction on an incline.

use crate::law;
use heapflow::dem::contact::{ContactLaw, collision_time};
use heapflow::dem::dim::{Dim, Dim2, Dim3, Quantity};
use heapflow::dem::{GrainInit, Grains, Kind, World};

fn grain<D: Dim>(id: u32, pos: D::V, vel: D::V, d: f64, kind: Kind) -> GrainInit<D> {
    GrainInit {
        id,
        pos,
        vel,
        omega: D::W::zero(),
        diameter: d,
        kind,
    }
}

/// Two largest grains meet head-on without gravity; returns (e measured, contact time).
fn head_on<D: Dim>(e: f64) -> (f64, f64, f64) {
    let l = law(e, 0.8);
    let tcol = collision_time(l.kn, l.eta_n, 0.5).unwrap();
    let dt = tcol / 200.0;
    let v = 0.5;
    let gs = vec![
        grain::<D>(
            0,
            D::vec(-0.55, 0.0, 0.0),
            D::vec(v, 0.0, 0.0),
            1.0,
            Kind::Free,
        ),
        grain::<D>(
            1,
            D::vec(0.55, 0.0, 0.0),
            D::vec(-v, 0.0, 0.0),
            1.0,
            Kind::Free,
        ),
    ];
    let mut w = World::new(Grains::new(&gs), l, dt, 0.3);
    w.gravity = D::V::zero();
    let (mut t_in, mut t_out) = (None, None);
    for _ in 0..20_000 {
        w.step().unwrap();
        let gap = (w.grains.pos[1] - w.grains.pos[0]).norm2().sqrt() - 1.0;
        if gap < 0.0 && t_in.is_none() {
            t_in = Some(w.time);
        }
        if gap >= 0.0 && t_in.is_some() && t_out.is_none() {
            t_out = Some(w.time);
            break;
        }
    }
    let vrel = D::xyz(&(w.grains.vel[1] - w.grains.vel[0]))[0];
    (vrel / (2.0 * v), t_out.unwrap() - t_in.unwrap(), tcol)
}

#[test]
fn head_on_collision_gives_restitution_and_duration_2d_and_3d() {
    for e in [0.1, 0.5, 0.8, 0.99] {
        for (name, (em, dur, tcol)) in [("2D", head_on::<Dim2>(e)), ("3D", head_on::<Dim3>(e))] {
            assert!((em - e).abs() / e < 0.01, "{name} e = {e}: measured {em}");
            assert!(
                (dur - tcol).abs() / tcol < 0.02,
                "{name} e = {e}: t_col {dur} vs {tcol}"
            );
        }
    }
}

/// An oblique collision: at every step the tangential force stays within mu times the
/// normal force, and a contact with a large tangential velocity slides through the whole
/// contact, so its tangential impulse is mu times the normal one.
#[test]
fn oblique_collision_obeys_coulomb_limit() {
    for (mu, vt, slides) in [(0.3, 1.0, true), (0.8, 3.0, true), (0.8, 0.02, false)] {
        let l = law(0.8, mu);
        let tcol = collision_time(l.kn, l.eta_n, 0.5).unwrap();
        let v = 0.5;
        let gs = vec![
            grain::<Dim2>(
                0,
                Dim2::vec(-0.5001, 0.0, 0.0),
                Dim2::vec(v, 0.0, vt),
                1.0,
                Kind::Free,
            ),
            grain::<Dim2>(
                1,
                Dim2::vec(0.5001, 0.0, 0.0),
                Dim2::vec(-v, 0.0, -vt),
                1.0,
                Kind::Free,
            ),
        ];
        let mut w = World::new(Grains::new(&gs), l, tcol / 200.0, 0.3);
        w.gravity = Dim2::vec(0.0, 0.0, 0.0);
        let (mut jn, mut jt, mut worst) = (0.0f64, 0.0f64, 0.0f64);
        for _ in 0..2000 {
            w.step().unwrap();
            let dx = w.grains.pos[0] - w.grains.pos[1];
            let n = dx / dx.norm();
            let f = w.grains.force[0];
            let (fnn, ft) = (f.dot(&n), (f - n * f.dot(&n)).norm());
            if fnn.abs() > 0.0 {
                worst = worst.max(ft / fnn.abs());
            }
            jn += fnn * w.dt;
            jt += ft * w.dt;
        }
        assert!(jn > 0.5, "the grains must have collided (J_n = {jn})");
        assert!(
            worst <= mu * (1.0 + 1e-9),
            "mu {mu}, vt {vt}: |f_t|/|f_n| reached {worst}"
        );
        if slides {
            assert!(
                (jt - mu * jn).abs() < 0.02 * mu * jn,
                "mu {mu}, vt {vt}: J_t {jt} vs mu J_n {}",
                mu * jn
            );
        } else {
            assert!(
                jt < 0.9 * mu * jn,
                "a slow tangential contact should stick for a while: J_t {jt}, mu J_n {}",
                mu * jn
            );
        }
    }
}

/// e = 1 and no friction: velocity Verlet keeps kinetic + potential + elastic energy,
/// at dt = t_col/50 (the LAMMPS decks' step) over 1e5 steps.
#[test]
fn energy_is_conserved_without_dissipation() {
    let l = ContactLaw {
        kn: 1e4,
        kt: 0.0,
        eta_n: 0.0,
        mu: 0.0,
        variant: Default::default(),
    };
    let tcol = collision_time(l.kn, 0.0, 0.25).unwrap();
    let mut gs = heapflow::dem::base::base_grains::<Dim2>(6.0, 1000);
    for g in gs.iter_mut() {
        g.kind = Kind::Fixed;
    }
    for k in 0..8 {
        let d = 0.71 + 0.035 * k as f64;
        gs.push(grain::<Dim2>(
            k,
            Dim2::vec(-4.0 + 1.1 * k as f64, 0.0, 1.0 + 0.8 * (k % 3) as f64),
            Dim2::vec(0.3 * ((k % 2) as f64 - 0.5), 0.0, 0.0),
            d,
            Kind::Free,
        ));
    }
    let mut w = World::new(Grains::new(&gs), l, tcol / 50.0, 0.3);
    // Compare energies at instants without any contact: there the energy is exactly
    // kinetic + potential, free of the step-size fluctuation inside a contact.
    let (mut e0, mut e1, mut collisions) = (None, None, 0usize);
    let mut touching = false;
    for _ in 0..100_000 {
        w.step().unwrap();
        let c = w.contact_count() > 0;
        if c && !touching {
            collisions += 1;
        }
        touching = c;
        if !c {
            let e = w.mechanical_energy();
            e0.get_or_insert(e);
            e1 = Some(e);
        }
    }
    let (e0, e1) = (e0.unwrap(), e1.unwrap());
    assert!(
        collisions > 50,
        "grains must have collided, saw {collisions} collisions"
    );
    assert!(
        ((e1 - e0) / e0).abs() < 1e-4,
        "energy drift {} (E0 {e0}, E1 {e1})",
        (e1 - e0) / e0
    );
}

/// A grain that cannot roll, resting on a fixed grain whose contact normal is tilted by
/// theta from gravity: below the friction angle it sticks (moves by no more than the
/// elastic tangential deflection), above it slides off.
#[test]
fn grain_on_incline_sticks_below_friction_angle_and_slides_above() {
    let mu = 0.5;
    for (theta_deg, should_slide) in [(20.0f64, false), (24.0, false), (30.0, true)] {
        let l = law(0.5, mu);
        let th = theta_deg.to_radians();
        let gs = vec![
            grain::<Dim2>(
                0,
                Dim2::vec(0.0, 0.0, -50.0),
                Dim2::vec(0.0, 0.0, 0.0),
                100.0,
                Kind::Fixed,
            ),
            grain::<Dim2>(
                1,
                Dim2::vec(0.0, 0.0, 0.5 - 1e-4),
                Dim2::vec(0.0, 0.0, 0.0),
                1.0,
                Kind::Free,
            ),
        ];
        let mut w = World::new(
            Grains::new(&gs),
            l,
            collision_time(l.kn, l.eta_n, 1.0).unwrap() / 50.0,
            0.3,
        );
        // Tilted gravity stands for a tilted support.
        w.gravity = Dim2::vec(th.sin(), 0.0, -th.cos());
        w.grains.inv_inertia[1] = 0.0;
        let x0 = w.grains.pos[1].x;
        let steps = (20.0 / w.dt) as usize;
        for _ in 0..steps {
            w.step().unwrap();
        }
        let moved = w.grains.pos[1].x - x0;
        if should_slide {
            // a = g (sin - mu cos) for 20 time units, minus curvature of the big grain.
            let expect = 0.5 * (th.sin() - mu * th.cos()) * 400.0;
            assert!(
                moved > 0.5 * expect,
                "theta {theta_deg}: slid only {moved}, expected ~{expect}"
            );
        } else {
            // Elastic deflection mu f_n / k_t is ~1e-4 d.
            assert!(
                moved.abs() < 1e-3,
                "theta {theta_deg} < atan(mu): moved {moved}"
            );
        }
    }
}

/// The shipped two-grain scene, end to end through the bag: the grains' velocities on
/// /grains before and after the collision give e = 0.8.
#[test]
fn collision_scene_bag_shows_the_restitution() {
    use heapflow::BagReader;
    use heapflow::Scene;
    use heapflow::io::msgs::PointCloud2;
    use heapflow::{RunOptions, run_to_bag};
    let scene = Scene::from_file(&crate::common::launch_config("collision.yaml")).unwrap();
    let work = crate::common::ScratchDir::new("collision_bag");
    let dir = work.path().join("bag");
    let opts = RunOptions {
        quiet: true,
        ..Default::default()
    };
    run_to_bag(&scene, &dir, &opts).unwrap();
    let clouds = BagReader::open(&dir)
        .unwrap()
        .read::<PointCloud2>("/grains")
        .unwrap();
    let vx = |c: &PointCloud2, k: usize| {
        let o = k * c.point_step as usize + 12;
        f32::from_le_bytes(c.data[o..o + 4].try_into().unwrap()) as f64
    };
    let rel = |c: &PointCloud2| vx(c, 1) - vx(c, 0);
    let (first, last) = (&clouds.first().unwrap().1, &clouds.last().unwrap().1);
    assert_eq!(first.width, 2);
    let (before, after) = (rel(first), rel(last));
    assert!(
        (before + 0.020).abs() < 1e-6,
        "approach at 20 mm/s, got {before}"
    );
    let e = -after / before;
    assert!((e - 0.8).abs() < 0.008, "restitution from the bag: {e}");
}
