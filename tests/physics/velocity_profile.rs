//! `/velocity_profile` end to end: the time average of the simulation (grains in free
//! flight at known horizontal speeds give exactly those speeds, over exactly the steps
//! between two frames), the topic in a `heapflow sim` bag of the default scene (decoded
//! by the third-party readers, outward flow near the surface while the pile relaxes),
//! and, behind `#[ignore]`, the paper's Eq. (19) on the paper's 2D pile.

use crate::common;
use crate::common::ScratchDir;
use heapflow::BagReader;
use heapflow::Scene;
use heapflow::Simulation;
use heapflow::analysis::shear_band::ShearBandAnalysis;
use heapflow::analysis::{HALF_WINDOW_M, local_fit};
use heapflow::dem::Dim2;
use heapflow::io::msgs::{ProfileScan, VelocityProfile};
use heapflow::tier::core::{Output, Quiet, Start, Tier};

/// Runs `sim` to its end, handing every output to `each` in order.
fn run_to_end(sim: &mut Simulation<Dim2>, mut each: impl FnMut(&mut Simulation<Dim2>, Output)) {
    loop {
        let outs = sim.advance().unwrap();
        if outs.is_empty() && sim.finished() {
            break;
        }
        for o in outs {
            each(sim, o);
        }
    }
}

/// Three grains of diameter 0.4 mm (0.8 d) falling freely from 60 mm: nothing touches
/// them, so their horizontal velocities stay exactly what the scene gives. Two at
/// x = +-9.5 mm move outward at 12 mm/s (r = 10 mm column, both flanks), one at
/// x = 20 mm moves inward at 7 mm/s.
#[test]
fn free_flight_gives_exactly_the_grains_speeds_over_exactly_the_steps_between_frames() {
    let scene = Scene::from_yaml_str(
        "heapflow_sim:\n  ros__parameters:\n    duration_s: 0.06\n    \
         vibration: {amplitude_mm: 0.0, ramp_s: 0.0}\n    grains:\n      \
         - {x_mm: 9.5, z_mm: 60.0, vx_mm_s: 12.0, diameter_mm: 0.4}\n      \
         - {x_mm: -9.5, z_mm: 60.0, vx_mm_s: -12.0, diameter_mm: 0.4}\n      \
         - {x_mm: 20.0, z_mm: 60.0, vx_mm_s: -7.0, diameter_mm: 0.4}\n",
        "free_flight",
    )
    .unwrap();
    let mut sim = Simulation::<Dim2>::prepare(&scene, Start::Build, &mut Quiet).unwrap();
    let (mut profiles, mut vps) = (Vec::new(), Vec::new());
    run_to_end(&mut sim, |_, o| match o {
        Output::Profile(p) => profiles.push(p),
        Output::VelocityProfile(v) => vps.push(v),
        _ => {}
    });
    // Frames at 0, 20, 40, 60 ms; a velocity profile with each but the first.
    assert_eq!(profiles.len(), 4);
    assert_eq!(vps.len(), 3);
    let dt_s = sim.world.dt * sim.units.time_s;
    let g = scene.gravity_m_s2;
    for (k, m) in vps.iter().enumerate() {
        assert_eq!(m.header.stamp, profiles[k + 1].header.stamp, "frame {k}");
        assert_eq!(m.header.frame_id, "disk");
        assert_eq!(m.steps as u64, sim.steps_per_scan(), "frame {k}");
        assert!((m.interval as f64 - 0.02).abs() < 1e-8, "{}", m.interval);
        assert!((m.steps as f64 * dt_s - 0.02).abs() < 1e-12);
        assert_eq!(m.r, [0.01f32, 0.02, 0.03]);
        assert!((m.bin_size as f64 - 0.25e-3).abs() < 1e-10);
        assert!((m.half_width as f64 - 1.25e-3).abs() < 1e-10);
        let n = m.n_bins as usize;
        assert_eq!(m.v_t.len(), 3 * n);
        for (col, (speed, grains)) in [(12e-3, 2.0), (-7e-3, 1.0), (0.0, 0.0)]
            .into_iter()
            .enumerate()
        {
            let bins = col * n..(col + 1) * n;
            let occupied: Vec<usize> = bins.clone().filter(|&i| m.occupancy[i] > 0.0).collect();
            if grains == 0.0 {
                assert!(occupied.is_empty() && m.height[col] == 0.0, "frame {k}");
                assert!(bins.clone().all(|i| m.v_t[i].is_nan()));
                continue;
            }
            // A lone grain (per flank) is its column's surface: its centre is one
            // radius, 0.2 mm, below it, in the bin [0, 0.25) mm.
            assert_eq!(occupied.len(), 1, "frame {k} column {col}");
            let i = occupied[0];
            assert!(
                (m.depth[i] as f64 - 0.125e-3).abs() < 1e-9,
                "{}",
                m.depth[i]
            );
            assert_eq!(m.occupancy[i], grains as f32, "frame {k} column {col}");
            assert!(
                (m.v_t[i] as f64 - speed).abs() < 1e-6 * speed.abs(),
                "frame {k} column {col}: {} m/s",
                m.v_t[i]
            );
            // The time-averaged top of a grain in free fall lies between its tops at
            // the ends of the interval.
            let top = |t: f64| 0.0602 - 0.5 * g * t * t;
            let (t0, t1) = (k as f64 * 0.02, (k + 1) as f64 * 0.02);
            let h = m.height[col] as f64;
            assert!(
                h < top(t0) && h > top(t1),
                "frame {k}: h = {h}, tops {} .. {}",
                top(t0),
                top(t1)
            );
        }
    }
}

/// Asked for mid-run (as the ROS node does when a subscriber appears), velocity
/// profiles start with the frame interval after the request and each averages a whole
/// interval; asked to stop, the interval under way is completed, then none.
#[test]
fn velocity_profiles_asked_for_mid_run_average_whole_intervals() {
    let scene = Scene::from_yaml_str(
        "heapflow_sim:\n  ros__parameters:\n    duration_s: 0.12\n    \
         vibration: {amplitude_mm: 0.0, ramp_s: 0.0}\n    grains:\n      \
         - {x_mm: 9.5, z_mm: 60.0, vx_mm_s: 12.0, diameter_mm: 0.4}\n",
        "asked_mid_run",
    )
    .unwrap();
    let mut sim = Simulation::<Dim2>::prepare(&scene, Start::Build, &mut Quiet).unwrap();
    Tier::want_velocity_profiles(&mut sim, false);
    let mut frames = 0;
    let mut got: Vec<(usize, u32)> = Vec::new();
    run_to_end(&mut sim, |sim, o| match o {
        // Frames 0, 20, 40, ... ms are numbered 1, 2, 3, ...: asked after frame 2,
        // stopped after frame 4 (the simulation has made the frame's outputs by then).
        Output::Profile(_) => {
            frames += 1;
            if frames == 2 {
                Tier::want_velocity_profiles(sim, true);
            }
            if frames == 4 {
                Tier::want_velocity_profiles(sim, false);
            }
        }
        Output::VelocityProfile(v) => got.push((frames, v.steps)),
        _ => {}
    });
    assert_eq!(frames, 7);
    let whole = sim.steps_per_scan() as u32;
    assert_eq!(got, vec![(4, whole), (5, whole)]);
}

/// `heapflow sim` on the default scene: `/velocity_profile` is in the bag, both
/// third-party readers decode it, it comes with every profile but the first and
/// averages over the steps between them, and the grains near the surface flow outward
/// (down the slope) while the pile relaxes.
#[test]
fn default_scene_bag_carries_velocity_profiles_that_flow_outward() {
    let work = ScratchDir::new("vp_default");
    let bag = work.path().join("vp_bag");
    let scene_path = common::launch_config("default.yaml");
    common::run(
        common::heapflow_command(&["sim".as_ref(), scene_path.as_os_str()])
            .args(["--duration", "0.3", "--quiet", "--out"])
            .arg(&bag),
    )
    .expect_ok();
    let (ok, printed, v) = common::bag_readers(&bag, &work.path().join("readers.json"));
    assert!(
        ok && v["ok"] == true,
        "readers rejected the bag:\n{printed}"
    );
    // 0.25 s ramp + 0.3 s at 50 Hz: 28 profiles, 27 velocity profiles.
    for reader in ["rosbags", "mcap"] {
        let t = &v["topics"]["/velocity_profile"];
        assert_eq!(t["type"], "heapflow_msgs/msg/VelocityProfile");
        assert_eq!(t[reader]["count"], 27, "{reader}\n{printed}");
        assert_eq!(t[reader]["first_stamp"], serde_json::json!([0, 20_000_000]));
        assert_eq!(t["count_metadata"], 27);
    }

    let scene = Scene::from_file(&scene_path).unwrap();
    let d = scene.grain.diameter_mm * 1e-3;
    let r = BagReader::open(&bag).unwrap();
    let vps = r.read::<VelocityProfile>("/velocity_profile").unwrap();
    let scans = r.read::<ProfileScan>("/profile").unwrap();
    assert_eq!(vps.len(), 27);
    let steps = vps[0].1.steps;
    assert!(steps > 1000, "{steps} steps per 20 ms frame");
    // Mean outward velocity of the top 2 d at each position, over the run.
    let mut surface = [(0.0f64, 0.0f64); 3];
    let mut offset = (0.0, 0.0);
    for (k, (log_ns, m)) in vps.iter().enumerate() {
        assert_eq!(*log_ns, (k as u64 + 1) * 20_000_000, "frame {k}");
        assert_eq!(
            m.steps, steps,
            "every frame averages the same number of steps"
        );
        assert!((m.interval - 0.02).abs() < 1e-8, "{}", m.interval);
        // R = 10 mm: the paper's positions scaled by R / 40 mm.
        assert_eq!(m.r, [0.0025f32, 0.005, 0.0075]);
        let n = m.n_bins as usize;
        for (col, acc) in surface.iter_mut().enumerate() {
            // The grains' surface follows the laser's (x > 0 only, a snapshot, least
            // squares over r +- 0.5 mm) within 1.5 d.
            let laser = local_fit(&scans[k + 1].1, m.r[col] as f64, 0.5e-3).height;
            let dh = m.height[col] as f64 - laser;
            offset.0 += dh;
            offset.1 += 1.0;
            assert!(
                dh.abs() < 1.5 * d,
                "frame {k} r = {}: h = {} from the grains, {laser} from the laser",
                m.r[col],
                m.height[col]
            );
            for i in col * n..(col + 1) * n {
                let z = m.depth[i] as f64;
                if (0.0..2.0 * d).contains(&z) && m.occupancy[i] > 0.0 {
                    acc.0 += m.v_t[i] as f64 * m.occupancy[i] as f64;
                    acc.1 += m.occupancy[i] as f64;
                }
            }
        }
    }
    // Eq. (13) takes the highest grain top of each 1 d slot, which stands above the
    // laser's envelope averaged over the dips between grains: by a fraction of d.
    let offset = offset.0 / offset.1;
    eprintln!("grains' h - laser's h: {:.2} d on average", offset / d);
    assert!(offset > 0.0 && offset < 0.6 * d, "{} d", offset / d);
    for (col, (sum, n)) in surface.iter().enumerate() {
        let mean = sum / n;
        eprintln!(
            "r = {} mm: mean surface v_t = {mean:.3e} m/s",
            vps[0].1.r[col] * 1e3
        );
        assert!(mean > 1e-4, "position {col}: surface flows at {mean} m/s");
    }
}

/// Eq. (19) over a whole run of `scene` from `start`: Eq. (18) fitted to every velocity
/// profile and Eq. (19) over all, with |grad h| from /profile at each position (least
/// squares over r +- 5 mm, as the analysis does). Prints its progress every 50 profiles.
fn eq19_over_run(scene: &Scene, start: Start) -> heapflow::analysis::shear_band::OriginFit {
    let t0 = std::time::Instant::now();
    let mut sim = Simulation::<Dim2>::prepare(scene, start, &mut Quiet).unwrap();
    eprintln!("pile ready in {:.0} s wall", t0.elapsed().as_secs_f64());
    let mut sb = ShearBandAnalysis::new(scene.grain.diameter_mm * 1e-3).unwrap();
    let mut last_scan: Option<ProfileScan> = None;
    let mut n = 0;
    loop {
        let outs = sim.advance().unwrap();
        if outs.is_empty() && sim.finished() {
            break;
        }
        for o in outs {
            match o {
                Output::Profile(p) => last_scan = Some(p),
                Output::VelocityProfile(v) => {
                    // The profile of the same frame precedes it in the same output list.
                    let scan = last_scan.as_ref().unwrap();
                    assert_eq!(scan.header.stamp, v.header.stamp);
                    let slopes: Vec<f64> =
                        v.r.iter()
                            .map(|&r| local_fit(scan, r as f64, HALF_WINDOW_M).slope)
                            .collect();
                    let out = sb.add(&v, &slopes).unwrap();
                    n += 1;
                    if n % 50 == 0 {
                        eprintln!(
                            "t = {:.2} s: h = {:?} mm, |grad h| = {:?}, h_s/h = {:?}, a = {:.3} +- {:.3} ({} profiles)",
                            v.header.stamp.as_secs_f64() - scene.vibration.ramp_s,
                            out.height.iter().map(|h| h * 1e3).collect::<Vec<_>>(),
                            out.slope,
                            out.h_s_over_h,
                            out.a,
                            out.a_err,
                            out.n_points
                        );
                    }
                }
                _ => {}
            }
        }
    }
    let f = sb.eq19().unwrap();
    eprintln!(
        "Eq. (19): a = {:.3} +- {:.3} over {} profiles ({:.0} s wall in all)",
        f.a,
        f.a_err,
        f.n,
        t0.elapsed().as_secs_f64()
    );
    f
}

/// The short version of the Eq. (19) check, in the default suite: the paper's 2D scene
/// on a disk of R = 20 mm (about 1 000 disks) vibrated for 1 s. A pile this small
/// drains off its disk as it relaxes (some 450 of 1 000 disks are left after 1.75 s)
/// and gives a lower a than the paper's pile (here 1.81 +- 0.08 over 110 profiles;
/// `heapflow analyze` of 1.5 s runs gave 1.82 and 1.57 for seeds 1 and 2, and 2.25 and
/// 1.80 on R = 25 mm), so this checks the pipeline, not the paper's value: Eq. (18)
/// fits enough profiles, h_s/h grows with |grad h| with a well-defined slope, and a
/// lies in 1.2-2.9 (the paper's 2.41 within 20 % above; a broken inclusion rule gave
/// 3.51, a lost sign or unit would give a < 0 or far off).
#[test]
fn small_paper_2d_pile_gives_a_shear_band_slope() {
    let text = std::fs::read_to_string(common::launch_config("paper_2d.yaml")).unwrap();
    assert!(text.contains("radius_mm: 40.0}") && text.contains("duration_s: 5.0 "));
    let text = text
        .replace("radius_mm: 40.0}", "radius_mm: 20.0}")
        .replace("duration_s: 5.0 ", "duration_s: 1.0 ");
    let scene = Scene::from_yaml_str(&text, "paper_2d.yaml, R = 20 mm, 1 s").unwrap();
    let f = eq19_over_run(&scene, Start::Build);
    assert!(f.n >= 40, "{} valid profiles", f.n);
    assert!(
        (1.2..2.9).contains(&f.a) && f.a_err < 0.15 * f.a,
        "a = {} +- {} over {} profiles",
        f.a,
        f.a_err,
        f.n
    );
}

/// The paper's Eq. (19) on its 2D pile: settles the pile of launch_configs/paper_2d.yaml
/// (or loads the one named by HEAPFLOW_PAPER_2D_PILE, saved by `heapflow pile`),
/// vibrates it for the scene's 5 s and fits Eq. (19) over all its profiles
/// ([`eq19_over_run`]). Paper: a = 2.41. Takes some 5-10 minutes on 2 cores (settling
/// ~2-3 min of it).
#[test]
#[ignore]
fn paper_2d_pile_gives_the_shear_band_scaling() {
    let scene = Scene::from_file(&common::launch_config("paper_2d.yaml")).unwrap();
    let pile = std::env::var_os("HEAPFLOW_PAPER_2D_PILE");
    let start = Start::from_pile(pile.as_deref().map(std::path::Path::new));
    let f = eq19_over_run(&scene, start);
    assert!(f.n > 100, "{} valid profiles", f.n);
    // Within 20 % of the paper's 2.41 (1.93-2.89), with a standard error under a tenth
    // of a: earlier runs of this scene gave 2.12 +- 0.05 and 2.07 (docs/analysis.md,
    // issue 14); at 642b36d, 1.942 +- 0.045 over 481 profiles (411 s with settling),
    // 19.4 % low and just inside. The 3.51 of the old rule that fitted unresolved
    // profiles too (docs/analysis.md) fails, which the old +-50 % (1.21-3.61) let through.
    assert!(
        (f.a - 2.41).abs() < 0.2 * 2.41 && f.a_err < 0.1 * f.a,
        "a = {} +- {} (paper 2.41)",
        f.a,
        f.a_err
    );
}
