//! `heapflow sim --checkpoint-every` and `--resume` (docs/checkpoints.md): a run stopped
//! at a checkpoint, or killed with SIGKILL, and resumed, holds the messages of an
//! uninterrupted run, bit for bit, at any thread count, in a bag the third-party readers
//! open; damaged, foreign and finished checkpoints are refused with the file and the
//! reason. Small piles (2D: about 180 disks, 3D: about 90 spheres), settled once per
//! test and loaded with `--pile`. `heapflow pile --checkpoint-every` and `pile --resume`
//! the same way: a settling stopped or killed and resumed saves the uninterrupted pile,
//! byte for byte.

use crate::common::{self, ScratchDir, heapflow_command, heapflow_run};
use heapflow::io::bag::BagReader;
use heapflow::io::checkpoint;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// A 3D pile of about 90 spheres on a 6 mm disk, with noise, dropouts, /grains and
/// /velocity_profile on, so that every instrument's state crosses a checkpoint.
const SMALL_3D_SCENE: &str = "heapflow_sim:
  ros__parameters:
    dimension: 3
    seed: 5
    duration_s: 0.15
    grain: {diameter_mm: 0.5, size_ratio: 0.7071, density_g_cm3: 3.9}
    contact: {k_n: 1.0e4, kt_over_kn: 0.2857, friction: 0.8, restitution: 0.8}
    integrator: {dt_over_tcol: 0.05}
    base: {enabled: true, radius_mm: 3.0}
    pile: {fill_slope: 0.6, packing_fraction: 0.5, max_settle_s: 5.0}
    vibration: {amplitude_mm: 0.04, frequency_hz: 200.0, ramp_s: 0.05}
    profiler: {pixels: 200, pitch_um: 50.0, rate_hz: 50.0, noise_um: 1.0, dropout_prob: 0.01}
    grains_topic_rate_hz: 25.0
";

/// Writes `scene` into `dir` and settles its pile once; returns (scene file, pile).
fn scene_and_pile(dir: &Path, scene: &str) -> (PathBuf, PathBuf) {
    let (file, pile) = (dir.join("scene.yaml"), dir.join("pile.bin"));
    std::fs::write(&file, scene).unwrap();
    heapflow_run(&[
        "pile".as_ref(),
        file.as_os_str(),
        "--out".as_ref(),
        pile.as_os_str(),
        "--quiet".as_ref(),
    ])
    .expect_ok();
    (file, pile)
}

/// `heapflow sim SCENE --pile PILE --out OUT --quiet --threads T EXTRA...`.
fn sim(scene: &Path, pile: &Path, out: &Path, threads: u32, extra: &[&str]) -> common::Run {
    let mut args: Vec<String> = sim_args(scene, pile, out).into();
    args.extend(["--quiet".into(), "--threads".into(), threads.to_string()]);
    args.extend(extra.iter().map(|s| s.to_string()));
    heapflow_run(&args)
}

/// `heapflow sim --resume DIR --quiet --threads T EXTRA...`.
fn resume(dir: &Path, threads: u32, extra: &[&str]) -> common::Run {
    let mut args = vec![
        "sim".to_string(),
        "--resume".into(),
        dir.display().to_string(),
        "--quiet".into(),
        "--threads".into(),
        threads.to_string(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    heapflow_run(&args)
}

/// Starts `heapflow ARGS...` and SIGKILLs it as soon as `index` (the number of the
/// checkpoint on disk, if any) reaches 2, asserting that it was still running then.
fn kill_after_second_checkpoint<S: AsRef<std::ffi::OsStr>>(
    args: &[S],
    index: impl Fn() -> Option<u64>,
    what: &str,
) {
    let mut child = heapflow_command(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while index().is_none_or(|i| i < 2) {
        assert!(
            child.try_wait().unwrap().is_none(),
            "{what} ended before its second checkpoint was seen"
        );
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no second checkpoint"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(
        child.try_wait().unwrap().is_none(),
        "{what} ended before the kill"
    );
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
}

/// Every message of the bag in `dir`: (topic, log time, publish time, payload), in
/// file order.
fn messages(dir: &Path) -> Vec<(String, u64, u64, Vec<u8>)> {
    BagReader::open(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .messages()
        .map(|m| {
            let m = m.unwrap();
            (m.topic, m.log_time_ns, m.publish_time_ns, m.data)
        })
        .collect()
}

fn assert_same_messages(a: &Path, b: &Path) {
    let (ma, mb) = (messages(a), messages(b));
    assert!(ma.len() > 50, "{}: only {} messages", a.display(), ma.len());
    let first = ma.iter().zip(&mb).position(|(x, y)| x != y);
    assert!(
        ma.len() == mb.len() && first.is_none(),
        "{} ({} messages) and {} ({}) differ from message {first:?} on",
        a.display(),
        ma.len(),
        b.display(),
        mb.len()
    );
}

fn sim_args(scene: &Path, pile: &Path, out: &Path) -> [String; 6] {
    [
        "sim".into(),
        scene.display().to_string(),
        "--pile".into(),
        pile.display().to_string(),
        "--out".into(),
        out.display().to_string(),
    ]
}

#[test]
fn stopped_and_resumed_runs_hold_the_messages_of_an_uninterrupted_run_2d() {
    let tmp = ScratchDir::new("ckpt-2d");
    let (scene, pile) = scene_and_pile(tmp.path(), common::SMALL_PILE_SCENE);
    let plain = tmp.path().join("plain");
    let run = |out: &Path, threads: u32, extra: &[&str]| {
        sim(
            &scene,
            &pile,
            out,
            threads,
            &[&["--duration", "0.25"], extra].concat(),
        )
    };
    run(&plain, 1, &[]).expect_ok();

    // Checkpoint at 1 thread, resume at 1 thread up to the next checkpoint, then at 2.
    let a = tmp.path().join("a");
    let every = ["--checkpoint-every", "0.1"];
    let stop = |n: &'static str| ["--stop-after-checkpoint", n];
    let r = run(&a, 1, &[every, stop("1")].concat()).expect_ok();
    assert!(
        r.stderr().contains("stopped after checkpoint 1"),
        "{}",
        r.text()
    );
    assert!(
        !a.join("metadata.yaml").exists(),
        "the stop leaves the bag unfinished"
    );
    let ck = checkpoint::read(&a).unwrap();
    assert_eq!((ck.index, ck.every_s), (1, 0.1));
    resume(&a, 1, &stop("2")).expect_ok();
    assert_eq!(checkpoint::read(&a).unwrap().index, 2);
    let r = resume(&a, 2, &[]).expect_ok();
    assert!(r.stderr().contains("bag: "), "{}", r.text());
    assert!(
        !checkpoint::path_in(&a).exists(),
        "a finished run leaves no checkpoint"
    );
    assert_same_messages(&plain, &a);

    // Checkpoint and resume at 2 threads.
    let b = tmp.path().join("b");
    run(&b, 2, &[every, stop("2")].concat()).expect_ok();
    resume(&b, 2, &[]).expect_ok();
    assert_same_messages(&plain, &b);

    // The resumed bag is a rosbag2 bag that rosbags and mcap read through.
    let (v, printed) = common::bag_readers_agree(&a, &tmp.path().join("readers.json"));
    let n = messages(&plain).len() as u64;
    let total: u64 = v["topics"]
        .as_object()
        .unwrap()
        .values()
        .map(|t| t["mcap"]["count"].as_u64().unwrap())
        .sum();
    assert_eq!(total, n, "{printed}");
}

#[test]
fn a_3d_run_resumes_bit_for_bit_with_every_instrument_on() {
    let tmp = ScratchDir::new("ckpt-3d");
    let (scene, pile) = scene_and_pile(tmp.path(), SMALL_3D_SCENE);
    let plain = tmp.path().join("plain");
    sim(&scene, &pile, &plain, 2, &[]).expect_ok();
    let r = tmp.path().join("r");
    sim(
        &scene,
        &pile,
        &r,
        1,
        &["--checkpoint-every", "0.07", "--stop-after-checkpoint", "1"],
    )
    .expect_ok();
    resume(&r, 2, &[]).expect_ok();
    assert_same_messages(&plain, &r);
    let grains = BagReader::open(&r)
        .unwrap()
        .topic("/grains")
        .unwrap()
        .message_count;
    assert!(grains > 2, "{grains} /grains messages");
}

#[test]
fn a_run_killed_mid_run_resumes_without_duplicates() {
    let tmp = ScratchDir::new("ckpt-kill");
    let (scene, pile) = scene_and_pile(tmp.path(), common::SMALL_PILE_SCENE);
    let d = "0.5";
    let plain = tmp.path().join("plain");
    sim(&scene, &pile, &plain, 2, &["--duration", d]).expect_ok();

    let k = tmp.path().join("k");
    let mut args: Vec<String> = sim_args(&scene, &pile, &k).into();
    args.extend(
        [
            "--quiet",
            "--threads",
            "2",
            "--duration",
            d,
            "--checkpoint-every",
            "0.05",
        ]
        .map(String::from),
    );
    // Ten more checkpoints were to come.
    kill_after_second_checkpoint(
        &args,
        || checkpoint::read(&k).ok().map(|c| c.index),
        "the run",
    );
    assert!(!k.join("metadata.yaml").exists());
    let ck = checkpoint::read(&k).unwrap();
    assert!(ck.index >= 2, "{}", ck.index);
    resume(&k, 1, &[]).expect_ok();
    assert_same_messages(&plain, &k);
    let entries: Vec<String> = std::fs::read_dir(&k)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(entries.len(), 2, "only the bag is left: {entries:?}");
}

#[test]
fn damaged_foreign_and_finished_checkpoints_are_refused() {
    let tmp = ScratchDir::new("ckpt-refuse");
    let short = common::SMALL_PILE_SCENE.replace("duration_s: 1.0", "duration_s: 0.1");
    let (scene, pile) = scene_and_pile(tmp.path(), &short);
    let src = tmp.path().join("src");
    sim(
        &scene,
        &pile,
        &src,
        1,
        &["--checkpoint-every", "0.05", "--stop-after-checkpoint", "1"],
    )
    .expect_ok();
    let ck_bytes = std::fs::read(checkpoint::path_in(&src)).unwrap();
    // A copy of the stopped run with its checkpoint replaced by `bytes`.
    let copy = |name: &str, bytes: &[u8]| -> PathBuf {
        let dir = tmp.path().join(name);
        std::fs::create_dir(&dir).unwrap();
        for e in std::fs::read_dir(&src).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), dir.join(e.file_name())).unwrap();
        }
        std::fs::write(checkpoint::path_in(&dir), bytes).unwrap();
        dir
    };
    let refused = |dir: &Path, extra: &[&str], why: &str| {
        let err = resume(dir, 1, extra).expect_err();
        let file = checkpoint::path_in(dir).display().to_string();
        assert!(
            err.contains(why) && (err.contains(&file) || err.contains(&dir.display().to_string())),
            "expected {why:?} naming {file}:\n{err}"
        );
    };
    let truncated = copy("truncated", &ck_bytes[..ck_bytes.len() / 2]);
    refused(
        &truncated,
        &[],
        "checksum mismatch: the file is truncated or damaged",
    );
    let mut flipped = ck_bytes.clone();
    flipped[ck_bytes.len() / 3] ^= 0x04;
    let flipped = copy("flipped", &flipped);
    refused(&flipped, &[], "checksum mismatch");

    // Another heapflow version: the version text patched, the checksum made right.
    let ours = env!("CARGO_PKG_VERSION").as_bytes();
    let at = ck_bytes
        .windows(ours.len())
        .position(|w| w == ours)
        .unwrap();
    let mut other = ck_bytes.clone();
    other[at..at + ours.len()].fill(b'9');
    let n = other.len() - 8;
    let sum = heapflow::dem::codec::fnv1a(&other[..n]);
    other[n..].copy_from_slice(&sum.to_le_bytes());
    let other = copy("other-version", &other);
    refused(&other, &[], "written by heapflow 9");

    // Another scene: the seed differs.
    let seeded = tmp.path().join("seeded.yaml");
    let text = std::fs::read_to_string(&scene).unwrap();
    std::fs::write(&seeded, text.replace("seed: 3", "seed: 4")).unwrap();
    let same = copy("same", &ck_bytes);
    let err = heapflow_run(&[
        "sim",
        seeded.to_str().unwrap(),
        "--resume",
        same.to_str().unwrap(),
        "--quiet",
    ])
    .expect_err();
    assert!(
        err.contains("another scene") && err.contains("`seed`"),
        "{err}"
    );

    // The untouched copy resumes (with its own scene given, too), then is finished.
    let r = heapflow_run(&[
        "sim",
        scene.to_str().unwrap(),
        "--resume",
        same.to_str().unwrap(),
        "--quiet",
    ]);
    r.expect_ok();
    let err = resume(&same, 2, &[]).expect_err();
    assert!(
        err.contains("finished bag") && err.contains("nothing to resume"),
        "{err}"
    );

    // No checkpoint at all, and the continuum tier.
    let none = tmp.path().join("none");
    std::fs::create_dir(&none).unwrap();
    refused(&none, &[], "heapflow-checkpoint.bin");
    let err = heapflow_run(&[
        "sim",
        common::launch_config("ndt_2d.yaml").to_str().unwrap(),
        "--out",
        tmp.path().join("ndt").to_str().unwrap(),
        "--checkpoint-every",
        "0.1",
        "--quiet",
    ])
    .expect_err();
    assert!(err.contains("DEM-only"), "{err}");
}

/// `heapflow pile SCENE --out PILE --quiet --threads T EXTRA...`.
fn pile(scene: &Path, out: &Path, threads: u32, extra: &[&str]) -> common::Run {
    let mut args = vec![
        "pile".to_string(),
        scene.display().to_string(),
        "--out".into(),
        out.display().to_string(),
        "--quiet".into(),
        "--threads".into(),
        threads.to_string(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    heapflow_run(&args)
}

/// `heapflow pile --resume PILE --quiet --threads T`.
fn resume_pile(out: &Path, threads: u32) -> common::Run {
    heapflow_run(&[
        "pile",
        "--resume",
        out.to_str().unwrap(),
        "--quiet",
        "--threads",
        &threads.to_string(),
    ])
}

#[test]
fn a_settling_stopped_or_killed_and_resumed_saves_the_uninterrupted_pile() {
    let tmp = ScratchDir::new("ckpt-settle");
    for (dim, text) in [("2d", common::SMALL_PILE_SCENE), ("3d", SMALL_3D_SCENE)] {
        let scene = tmp.path().join(format!("{dim}.yaml"));
        std::fs::write(&scene, text).unwrap();
        let plain = tmp.path().join(format!("{dim}-plain.pile"));
        pile(&scene, &plain, 2, &[]).expect_ok();
        let want = std::fs::read(&plain).unwrap();

        // Stopped after its second checkpoint, on 1 thread; resumed on 2.
        let stopped = tmp.path().join(format!("{dim}-stopped.pile"));
        let settling = checkpoint::settling_path(&stopped);
        let err = pile(
            &scene,
            &stopped,
            1,
            &["--checkpoint-every", "0.02", "--stop-after-checkpoint", "2"],
        )
        .expect_err();
        assert!(
            err.contains("settling checkpoint 2") && err.contains("heapflow pile --resume"),
            "{err}"
        );
        assert!(!stopped.exists() && settling.exists(), "{dim}");
        assert_eq!(checkpoint::read_at(&settling).unwrap().index, 2);
        resume_pile(&stopped, 2).expect_ok();
        assert!(
            std::fs::read(&stopped).unwrap() == want,
            "{dim}: the resumed pile differs"
        );
        assert!(!settling.exists(), "{dim}: the settling checkpoint is left");

        // Killed (SIGKILL) after its second checkpoint.
        let killed = tmp.path().join(format!("{dim}-killed.pile"));
        let settling = checkpoint::settling_path(&killed);
        // Some 18 more checkpoints were to come.
        kill_after_second_checkpoint(
            &[
                "pile",
                scene.to_str().unwrap(),
                "--out",
                killed.to_str().unwrap(),
                "--quiet",
                "--threads",
                "2",
                "--checkpoint-every",
                "0.01",
            ],
            || checkpoint::read_at(&settling).ok().map(|c| c.index),
            &format!("{dim}: the settling"),
        );
        assert!(!killed.exists(), "{dim}: a killed settling wrote its pile");
        resume_pile(&killed, 1).expect_ok();
        assert!(
            std::fs::read(&killed).unwrap() == want,
            "{dim}: the resumed pile differs"
        );
        assert!(!settling.exists());
    }
}

#[test]
fn finished_missing_damaged_and_clashing_settling_checkpoints_are_refused() {
    let tmp = ScratchDir::new("ckpt-settle-refuse");
    let scene = tmp.path().join("scene.yaml");
    std::fs::write(&scene, common::SMALL_PILE_SCENE).unwrap();
    let out = tmp.path().join("p.pile");
    let settling = checkpoint::settling_path(&out);
    for bad in ["0", "-1", "nan"] {
        let err = pile(&scene, &out, 1, &["--checkpoint-every", bad]).expect_err();
        assert!(err.contains("--checkpoint-every"), "{bad}: {err}");
    }
    let err = resume_pile(&out, 1).expect_err();
    assert!(
        err.contains("no settling checkpoint") && err.contains("p.pile.settling"),
        "{err}"
    );
    pile(
        &scene,
        &out,
        1,
        &["--checkpoint-every", "0.05", "--stop-after-checkpoint", "1"],
    )
    .expect_err();
    let good = std::fs::read(&settling).unwrap();
    // A second settling onto the same pile would overwrite the first one's checkpoint.
    let err = pile(&scene, &out, 1, &["--checkpoint-every", "0.05"]).expect_err();
    assert!(
        err.contains("unfinished settling") && err.contains("--resume"),
        "{err}"
    );
    let mut flipped = good.clone();
    flipped[good.len() / 2] ^= 0x20;
    std::fs::write(&settling, &flipped).unwrap();
    let err = resume_pile(&out, 1).expect_err();
    assert!(
        err.contains("checksum mismatch") && err.contains("p.pile.settling"),
        "{err}"
    );
    std::fs::write(&settling, &good).unwrap();
    resume_pile(&out, 1).expect_ok();
    let err = resume_pile(&out, 1).expect_err();
    assert!(
        err.contains("finished pile") && err.contains("nothing to resume"),
        "{err}"
    );
    // A --resume with a scene or --out is a usage error.
    let err = heapflow_run(&[
        "pile",
        scene.to_str().unwrap(),
        "--resume",
        out.to_str().unwrap(),
    ])
    .expect_err();
    assert!(err.contains("cannot be used with"), "{err}");
}
