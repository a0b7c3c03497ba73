//! The continuum tier, `model: ndt` (docs/continuum.md): exact volume balance over whole
//! runs (planar and axisymmetric, heaps filled above mu), the bag `heapflow sim` writes
//! (third-party readers and heapflow's own), `heapflow bench`, the scene errors, and the
//! self-fit: the offline analysis of the tier's own bag gives back its c and mu within
//! 2 %. About 20 s in release on 2 cores.

use crate::common;
use crate::common::{ScratchDir, launch_config, scene_yaml};
use heapflow::BagReader;
use heapflow::io::msgs::{Clock, ProfileScan, VibrationState};
use heapflow::scene::ndt_defaults::{MEASURED_FITS, PAPER_C, PAPER_MU};
use heapflow::scene::{ParamValue, Scene};
use heapflow::studies::analyze::{AnalyzeOptions, analyze};
use heapflow::tier::ndt::ContinuumSim;
use heapflow::tier::ndt::solver::RELAX_MARGIN;

fn ndt_2d() -> Scene {
    Scene::from_file(&launch_config("ndt_2d.yaml")).unwrap()
}

/// The 3D counterpart: paper_3d.yaml's drive and disk with model: ndt.
fn ndt_3d() -> Scene {
    let mut s = Scene::from_file(&launch_config("paper_3d.yaml")).unwrap();
    s.set_param("model", "ndt".into()).unwrap();
    s
}

fn scene_from(body: &str) -> Result<Scene, String> {
    Scene::from_yaml_str(&scene_yaml(body), "test.yaml").map_err(|e| e.to_string())
}

/// Runs the tier to its end in process; returns the number of each output.
fn run_to_end(sim: &mut ContinuumSim) -> (usize, usize, usize) {
    let mut n = (0, 0, 0);
    loop {
        let out = sim.advance().unwrap();
        if out.is_empty() && sim.finished() {
            return n;
        }
        for o in out {
            match o {
                heapflow::tier::core::Output::Profile(_) => n.0 += 1,
                heapflow::tier::core::Output::Vibration(_) => n.1 += 1,
                heapflow::tier::core::Output::Clock(_) => n.2 += 1,
                other => panic!("model: ndt published {other:?}"),
            }
        }
    }
}

/// Checks 1 and 2: volume as filled = volume on the disk + what left over the rim (relaxing
/// included), to 1e-12, for a heap filled at slope 0.6 > mu, planar and axisymmetric,
/// and for steps as large as 0.25 s.
#[test]
fn the_volume_balance_is_exact_over_whole_runs() {
    for (name, mut scene) in [("2D", ndt_2d()), ("3D", ndt_3d())] {
        for max_dt in [1e-3, 0.25] {
            scene.set_param("duration_s", 2.0.into()).unwrap();
            scene.set_param("ndt.max_dt_s", max_dt.into()).unwrap();
            // Outputs every 1 ms would cut the large steps short.
            scene.set_param("vibration_rate_hz", 1.0.into()).unwrap();
            scene.set_param("clock_rate_hz", 1.0.into()).unwrap();
            let mut sim = ContinuumSim::prepare(&scene).unwrap();
            let mu = sim.choice.mu;
            assert!(sim.relaxed.max_slope_before > 1.5 * mu, "{:?}", sim.relaxed);
            assert!(sim.relaxed.max_slope_after <= (1.0 - RELAX_MARGIN) * mu);
            let v0 = sim.volume_filled;
            run_to_end(&mut sim);
            let p = &sim.pile;
            let drift = (p.volume() + p.outflow - p.clamped - v0).abs() / v0;
            eprintln!(
                "{name}, max step {max_dt} s: filled {v0:.6e}, relaxing poured {:.2} %, run \
                 poured {:.2} %, left {:.2} %, {} steps ({} retried), clamped {:.1e}, \
                 balance drift {drift:.2e}",
                100.0 * sim.relaxed.outflow / v0,
                100.0 * (p.outflow - sim.relaxed.outflow) / v0,
                100.0 * p.volume() / v0,
                p.steps,
                p.retries,
                p.clamped / v0
            );
            assert!(drift < 1e-12, "{name} {max_dt}: {drift}");
            assert!(p.outflow > sim.relaxed.outflow && p.volume() > 0.1 * v0);
            assert!(p.h.iter().all(|h| h.is_finite() && *h >= 0.0));
            assert!(p.max_slope() < mu);
        }
    }
}

/// Check 3: the offline analysis of the tier's own bag gives back its c and mu within 2 %
/// (signed flux, mu free): 2D with heapflow's DEM fit for paper_2d's grains, 3D with
/// the paper's fallback values.
#[test]
fn analysing_its_own_bag_gives_back_c_and_mu() {
    let work = ScratchDir::new("continuum_selffit");
    for (name, scene, c, mu) in [
        ("2D", ndt_2d(), MEASURED_FITS[0].c, MEASURED_FITS[0].mu),
        ("3D", ndt_3d(), PAPER_C, PAPER_MU),
    ] {
        let ch = scene.ndt_c_mu();
        assert_eq!((ch.c, ch.mu), (c, mu), "{name}: {}", ch.why);
        let bag = work.path().join(format!("bag_{name}"));
        let opts = heapflow::run::RunOptions {
            quiet: true,
            ..Default::default()
        };
        let r = heapflow::run::run_to_bag(&scene, &bag, &opts).unwrap();
        let cr = r.continuum().unwrap();
        assert!(cr.balance_drift < 1e-12, "{cr:?}");
        let an = analyze(
            &bag,
            &work.path().join(format!("an_{name}")),
            &AnalyzeOptions::default(),
        )
        .unwrap();
        let f = &an.fit;
        let (ec, emu) = (f.c / c - 1.0, f.mu / mu - 1.0);
        eprintln!(
            "{name}: fitted c = {:.5} ± {:.5} ({:+.2} %), mu = {:.5} ± {:.5} ({:+.2} %) on {} \
             points, slopes {:.3}..{:.3}; run {:.3} wall s per simulated s",
            f.c,
            f.c_err,
            100.0 * ec,
            f.mu,
            f.mu_err,
            100.0 * emu,
            f.n_points,
            f.slope_min,
            f.slope_max,
            cr.wall_s_per_sim_s
        );
        assert!(f.valid && f.n_points > 300 && !f.mu_fixed, "{f:?}");
        assert!(ec.abs() < 0.02 && emu.abs() < 0.02, "{name}: {f:?}");
    }
}

/// Check 4: `heapflow sim` on ndt_2d.yaml: /profile, /vibration and /clock on the DEM's
/// clock, decoded by both third-party readers and by heapflow's; then `heapflow bench`.
#[test]
fn sim_writes_a_bag_the_readers_decode_and_bench_times_it() {
    let work = ScratchDir::new("continuum_e2e");
    let bag = work.path().join("ndt_bag");
    let scene = launch_config("ndt_2d.yaml");
    let scene = scene.to_str().unwrap();
    let err = common::heapflow_in(
        work.path(),
        &[
            "sim",
            scene,
            "--duration",
            "0.3",
            "--out",
            bag.to_str().unwrap(),
            "--quiet",
        ],
    )
    .expect_ok()
    .stderr();
    assert!(err.contains("c = 0.048, mu = 0.318"), "{err}");
    assert!(err.contains("relaxed to slope"), "{err}");

    let json = work.path().join("peer.json");
    let (ok, printed, v) = common::bag_readers(&bag, &json);
    assert!(ok && v["ok"] == true, "{printed}");
    let mut topics: Vec<&String> = v["topics"].as_object().unwrap().keys().collect();
    topics.sort();
    assert_eq!(topics, ["/clock", "/profile", "/vibration"]);
    for (topic, n) in [("/profile", 28), ("/vibration", 551), ("/clock", 56)] {
        for reader in ["rosbags", "mcap"] {
            assert_eq!(v["topics"][topic][reader]["count"], n, "{reader} {topic}");
        }
    }

    let r = BagReader::open(&bag).unwrap();
    let profiles = r.read::<ProfileScan>("/profile").unwrap();
    assert_eq!(profiles.len(), 28);
    for (k, (log_ns, p)) in profiles.iter().enumerate() {
        assert_eq!(*log_ns, k as u64 * 20_000_000, "profile {k}");
        assert_eq!(p.header.stamp.to_nanos() as u64, *log_ns);
        assert_eq!((p.heights.len(), p.x_increment), (800, 50e-6));
        assert!(p.heights.iter().all(|h| h.is_finite() && *h >= 0.0));
        // The relaxed heap: about 0.31 x 40 mm high at the centre, lower at the rim.
        assert!(p.heights[0] > 0.01 && p.heights[799] < p.heights[0], "{k}");
    }
    let vib = r.read::<VibrationState>("/vibration").unwrap();
    for (k, (log_ns, m)) in vib.iter().enumerate() {
        assert_eq!(*log_ns, k as u64 * 1_000_000);
        let s = *log_ns as f64 * 1e-9;
        let ramp = (s / 0.25).min(1.0);
        assert!((m.ramp - ramp).abs() < 1e-9 && (m.t - (s - 0.25)).abs() < 1e-12);
        let zb = ramp * 4e-5 * (2.0 * std::f64::consts::PI * 200.0 * s).sin();
        assert!((m.displacement - zb).abs() < 1e-12, "{k}");
        assert!((m.v_vib - 0.0503).abs() < 1e-4 && (m.gamma - 6.44).abs() < 0.01);
    }
    let clock = r.read::<Clock>("/clock").unwrap();
    for (k, (log_ns, c)) in clock.iter().enumerate() {
        assert_eq!(
            (*log_ns, c.clock.to_nanos() as u64),
            (k as u64 * 10_000_000, *log_ns)
        );
    }

    let out = common::heapflow_in(work.path(), &["bench", scene, "--steps", "2000", "--json"])
        .expect_ok()
        .stdout();
    let b: serde_json::Value = serde_json::from_str(&out).unwrap();
    let w = b["wall_s_per_sim_s"].as_f64().unwrap();
    eprintln!("bench: {out}");
    assert_eq!(b["model"], "ndt");
    // A figure to print, not to time: speed is for benches.
    assert!(b["steps"].as_u64().unwrap() >= 2000 && w > 0.0, "{out}");
    let err = common::heapflow_in(work.path(), &["bench", scene, "--steps", "500"])
        .expect_ok()
        .stderr();
    assert!(err.is_empty(), "{err}");
}

/// Check 5: what the tier cannot do is refused by key.
#[test]
fn scene_errors_name_the_key() {
    let base = "    model: ndt\n";
    for (body, key, says) in [
        ("    model: fem\n", "`model`", "must be one of dem, ndt"),
        (
            "    model: ndt\n    ndt: {c: 0.0}\n",
            "`ndt.c`",
            "must be in (0, 10]",
        ),
        (
            "    model: ndt\n    ndt: {c: -0.1}\n",
            "`ndt.c`",
            "must be in",
        ),
        (
            "    model: ndt\n    ndt: {mu: 0.0}\n",
            "`ndt.mu`",
            "must be in [0.01, 2]",
        ),
        (
            "    model: ndt\n    ndt: {mu: 3.0}\n",
            "`ndt.mu`",
            "must be in",
        ),
        (
            "    model: ndt\n    grains_topic_rate_hz: 10.0\n",
            "`grains_topic_rate_hz`",
            "no grains",
        ),
        (
            "    model: ndt\n    velocity_profile: {enabled: true}\n",
            "`velocity_profile.enabled`",
            "no grains",
        ),
        (
            "    model: ndt\n    grains:\n      - {x_mm: 0.0, z_mm: 1.0, diameter_mm: 0.5}\n",
            "`grains`",
            "no grains",
        ),
        (
            "    model: ndt\n    base: {enabled: false}\n",
            "`base.enabled`",
            "needs the disk",
        ),
        (
            "    model: ndt\n    ndt: {cell_um: 9000.0}\n",
            "`ndt.cell_um`",
            "cells",
        ),
    ] {
        let e = scene_from(body).expect_err(body);
        assert!(e.contains(key) && e.contains(says), "{body}: {e}");
    }
    // The DEM keys are accepted (files are shared) and velocity profiles default off.
    let s = scene_from(&format!(
        "{base}    contact: {{k_n: 1.0e5}}\n    integrator: {{dt_over_tcol: 0.04}}\n"
    ))
    .unwrap();
    assert_eq!(
        s.param("velocity_profile.enabled"),
        Some(ParamValue::Bool(false))
    );
    // Grains other than those of the measured fit: the paper's values, and why.
    let ch = s.ndt_c_mu();
    assert_eq!((ch.c, ch.mu), (PAPER_C, PAPER_MU));
    assert!(ch.why.contains("paper"), "{}", ch.why);
    // Explicit values override.
    let s = scene_from("    model: ndt\n    ndt: {c: 0.1, mu: 0.4}\n").unwrap();
    let ch = s.ndt_c_mu();
    assert_eq!(
        (ch.c, ch.mu, ch.why.as_str()),
        (0.1, 0.4, "ndt.c and ndt.mu as given")
    );
    // A live change to /grains is refused too.
    let mut s = ndt_2d();
    let e = s
        .set_param_live("grains_topic_rate_hz", 5.0.into())
        .unwrap_err();
    assert!(e.to_string().contains("grains_topic_rate_hz"), "{e}");
    // The DEM refuses to run an ndt scene rather than ignoring the model.
    let e = heapflow::tier::dem::Simulation::<heapflow::dem::dim::Dim2>::prepare(
        &ndt_2d(),
        heapflow::tier::core::Start::Build,
        &mut heapflow::tier::core::Quiet,
    )
    .err()
    .unwrap();
    assert!(e.to_string().contains("model"), "{e}");
}
