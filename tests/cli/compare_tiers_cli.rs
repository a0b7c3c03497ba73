//! `heapflow compare-tiers` as a user runs it, on the tiny pile of tests/cli/tradeoff_cli.rs
//! (R = 8 mm, ~200 disks) and 0.2 s of vibration: the files, one compare.csv row per
//! sample (t = 0, the end of the ramp, every 0.1 s), both tiers' profiles on the same
//! bins, the fractions that have left, the summary's costs, the pile cache on a second
//! run, the NDT started from the DEM's surface, and the errors for bad input. About 10 s in --release on 2 cores.

use crate::common;
use crate::common::ScratchDir;

fn compare(args: &[&str]) -> (bool, String, String) {
    common::heapflow("compare-tiers", args)
}

#[test]
fn compare_tiers_writes_the_comparison() {
    let dir = ScratchDir::new("compare_tiers_cli");
    let scene = dir.path().join("tiny.yaml");
    std::fs::write(&scene, common::SMALL_PILE_SCENE).unwrap();
    let cache = dir.path().join("cache");
    let out = dir.path().join("out");
    let args = [
        scene.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--vib-s",
        "0.2",
        "--every-s",
        "0.1",
        "--threads",
        "1",
        "--cache-dir",
        cache.to_str().unwrap(),
    ];
    let (ok, stdout, stderr) = compare(&args);
    assert!(ok, "{stdout}\n{stderr}");
    for f in [
        "compare.csv",
        "profiles.csv",
        "profiles.png",
        "profiles.svg",
        "summary.txt",
    ] {
        let len = std::fs::metadata(out.join(f)).map(|m| m.len()).unwrap_or(0);
        assert!(len > 0, "{f} missing or empty");
    }
    assert!(stdout.contains("initial states differ"), "{stdout}");
    assert!(
        stdout.contains("dem: ") && stdout.contains("ndt: "),
        "{stdout}"
    );

    let text = std::fs::read_to_string(out.join("compare.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header, heapflow::studies::compare_tiers::COMPARE_COLUMNS);
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    let t: Vec<f64> = rows.iter().map(|r| r[0]).collect();
    // Bag times 0, the end of the ramp (0.05 s), then every 0.1 s after it: all on
    // /vibration stamps (1 kHz), where both tiers are sampled.
    assert_eq!(t, [0.0, 0.05, 0.15, 0.25], "{text}");
    for r in &rows {
        let (rms, mean_dem, mean_ndt, left_dem, left_ndt) = (r[2], r[4], r[5], r[6], r[7]);
        assert!(rms.is_finite() && rms > 0.0, "{r:?}");
        assert!(mean_dem > 0.1 && mean_ndt > 0.1, "mean heights [mm]: {r:?}");
        assert!((0.0..1.0).contains(&left_dem) && (0.0..1.0).contains(&left_ndt));
        assert!((r[3] - rms / mean_dem).abs() < 1e-5 * r[3], "{r:?}");
    }
    assert_eq!(
        (rows[0][6], rows[0][7]),
        (0.0, 0.0),
        "nothing has left at t = 0"
    );
    // The relaxed NDT pile reaches the rim: it pours over it while vibrated.
    assert!(rows[3][7] > 0.0, "{text}");
    for w in rows.windows(2) {
        assert!(
            w[1][6] >= w[0][6] && w[1][7] >= w[0][7],
            "left fractions grow"
        );
    }
    // Both tiers' profiles on the same 16 bins of 1 d at every sample.
    let prof = std::fs::read_to_string(out.join("profiles.csv")).unwrap();
    for tier in ["dem", "ndt"] {
        let n = prof.lines().filter(|l| l.starts_with(tier)).count();
        assert_eq!(n, 16 * 4, "{tier}");
    }

    // Again: the DEM pile comes from the cache.
    let out2 = dir.path().join("out2");
    let mut args2 = args;
    args2[2] = out2.to_str().unwrap();
    let (ok, stdout, stderr) = compare(&args2);
    assert!(ok, "{stdout}\n{stderr}");
    assert!(stdout.contains("(pile cached)"), "{stdout}");
    assert!(!stderr.contains("settling the pile"), "{stderr}");

    // The NDT started from the DEM's settled surface starts elsewhere than from the
    // fill. Not necessarily closer: both are relaxed where steeper than the NDT's mu,
    // which on this tiny, steep pile is most of it (0.25 mm against 0.24 mm from the
    // fill with one settled pile, 0.12 against 0.16 with another; the pile is chaotic
    // in the order of summation).
    let out4 = dir.path().join("out4");
    let mut args4 = args;
    args4[2] = out4.to_str().unwrap();
    let args4 = [&args4[..], &["--ndt-start", "dem"]].concat();
    let (ok, stdout, stderr) = compare(&args4);
    assert!(ok, "{stdout}\n{stderr}");
    assert!(stdout.contains("--ndt-start dem"), "{stdout}");
    let text4 = std::fs::read_to_string(out4.join("compare.csv")).unwrap();
    let rms0: f64 = text4
        .lines()
        .nth(1)
        .unwrap()
        .split(',')
        .nth(2)
        .unwrap()
        .parse()
        .unwrap();
    assert!(
        rms0 != rows[0][2] && rms0 < 0.5 * rows[0][4],
        "from the DEM {rms0} mm, from the fill {} mm, DEM mean height {} mm",
        rows[0][2],
        rows[0][4]
    );
    let (ok, _, stderr) = compare(&[&args[..], &["--ndt-start", "grains"]].concat());
    assert!(
        !ok && stderr.contains("--ndt-start: `grains` is neither"),
        "{stderr}"
    );

    // Refused: the directory exists, a bad duration, a bad period.
    let out3 = dir.path().join("out3");
    let (s, c) = (scene.to_str().unwrap(), cache.to_str().unwrap());
    for (o, vib, every, msg) in [
        (&out, "0.2", "0.1", "already exists"),
        (&out3, "0", "0.1", "--vib-s: 0 is not a positive duration"),
        (&out3, "0.2", "0", "--every-s: 0 is not a positive period"),
    ] {
        let a = [
            s,
            "--out",
            o.to_str().unwrap(),
            "--vib-s",
            vib,
            "--every-s",
            every,
            "--threads",
            "1",
            "--cache-dir",
            c,
        ];
        let (ok, _, stderr) = compare(&a);
        assert!(!ok, "{a:?} accepted");
        assert!(stderr.contains(msg), "{a:?}: {stderr}");
    }
    assert!(!out3.exists());
}
