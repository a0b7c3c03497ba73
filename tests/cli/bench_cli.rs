//! `heapflow bench` as a user runs it: text and JSON reports, and a settled pile that
//! is cached, so the second bench of the same pile does not settle again while a change
//! to a key the pile depends on does.

use crate::common;
use crate::common::ScratchDir;
use serde_json::Value;

fn bench(args: &[&str]) -> (bool, String, String) {
    common::heapflow("bench", args)
}

#[test]
fn bench_reports_json_and_caches_the_pile() {
    let dir = ScratchDir::new("bench_cli");
    let cache = dir.path().join("cache");
    let scene = common::launch_config("default.yaml");
    let scene = scene.to_str().unwrap();
    let c = cache.to_str().unwrap();
    let args = [
        "--steps",
        "300",
        "--threads",
        "1",
        "--json",
        "--cache-dir",
        c,
    ];
    let (ok, out, err) = bench(&[&[scene][..], &args[..]].concat());
    assert!(ok, "{out}\n{err}");
    assert!(
        err.contains("settling the pile"),
        "the first bench settles: {err}"
    );
    let j: Value = serde_json::from_str(out.trim()).expect("one JSON object");
    for key in [
        "grains",
        "steps",
        "wall_s",
        "particle_steps_per_s",
        "wall_s_per_sim_s",
        "threads",
        "stages",
        "contacts",
        "peak_memory_mib",
    ] {
        assert!(j.get(key).is_some(), "{key} missing: {j}");
    }
    assert_eq!(j["threads"], 1);
    assert_eq!(j["pile_cached"], false);
    let steps = j["steps"].as_u64().unwrap();
    assert!(steps >= 300, "{j}");
    let grains = j["grains"].as_f64().unwrap();
    let wall = j["wall_s"].as_f64().unwrap();
    let rate = j["particle_steps_per_s"].as_f64().unwrap();
    assert!(
        (rate - grains * steps as f64 / wall).abs() < 1e-6 * rate,
        "{j}"
    );
    let dt = j["dt_s"].as_f64().unwrap();
    let rtf = j["wall_s_per_sim_s"].as_f64().unwrap();
    assert!((rtf - wall / (steps as f64 * dt)).abs() < 1e-9 * rtf, "{j}");
    // Every stage runs in every step, and the stages are parts of the wall time.
    let mut staged = 0.0;
    for stage in [
        "neighbours",
        "forces",
        "integration",
        "base",
        "checks",
        "output",
    ] {
        let s = j["stages"][stage].as_f64().unwrap();
        assert!(s > 0.0, "{stage}: {j}");
        staged += s;
    }
    assert!(staged <= wall, "stages {staged} s > wall {wall} s: {j}");
    // Same pile: cached.
    let (ok, out, err) = bench(&[&[scene][..], &args[..]].concat());
    assert!(ok, "{err}");
    let j2: Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(j2["pile_cached"], true, "{err}");
    assert_eq!(j2["pile_path"], j["pile_path"]);
    assert_eq!(j2["grains"], j["grains"]);
    // Another seed is another pile; another vibration is the same pile.
    let yaml = std::fs::read_to_string(scene).unwrap();
    let other_seed = dir.path().join("seed2.yaml");
    std::fs::write(&other_seed, yaml.replacen("seed: 1", "seed: 2", 1)).unwrap();
    let other_vib = dir.path().join("vib.yaml");
    std::fs::write(
        &other_vib,
        yaml.replacen("amplitude_mm: 0.04", "amplitude_mm: 0.05", 1),
    )
    .unwrap();
    let (ok, out, _) = bench(&[&[other_vib.to_str().unwrap()][..], &args[..]].concat());
    assert!(ok);
    let j3: Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(
        j3["pile_cached"], true,
        "the vibration does not change the pile"
    );
    let (ok, out, _) = bench(&[&[other_seed.to_str().unwrap()][..], &args[..]].concat());
    assert!(ok);
    let j4: Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(j4["pile_cached"], false, "a new seed is a new pile");
    assert_ne!(j4["pile_path"], j["pile_path"]);
    // Text form.
    let (ok, out, err) = bench(&[scene, "--steps", "100", "--cache-dir", c]);
    assert!(ok, "{err}");
    assert!(
        out.contains("particle-steps/s") && out.contains("stages:"),
        "{out}"
    );
}

/// `--after-ramp` runs the ramp once: the state after it is cached beside the pile, and
/// the next bench resumes from it (same grains on the disk) instead of ramping again.
#[test]
fn bench_after_ramp_caches_the_ramped_state() {
    let dir = ScratchDir::new("bench_ramp");
    let cache = dir.path().join("cache");
    let yaml = std::fs::read_to_string(common::launch_config("default.yaml")).unwrap();
    assert!(yaml.contains("ramp_s: 0.25"), "default.yaml changed");
    let scene = dir.path().join("short_ramp.yaml");
    std::fs::write(&scene, yaml.replacen("ramp_s: 0.25", "ramp_s: 0.02", 1)).unwrap();
    let args = [
        scene.to_str().unwrap(),
        "--steps",
        "200",
        "--threads",
        "1",
        "--json",
        "--after-ramp",
        "--cache-dir",
        cache.to_str().unwrap(),
    ];
    let (ok, out, err) = bench(&args);
    assert!(ok, "{err}");
    assert!(err.contains("running the ramp"), "{err}");
    let j: Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(j["ramp_cached"], false, "{j}");
    assert_eq!(j["after_ramp"], true, "{j}");
    let (ok, out, err) = bench(&args);
    assert!(ok, "{err}");
    assert!(!err.contains("running the ramp"), "{err}");
    let j2: Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(j2["ramp_cached"], true, "{j2}");
    assert_eq!(j2["grains"], j["grains"], "resumed from another state");
    let ramped: Vec<_> = std::fs::read_dir(&cache)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.starts_with("ramped-"))
        .collect();
    assert_eq!(ramped.len(), 2, "state and its drive time: {ramped:?}");
}

/// `--compare KEY=VALUE` benches the scene and each variant and prints what each change
/// costs; a bad key is refused by name before anything runs.
#[test]
fn bench_compare_prices_a_switch_and_names_a_bad_key() {
    let dir = ScratchDir::new("bench_compare");
    let c = dir.path().join("cache");
    let scene = common::launch_config("default.yaml");
    let base = [
        scene.to_str().unwrap(),
        "--steps",
        "200",
        "--threads",
        "1",
        "--cache-dir",
        c.to_str().unwrap(),
    ];
    let (ok, out, err) = bench(&[&base[..], &["--compare", "no_such.key=1"]].concat());
    assert!(!ok, "{out}");
    assert!(err.contains("no_such.key"), "{err}");
    let (ok, out, err) = bench(
        &[
            &base[..],
            &["--json", "--compare", "velocity_profile.enabled=false"],
        ]
        .concat(),
    );
    assert!(ok, "{err}");
    let j: Value = serde_json::from_str(out.trim()).unwrap();
    let v = &j["variants"][0];
    assert_eq!(v["set"][0], "velocity_profile.enabled=false", "{j}");
    let rel = v["relative_cost"].as_f64().unwrap();
    let expect = v["report"]["wall_s_per_sim_s"].as_f64().unwrap()
        / j["base"]["wall_s_per_sim_s"].as_f64().unwrap();
    assert!(rel > 0.0 && (rel - expect).abs() < 1e-12, "{j}");
    assert_eq!(v["report"]["grains"], j["base"]["grains"], "same pile");
}
