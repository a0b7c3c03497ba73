//! End-to-end tests of the `heapflow` binary, run as a user runs it: real scene files,
//! real command lines, real bag directories, judged by the third-party readers of
//! tests/peers/bag_readers.py (Python `rosbags`, and `mcap` + `mcap-ros2-support`) and
//! by heapflow's own [`BagReader`] where exact stamps and values are compared.
//!
//! Scenes are small (the default 2D pile with a short duration, a few-grain 3D cone,
//! two-grain scenes) so the whole file runs in well under a minute on 2 cores.

use crate::common;
use crate::common::{PROFILE_NS, RAMP_MS, ScratchDir, heapflow_in, launch_config, scene_yaml};
use heapflow::BagReader;
use heapflow::io::msgs::{Clock, PointCloud2, ProfileScan, VibrationState};
use serde_json::Value;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};

/// /clock at 100 Hz (the scene default; profiles at 50 Hz, [`PROFILE_NS`]).
const CLOCK_NS: u64 = 10_000_000;

/// Writes a scene file `name` into `dir`: `body` (the parameters, 4-space indented)
/// under the `heapflow_sim` node section.
fn write_scene(dir: &Path, name: &str, body: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, scene_yaml(body)).unwrap();
    path
}

/// The bag's single .mcap file.
fn mcap_of(bag: &Path) -> PathBuf {
    let name = bag.file_name().unwrap().to_string_lossy();
    let p = bag.join(format!("{name}_0.mcap"));
    assert!(p.is_file(), "{} has no {name}_0.mcap", bag.display());
    p
}

fn read_bytes(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("read {}: {e}", p.display()))
}

/// Runs bag_readers.py on `bag` and insists that both readers decode every message and
/// agree with each other and with metadata.yaml; returns its JSON summary.
fn peer_check(bag: &Path, work: &Path) -> Value {
    let json = work.join(format!(
        "{}.peer.json",
        bag.file_name().unwrap().to_string_lossy()
    ));
    common::bag_readers_agree(bag, &json).0
}

fn peer_count(summary: &Value, topic: &str) -> u64 {
    summary["topics"][topic]["mcap"]["count"]
        .as_u64()
        .unwrap_or_else(|| panic!("no {topic} in the bag: {summary}"))
}

fn peer_topics(summary: &Value) -> Vec<String> {
    let mut t: Vec<String> = summary["topics"]
        .as_object()
        .unwrap()
        .keys()
        .cloned()
        .collect();
    t.sort();
    t
}

fn stamp_ns(t: heapflow::io::msgs::Time) -> u64 {
    u64::try_from(t.to_nanos()).expect("stamps are never negative")
}

/// a. The default scene through the CLI: a bag both third-party readers decode whole,
/// with the profiler's geometry and the bag clock docs/bags.md promises.
#[test]
fn default_scene_bag_decodes_and_keeps_the_paper_clock() {
    let work = ScratchDir::new("e2e_default");
    let bag = work.path().join("default_bag");
    let scene = launch_config("default.yaml");
    let duration_ms = 300;
    heapflow_in(
        work.path(),
        &[
            "sim".as_ref(),
            scene.as_os_str(),
            "--duration".as_ref(),
            "0.3".as_ref(),
            "--out".as_ref(),
            bag.as_os_str(),
            "--quiet".as_ref(),
        ],
    )
    .expect_ok();
    assert!(bag.join("metadata.yaml").is_file());
    mcap_of(&bag);

    let v = peer_check(&bag, work.path());
    assert_eq!(
        peer_topics(&v),
        ["/clock", "/profile", "/velocity_profile", "/vibration"]
    );
    // With every profile but the first (tests/physics/velocity_profile.rs looks inside).
    assert_eq!(peer_count(&v, "/velocity_profile"), 27);
    // 1 + floor((ramp + duration) * rate): stamps k / rate for k = 0.. up to the end.
    let n_profiles = 1 + (RAMP_MS + duration_ms) * 50 / 1000;
    let n_clock = 1 + (RAMP_MS + duration_ms) * 100 / 1000;
    assert_eq!(n_profiles, 28);
    assert_eq!(peer_count(&v, "/profile"), n_profiles);
    let n_vib = 1 + (RAMP_MS + duration_ms);
    assert_eq!(peer_count(&v, "/vibration"), n_vib);
    assert_eq!(peer_count(&v, "/clock"), n_clock);
    for topic in ["/profile", "/vibration", "/clock"] {
        let t = &v["topics"][topic];
        assert_eq!(
            t["qos"],
            serde_json::json!([{"reliability": "reliable", "durability": "volatile", "depth": 10}]),
            "{topic} QoS"
        );
        for reader in ["rosbags", "mcap"] {
            assert_eq!(
                t[reader]["first_stamp"],
                serde_json::json!([0, 0]),
                "{reader} {topic}: the bag clock starts at the start of the ramp"
            );
        }
    }
    for reader in ["rosbags", "mcap"] {
        let p = &v["topics"]["/profile"][reader];
        assert_eq!(
            p["lengths"]["heights"],
            serde_json::json!([800]),
            "{reader}"
        );
        assert_eq!(
            p["lengths"]["intensities"],
            serde_json::json!([800]),
            "{reader}"
        );
        assert_eq!(v["topics"]["/vibration"][reader]["t"][0], -0.25, "{reader}");
    }

    // Exact values through heapflow's reader.
    let r = BagReader::open(&bag).unwrap();
    let profiles = r.read::<ProfileScan>("/profile").unwrap();
    assert_eq!(profiles.len() as u64, n_profiles);
    for (k, (log_ns, p)) in profiles.iter().enumerate() {
        let want = k as u64 * PROFILE_NS;
        assert_eq!(*log_ns, want, "profile {k}: log time");
        assert_eq!(stamp_ns(p.header.stamp), want, "profile {k}: stamp");
        assert_eq!(p.heights.len(), 800, "profile {k}");
        assert_eq!(p.intensities.len(), 800, "profile {k}");
        assert_eq!((p.x_min, p.x_increment, p.scan_time), (0.0, 50e-6, 0.02));
        // The disk is R = 10 mm: every ray at x < 10 mm meets the pile or the base,
        // none beyond the reach of a grain still on the disk (x > 10.25 mm) does.
        for (px, h) in p.heights.iter().enumerate() {
            if px < 200 {
                assert!(h.is_finite() && *h > -3e-4, "profile {k} pixel {px}: {h}");
            } else if px > 205 {
                assert!(h.is_nan(), "profile {k} pixel {px}: {h} beyond the disk");
            }
            assert_eq!(p.intensities[px] == 0.0, h.is_nan(), "profile {k} px {px}");
        }
        assert!(p.heights[0] > 1e-3, "profile {k}: no pile at r = 0");
    }
    let vib = r.read::<VibrationState>("/vibration").unwrap();
    assert_eq!(vib[0].1.t, -0.25, "/vibration.t starts at -ramp_s");
    assert_eq!(vib.len() as u64, n_vib);
    for (k, (log_ns, m)) in vib.iter().enumerate() {
        let tb = k as u64 * 1_000_000;
        assert_eq!(
            (*log_ns, stamp_ns(m.header.stamp)),
            (tb, tb),
            "vibration {k}"
        );
        assert!(
            (m.t - (tb as f64 * 1e-9 - 0.25)).abs() < 1e-12,
            "vibration {k}"
        );
        assert!((m.gamma - 6.44).abs() < 0.01 && (m.v_vib - 0.0503).abs() < 1e-4);
        let s = tb as f64 * 1e-9;
        let ramp = (s / 0.25).min(1.0);
        assert!(
            (m.ramp - ramp).abs() < 1e-9,
            "vibration {k}: ramp {}",
            m.ramp
        );
        // z_b = ramp A sin(2 pi f s): resolved at 1 kHz, not aliased.
        let zb = ramp * 4e-5 * (2.0 * std::f64::consts::PI * 200.0 * s).sin();
        assert!(
            (m.displacement - zb).abs() < 1e-12,
            "vibration {k}: z_b {} vs {zb}",
            m.displacement
        );
    }
    let clock = r.read::<Clock>("/clock").unwrap();
    for (k, (log_ns, c)) in clock.iter().enumerate() {
        let t = k as u64 * CLOCK_NS;
        assert_eq!((*log_ns, stamp_ns(c.clock)), (t, t), "clock {k}");
    }
}

/// Runs `scene` into `<dir>/bag` with extra `args`; the bag's base name is the same for
/// every run, so the .mcap files (which embed it) can be compared byte for byte.
fn run_into(work: &Path, dir: &str, scene: &Path, args: &[&str]) -> PathBuf {
    let parent = work.join(dir);
    std::fs::create_dir_all(&parent).unwrap();
    let bag = parent.join("bag");
    let mut a: Vec<&OsStr> = vec!["sim".as_ref(), scene.as_os_str()];
    a.extend(args.iter().map(|s| OsStr::new(*s)));
    a.extend(["--out".as_ref(), bag.as_os_str(), "--quiet".as_ref()]);
    heapflow_in(work, &a).expect_ok();
    bag
}

fn assert_same_bag(a: &Path, b: &Path, what: &str) {
    if read_bytes(&mcap_of(a)) != read_bytes(&mcap_of(b)) {
        // Say where they part: the first message that differs.
        let (ra, rb) = (BagReader::open(a).unwrap(), BagReader::open(b).unwrap());
        let first = ra
            .messages()
            .zip(rb.messages())
            .map(|(x, y)| (x.unwrap(), y.unwrap()))
            .find(|(x, y)| x != y)
            .map(|(x, y)| {
                format!(
                    "first difference: {} at {} ns vs {} at {} ns",
                    x.topic, x.log_time_ns, y.topic, y.log_time_ns
                )
            })
            .unwrap_or_else(|| "the messages agree; the files differ elsewhere".into());
        panic!("{what}: the .mcap files differ; {first}");
    }
    assert_eq!(
        std::fs::read_to_string(a.join("metadata.yaml")).unwrap(),
        std::fs::read_to_string(b.join("metadata.yaml")).unwrap(),
        "{what}: metadata.yaml differs"
    );
}

/// A pile of at least `PARALLEL_BLOCKS` force blocks, so that two threads really share
/// each step (below that the step runs on one thread whatever `--threads` says): 2D,
/// R = 58 mm (about 9 000 disks); 3D, R = 11 mm (about 11 000 spheres). The pile is
/// not settled (`settle_ke` at its maximum): the grains fall and collide while the base
/// ramps up and vibrates, 0.04 s in all, which exercises every stage.
fn thread_scene(w: &Path, dimension: u32) -> PathBuf {
    let radius = if dimension == 2 { 58.0 } else { 11.0 };
    write_scene(
        w,
        &format!("threads_{dimension}d.yaml"),
        &format!(
            "    dimension: {dimension}\n    seed: 1\n    duration_s: 0.02\n    \
             base: {{enabled: true, radius_mm: {radius}}}\n    \
             pile: {{fill_slope: 0.6, settle_ke: 1.0, min_settle_s: 0.0}}\n    \
             vibration: {{amplitude_mm: 0.04, frequency_hz: 200.0, ramp_s: 0.02}}\n"
        ),
    )
}

/// b. With a fixed seed the bag does not depend on the number of threads, in 2D and
/// 3D, for piles large enough that two threads share the step's blocks; another seed
/// gives another bag (so the comparison can fail).
#[test]
fn one_and_two_threads_write_identical_bags() {
    use heapflow::dem::step::PARALLEL_BLOCKS;
    use heapflow::dem::world::FORCE_BLOCK;
    let work = ScratchDir::new("e2e_threads");
    let w = work.path();
    for dim in [2, 3] {
        let scene = thread_scene(w, dim);
        let one = run_into(w, &format!("{dim}d_t1"), &scene, &["--threads", "1"]);
        let two = w.join(format!("{dim}d_t2")).join("bag");
        std::fs::create_dir_all(two.parent().unwrap()).unwrap();
        // Not quiet: the summary line gives the number of grains.
        let run = heapflow_in(
            w,
            &[
                "sim".as_ref(),
                scene.as_os_str(),
                "--threads".as_ref(),
                "2".as_ref(),
                "--out".as_ref(),
                two.as_os_str(),
            ],
        )
        .expect_ok()
        .stderr();
        let grains: usize = run
            .split_once(" grains settled")
            .and_then(|(head, _)| head.rsplit(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no grain count in the summary:\n{run}"));
        assert!(
            grains >= PARALLEL_BLOCKS * FORCE_BLOCK,
            "{dim}D: {grains} grains, fewer than {PARALLEL_BLOCKS} blocks of {FORCE_BLOCK}: \
             the step would run on one thread"
        );
        assert_same_bag(
            &one,
            &two,
            &format!("{dim}D, {grains} grains, 1 vs 2 threads"),
        );
    }

    // Another seed, another bag: the comparison sees a difference when there is one.
    let d2 = launch_config("default.yaml");
    let short = ["--duration", "0.1"];
    let one = run_into(w, "2d_seed1", &d2, &short);
    let other = run_into(w, "2d_seed2", &d2, &[&short[..], &["--seed", "2"]].concat());
    assert!(
        read_bytes(&mcap_of(&one)) != read_bytes(&mcap_of(&other)),
        "2D: --seed 2 gave the same bag as seed 1"
    );
    let v = peer_check(&one, w);
    assert_eq!(peer_count(&v, "/profile"), 1 + (RAMP_MS + 100) * 50 / 1000);
}

const DEFAULT_BODY: &str = "    duration_s: 0.1\n    base: {radius_mm: 10.0}\n";

/// c. A step above t_col/20 is refused with the key and the limit; the override runs.
#[test]
fn a_step_above_t_col_over_20_is_refused_unless_allowed() {
    let work = ScratchDir::new("e2e_dt");
    let w = work.path();
    let large = write_scene(
        w,
        "large_dt.yaml",
        &format!("{DEFAULT_BODY}    integrator: {{dt_over_tcol: 0.1}}\n"),
    );
    let bag = w.join("refused");
    let err = heapflow_in(
        w,
        &[
            "sim".as_ref(),
            large.as_os_str(),
            "--out".as_ref(),
            bag.as_os_str(),
            "--quiet".as_ref(),
        ],
    )
    .expect_err();
    assert!(err.contains("integrator.dt_over_tcol"), "{err}");
    assert!(err.contains("t_col/20"), "{err}");
    assert!(
        err.contains("allow_large_dt"),
        "the way out is named: {err}"
    );

    let allowed = write_scene(
        w,
        "large_dt_allowed.yaml",
        &format!("{DEFAULT_BODY}    integrator: {{dt_over_tcol: 0.1, allow_large_dt: true}}\n"),
    );
    let bag = run_into(w, "allowed", &allowed, &[]);
    let v = peer_check(&bag, w);
    assert_eq!(peer_count(&v, "/profile"), 1 + (RAMP_MS + 100) * 50 / 1000);
}

/// d. Malformed scenes and bad overrides: refused before anything runs, naming the key
/// (or the line), and no bag directory is created. An existing bag is never
/// overwritten.
#[test]
fn malformed_scenes_are_refused_naming_the_key_and_leave_no_bag() {
    let work = ScratchDir::new("e2e_malformed");
    let w = work.path();
    let cases: [(&str, &str, &[&str]); 3] = [
        (
            "unknown_key.yaml",
            "    duration_s: 0.1\n    contact: {k_n: 1.0e4, friciton: 0.5}\n",
            &["contact.friciton", "unknown key", "contact.friction"],
        ),
        (
            "out_of_range.yaml",
            "    duration_s: 0.1\n    contact: {restitution: 1.5}\n",
            &["contact.restitution", "1.5", "[0.01, 1]"],
        ),
        (
            "syntax.yaml",
            "    duration_s: 0.1\n    contact: {k_n: 1.0e4\n    base: [1, 2\n",
            &["YAML syntax error", "line 5"],
        ),
    ];
    for (name, body, wanted) in cases {
        let scene = write_scene(w, name, body);
        let bag = w.join(format!("bag_{name}"));
        let err = heapflow_in(
            w,
            &[
                "sim".as_ref(),
                scene.as_os_str(),
                "--out".as_ref(),
                bag.as_os_str(),
                "--quiet".as_ref(),
            ],
        )
        .expect_err();
        assert!(err.contains(name), "{name}: the file is named: {err}");
        for want in wanted {
            assert!(err.contains(want), "{name}: stderr lacks `{want}`: {err}");
        }
        assert!(!bag.exists(), "{name}: a bag directory was left behind");
    }

    // A command-line override is checked like the file.
    let bag = w.join("bag_negative_duration");
    let err = heapflow_in(
        w,
        &[
            "sim".as_ref(),
            launch_config("default.yaml").as_os_str(),
            "--duration=-1".as_ref(),
            "--out".as_ref(),
            bag.as_os_str(),
            "--quiet".as_ref(),
        ],
    )
    .expect_err();
    assert!(
        err.contains("--duration") && err.contains("duration_s"),
        "{err}"
    );
    assert!(!bag.exists(), "--duration=-1 left a bag directory behind");

    // --out naming a non-empty directory is refused and leaves it as it was.
    let old = w.join("old_bag");
    std::fs::create_dir_all(&old).unwrap();
    std::fs::write(old.join("keep.txt"), "mine").unwrap();
    let err = heapflow_in(
        w,
        &[
            "sim".as_ref(),
            launch_config("default.yaml").as_os_str(),
            "--duration".as_ref(),
            "0.1".as_ref(),
            "--out".as_ref(),
            old.as_os_str(),
            "--quiet".as_ref(),
        ],
    )
    .expect_err();
    assert!(err.contains("not empty"), "{err}");
    let left: Vec<_> = std::fs::read_dir(&old).unwrap().collect();
    assert_eq!(left.len(), 1, "the old directory was written into");
}

/// c/f. A scene or pile refused before the run starts leaves no bag behind (an empty
/// bag would also make the same `--out` fail as "not empty" once the scene is fixed).
#[test]
fn refusals_before_the_run_leave_no_bag_behind() {
    let work = ScratchDir::new("e2e_refusal_nobag");
    let w = work.path();
    let large = write_scene(
        w,
        "large_dt.yaml",
        &format!("{DEFAULT_BODY}    integrator: {{dt_over_tcol: 0.1}}\n"),
    );
    let missing_pile = w.join("no_such.hfpile");
    let default = launch_config("default.yaml");
    let cases: [(&str, Vec<&OsStr>); 2] = [
        ("dt above t_col/20", vec![large.as_os_str()]),
        (
            "missing pile file",
            vec![
                default.as_os_str(),
                "--pile".as_ref(),
                missing_pile.as_os_str(),
            ],
        ),
    ];
    let mut left = Vec::new();
    for (k, (what, args)) in cases.into_iter().enumerate() {
        let bag = w.join(format!("bag{k}"));
        let mut a: Vec<&OsStr> = vec!["sim".as_ref()];
        a.extend(args);
        a.extend(["--out".as_ref(), bag.as_os_str(), "--quiet".as_ref()]);
        heapflow_in(w, &a).expect_err();
        if bag.exists() {
            left.push(format!("{what}: {}", bag.display()));
        }
    }
    assert!(left.is_empty(), "bag directories left behind: {left:?}");
}

/// e. Two soft grains (k_n = 100) meeting head-on at 2 m/s overlap far beyond 10 % of
/// d: the run stops with time, step and grain, and the bag keeps what came before.
#[test]
fn a_blow_up_names_time_step_and_grain_and_the_bag_stays_readable() {
    let work = ScratchDir::new("e2e_blowup");
    let w = work.path();
    // Surfaces 100 mm apart, closing at 2000 mm/s: contact at t = 0.05 s (bag time;
    // no ramp). No base: both fall alike, the contact stays horizontal.
    let scene = write_scene(
        w,
        "blowup.yaml",
        "    dimension: 2\n    duration_s: 0.1\n    contact: {k_n: 100.0}\n    \
         vibration: {amplitude_mm: 0.0, ramp_s: 0.0}\n    grains:\n      \
         - {x_mm: -50.25, z_mm: 10.0, vx_mm_s: 1000.0, diameter_mm: 0.5}\n      \
         - {x_mm: 50.25, z_mm: 10.0, vx_mm_s: -1000.0, diameter_mm: 0.5}\n",
    );
    let bag = w.join("blowup_bag");
    let err = heapflow_in(
        w,
        &[
            "sim".as_ref(),
            scene.as_os_str(),
            "--out".as_ref(),
            bag.as_os_str(),
            "--quiet".as_ref(),
        ],
    )
    .expect_err();
    let at = err
        .find("numerical blow-up at t = ")
        .unwrap_or_else(|| panic!("no blow-up report: {err}"));
    let rest = &err[at + "numerical blow-up at t = ".len()..];
    let t_fail: f64 = rest.split(" s (step ").next().unwrap().parse().unwrap();
    let step: u64 = rest
        .split(" s (step ")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no step in: {err}"));
    assert!(rest.contains("), grain "), "the grain is not named: {err}");
    assert!(
        (0.05..0.06).contains(&t_fail),
        "blow-up at t = {t_fail}: {err}"
    );
    assert!(step > 0, "{err}");
    assert!(err.contains("overlap"), "says why: {err}");

    // Finalized with everything before the failure; both readers agree.
    let v = peer_check(&bag, w);
    let n = peer_count(&v, "/profile");
    assert!(n >= 2, "{n} profiles before the blow-up");
    let r = BagReader::open(&bag).unwrap();
    let profiles = r.read::<ProfileScan>("/profile").unwrap();
    assert_eq!(profiles.len() as u64, n);
    for (k, (_, p)) in profiles.iter().enumerate() {
        let t = stamp_ns(p.header.stamp);
        assert_eq!(t, k as u64 * PROFILE_NS);
        assert!(
            (t as f64) * 1e-9 < t_fail,
            "profile at {t} ns after the failure"
        );
    }
    // Every scan due before the failure is there.
    assert_eq!(n, 1 + (t_fail * 50.0).floor() as u64);
    let total: u64 = ["/profile", "/vibration", "/clock", "/velocity_profile"]
        .iter()
        .map(|t| peer_count(&v, t))
        .sum();
    assert_eq!(peer_count(&v, "/velocity_profile"), n - 1);
    assert!(
        err.contains(&format!("finalized with the {total} messages")),
        "{err}"
    );
}

/// f. A saved pile continues exactly as the freshly settled one.
#[test]
fn a_loaded_pile_continues_exactly_as_the_freshly_settled_one() {
    let work = ScratchDir::new("e2e_pile");
    let w = work.path();
    let scene = launch_config("default.yaml");
    let pile = w.join("p.hfpile");
    heapflow_in(
        w,
        &[
            "pile".as_ref(),
            scene.as_os_str(),
            "--out".as_ref(),
            pile.as_os_str(),
            "--quiet".as_ref(),
        ],
    )
    .expect_ok();
    let saved = w.join("q.hfpile");
    let loaded = run_into(
        w,
        "loaded",
        &scene,
        &["--duration", "0.1", "--pile", pile.to_str().unwrap()],
    );
    let fresh = run_into(
        w,
        "fresh",
        &scene,
        &["--duration", "0.1", "--save-pile", saved.to_str().unwrap()],
    );
    assert!(
        read_bytes(&pile) == read_bytes(&saved),
        "`heapflow pile` and `sim --save-pile` saved different piles"
    );
    assert_same_bag(&loaded, &fresh, "sim --pile vs sim --save-pile");
}

/// f. A pile is only used by the scene it was made for, and only whole.
#[test]
fn a_pile_from_another_scene_or_a_damaged_pile_is_refused() {
    let work = ScratchDir::new("e2e_pile_refused");
    let w = work.path();
    let scene = launch_config("default.yaml");
    let pile = w.join("p.hfpile");
    heapflow_in(
        w,
        &[
            "pile".as_ref(),
            scene.as_os_str(),
            "--out".as_ref(),
            pile.as_os_str(),
            "--quiet".as_ref(),
        ],
    )
    .expect_ok();
    let sim_with = |scene: &Path, pile: &Path, bag: &str| {
        heapflow_in(
            w,
            &[
                "sim".as_ref(),
                scene.as_os_str(),
                "--pile".as_ref(),
                pile.as_os_str(),
                "--out".as_ref(),
                w.join(bag).as_os_str(),
                "--quiet".as_ref(),
            ],
        )
    };

    // The same scene with another friction coefficient.
    let text = std::fs::read_to_string(&scene).unwrap();
    assert!(text.contains("friction: 0.8"));
    let other = w.join("other_friction.yaml");
    std::fs::write(&other, text.replace("friction: 0.8", "friction: 0.5")).unwrap();
    let err = sim_with(&other, &pile, "bag_friction").expect_err();
    assert!(err.contains("contact.friction"), "{err}");

    // A pile key changed on the command line counts too.
    let err = heapflow_in(
        w,
        &[
            "sim".as_ref(),
            scene.as_os_str(),
            "--seed".as_ref(),
            "7".as_ref(),
            "--pile".as_ref(),
            pile.as_os_str(),
            "--out".as_ref(),
            w.join("bag_seed").as_os_str(),
            "--quiet".as_ref(),
        ],
    )
    .expect_err();
    assert!(err.contains("`seed`"), "{err}");

    // Truncated, and one byte flipped.
    let bytes = read_bytes(&pile);
    let truncated = w.join("truncated.hfpile");
    std::fs::write(&truncated, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let err = sim_with(&scene, &truncated, "bag_truncated").expect_err();
    assert!(err.contains("truncated.hfpile"), "{err}");
    assert!(
        err.contains("truncated") || err.contains("damaged"),
        "{err}"
    );
    let mut flipped = bytes.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 0x40;
    let damaged = w.join("damaged.hfpile");
    std::fs::write(&damaged, &flipped).unwrap();
    let err = sim_with(&scene, &damaged, "bag_damaged").expect_err();
    assert!(err.contains("damaged.hfpile"), "{err}");

    // And the intact pile does load with its own scene.
    sim_with(&scene, &pile, "bag_ok").expect_ok();
}

/// /grains, when a scene asks for it: one PointCloud2 per period with every free grain
/// in SI units, decoded alike by both readers.
#[test]
fn grains_topic_carries_every_grain_in_si_units() {
    let work = ScratchDir::new("e2e_grains");
    let w = work.path();
    let scene = write_scene(
        w,
        "grains.yaml",
        "    duration_s: 0.05\n    base: {radius_mm: 10.0}\n    grains_topic_rate_hz: 10.0\n",
    );
    let bag = run_into(w, "grains", &scene, &[]);
    let v = peer_check(&bag, w);
    assert_eq!(
        peer_topics(&v),
        [
            "/clock",
            "/grains",
            "/profile",
            "/velocity_profile",
            "/vibration"
        ]
    );
    assert_eq!(peer_count(&v, "/grains"), 1 + (RAMP_MS + 50) * 10 / 1000);
    let names: Vec<&str> = v["topics"]["/grains"]["mcap"]["cloud"]["fields"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["x", "y", "z", "vx", "vy", "vz", "diameter", "id"]);

    let r = BagReader::open(&bag).unwrap();
    let vib = r.read::<VibrationState>("/vibration").unwrap();
    for (k, (t, c)) in r.read::<PointCloud2>("/grains").unwrap().iter().enumerate() {
        assert_eq!(*t, k as u64 * 100_000_000, "cloud {k}");
        let on_disk = vib.iter().find(|(tv, _)| tv == t).unwrap().1.grains_on_disk;
        assert_eq!(
            c.width, on_disk,
            "cloud {k}: one point per grain on the disk"
        );
        assert_eq!((c.height, c.point_step), (1, 32));
        assert_eq!(c.data.len(), 32 * c.width as usize);
        for p in c.data.chunks_exact(32) {
            let f = |i| point_f32(p, i);
            let (x, y, z, d) = (f(0), f(1), f(2), f(6));
            assert!(x.abs() <= 0.010 + 1e-6, "cloud {k}: x = {x} m off the disk");
            assert_eq!(y, 0.0, "cloud {k}: 2D grains lie in the x-z plane");
            assert!(z > 0.0 && z < 0.02, "cloud {k}: z = {z} m");
            assert!(
                (0.35e-3..=0.5e-3 + 1e-9).contains(&d),
                "cloud {k}: d = {d} m"
            );
        }
    }
}

/// Little-endian f32 field `i` (4-byte slot) of a 32-byte /grains point.
fn point_f32(p: &[u8], i: usize) -> f32 {
    f32::from_le_bytes(p[4 * i..4 * i + 4].try_into().unwrap())
}

fn point_id(p: &[u8]) -> u32 {
    u32::from_le_bytes(p[28..32].try_into().unwrap())
}

/// g. The two-grain validation scene runs, its bag decodes, and (when the scene records
/// /grains, as the shipped one does) the rebound in the bag has the scene's restitution.
#[test]
fn collision_scene_runs_and_decodes() {
    let work = ScratchDir::new("e2e_collision");
    let path = launch_config("collision.yaml");
    let scene = heapflow::scene::Scene::from_file(&path).unwrap();
    let bag = work.path().join("collision_bag");
    heapflow_in(
        work.path(),
        &[
            "sim".as_ref(),
            path.as_os_str(),
            "--out".as_ref(),
            bag.as_os_str(),
            "--quiet".as_ref(),
        ],
    )
    .expect_ok();
    let v = peer_check(&bag, work.path());
    let dur_ms = (scene.duration_s * 1000.0).round() as u64;
    // No ramp: scans at 0, 20, 40 ms for 50 ms.
    assert_eq!(peer_count(&v, "/profile"), 1 + dur_ms * 50 / 1000);
    let r = BagReader::open(&bag).unwrap();
    let vib = r.read::<VibrationState>("/vibration").unwrap();
    assert_eq!(vib[0].1.t, 0.0, "no ramp: the paper's t starts at 0");
    for (k, (_, m)) in vib.iter().enumerate() {
        assert_eq!(
            (m.grains_on_disk, m.grains_removed),
            (2, 0),
            "vibration {k}"
        );
        assert_eq!((m.amplitude, m.displacement), (0.0, 0.0), "vibration {k}");
        assert_eq!(
            m.ramp, 1.0,
            "vibration {k}: no ramp, full amplitude from t = 0"
        );
    }
    if scene.grains_topic_rate_hz == 0.0 {
        assert_eq!(peer_topics(&v), ["/clock", "/profile", "/vibration"]);
        return;
    }
    let clouds = r.read::<PointCloud2>("/grains").unwrap();
    let want = 1 + (scene.duration_s * scene.grains_topic_rate_hz + 1e-9).floor() as usize;
    assert_eq!(clouds.len(), want);
    // vx of grain ids (lower, higher) in a cloud [m/s].
    let vx = |c: &PointCloud2| {
        let mut pts: Vec<(u32, f32)> = c
            .data
            .chunks_exact(32)
            .map(|p| (point_id(p), point_f32(p, 3)))
            .collect();
        assert_eq!(pts.len(), 2);
        pts.sort_by_key(|p| p.0);
        (f64::from(pts[0].1), f64::from(pts[1].1))
    };
    let (a0, b0) = vx(&clouds[0].1);
    let (a1, b1) = vx(&clouds[clouds.len() - 1].1);
    assert!(b0 - a0 < 0.0, "the grains approach: {a0} {b0}");
    let e = (b1 - a1) / (a0 - b0);
    let want_e = scene.contact.restitution;
    assert!(
        (e - want_e).abs() < 0.01 * want_e,
        "restitution from the bag {e}, scene {want_e}"
    );
}

/// h. `heapflow scene-keys` prints exactly the generated table of docs/scene.md.
#[test]
fn scene_keys_prints_the_table_in_docs_scene_md() {
    let work = ScratchDir::new("e2e_scene_keys");
    let printed = heapflow_in(work.path(), &["scene-keys"])
        .expect_ok()
        .stdout();
    let doc = std::fs::read_to_string(common::repo_root().join("docs/scene.md")).unwrap();
    let begin = doc
        .find("<!-- BEGIN GENERATED")
        .expect("docs/scene.md has the generated block");
    let block = &doc[begin..];
    let block = &block[block.find('\n').unwrap() + 1..];
    let block = &block[..block.find("<!-- END GENERATED -->").unwrap()];
    assert_eq!(printed.trim(), block.trim(), "regenerate docs/scene.md");
    for key in [
        "dimension",
        "integrator.dt_over_tcol",
        "integrator.allow_large_dt",
        "vibration.ramp_s",
        "profiler.pixels",
        "grains_topic_rate_hz",
        "x_mm",
        "diameter_mm",
    ] {
        assert!(printed.contains(&format!("| `{key}` |")), "{key}");
    }
}

/// The README's first set-up command: `heapflow` with no arguments runs the embedded
/// default scene (from any directory) into bags/heapflow-<UTC>.
#[test]
fn no_arguments_runs_the_embedded_default_into_bags() {
    let work = ScratchDir::new("e2e_noargs");
    let none: [&str; 0] = [];
    let run = heapflow_in(work.path(), &none).expect_ok();
    let bags: Vec<PathBuf> = std::fs::read_dir(work.path().join("bags"))
        .expect("a bags/ directory")
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(bags.len(), 1, "{bags:?}");
    let bag = &bags[0];
    let name = bag.file_name().unwrap().to_string_lossy().into_owned();
    // heapflow-YYYYmmdd-HHMMSS
    let stamp = name
        .strip_prefix("heapflow-")
        .unwrap_or_else(|| panic!("{name}"));
    assert!(
        stamp.len() == 15
            && stamp.as_bytes()[8] == b'-'
            && stamp
                .bytes()
                .enumerate()
                .all(|(i, b)| i == 8 || b.is_ascii_digit()),
        "{name}"
    );
    assert!(run.stderr().contains(&name), "{}", run.stderr());
    let v = peer_check(bag, work.path());
    // default.yaml: duration_s 2.0 after the 0.25 s ramp.
    assert_eq!(peer_count(&v, "/profile"), 1 + (RAMP_MS + 2000) * 50 / 1000);
}

/// Starts `heapflow sim` on the small 2D pile for 1000 s of vibration (it cannot end by
/// itself within the test), waits until its MCAP file holds a closed chunk (the file
/// passes 8 KiB, the write buffer, only once a chunk is written), sends `signal`, and
/// returns (exit status, stderr, bag directory).
fn interrupted_sim(
    work: &Path,
    signal: nix::sys::signal::Signal,
) -> (std::process::ExitStatus, String, PathBuf) {
    use std::time::{Duration, Instant};
    let scene = work.join("scene.yaml");
    std::fs::write(&scene, common::SMALL_PILE_SCENE).unwrap();
    let bag = work.join("bag");
    let mut child = common::heapflow_command(&[
        "sim".as_ref(),
        scene.as_os_str(),
        "--out".as_ref(),
        bag.as_os_str(),
        "--duration".as_ref(),
        "1000".as_ref(),
        "--threads".as_ref(),
        "1".as_ref(),
        "--quiet".as_ref(),
    ])
    .stdout(std::process::Stdio::null())
    .stderr(std::process::Stdio::piped())
    .spawn()
    .unwrap();
    let mcap = bag.join("bag_0.mcap");
    let t0 = Instant::now();
    while std::fs::metadata(&mcap).map_or(0, |m| m.len()) <= 8192 {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before its first chunk"
        );
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no chunk written in 120 s"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let pid = nix::unistd::Pid::from_raw(child.id() as i32);
    nix::sys::signal::kill(pid, signal).unwrap();
    let out = child.wait_with_output().unwrap();
    (
        out.status,
        String::from_utf8_lossy(&out.stderr).into_owned(),
        bag,
    )
}

/// Checks what an interrupted `heapflow sim` must leave: exit 130, a line saying how
/// much was written, and a finalized bag (metadata.yaml, MCAP summary) that heapflow's
/// reader and both third-party readers open, holding what the line says.
fn assert_interrupted_and_finalized(work: &Path, signal: nix::sys::signal::Signal) {
    let (status, stderr, bag) = interrupted_sim(work, signal);
    assert_eq!(status.code(), Some(130), "{signal}: {status}\n{stderr}");
    let line = stderr
        .lines()
        .find(|l| l.contains("interrupted at t ="))
        .unwrap_or_else(|| panic!("{signal}: no `interrupted at` line\n{stderr}"));
    let messages: u64 = line
        .split("finalized with ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no message count in `{line}`"));
    assert!(bag.join("metadata.yaml").is_file(), "{signal}: {stderr}");
    let read = BagReader::open(&bag).unwrap().messages().count() as u64;
    assert_eq!(read, messages, "{line}");
    assert!(messages > 100, "{line}");
    let (v, printed) = common::bag_readers_agree(&bag, &work.join("readers.json"));
    let topics = peer_topics(&v);
    assert!(topics.iter().any(|t| t == "/profile"), "{printed}");
    let total: u64 = topics.iter().map(|t| peer_count(&v, t)).sum();
    assert_eq!(total, messages, "{printed}");
}

/// What broke (issue 16): `heapflow sim` stopped by Ctrl-C left no metadata.yaml and an
/// MCAP without its summary, which rosbags and mcap's `make_reader` refuse. Now it stops
/// at the next output step, finalizes the bag, says how much it wrote, and exits 130.
#[test]
fn sigint_mid_run_finalizes_the_bag_and_exits_130() {
    let work = ScratchDir::new("e2e_sigint");
    assert_interrupted_and_finalized(work.path(), nix::sys::signal::Signal::SIGINT);
}

/// As [`sigint_mid_run_finalizes_the_bag_and_exits_130`], for SIGTERM (what a batch
/// system or `kill` sends).
#[test]
fn sigterm_mid_run_finalizes_the_bag_and_exits_130() {
    let work = ScratchDir::new("e2e_sigterm");
    assert_interrupted_and_finalized(work.path(), nix::sys::signal::Signal::SIGTERM);
}
