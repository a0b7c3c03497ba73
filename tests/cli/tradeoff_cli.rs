//! `heapflow tradeoff` as a user runs it, on a tiny pile (R = 8 mm, ~200 disks; a
//! 3 mm 3D cone of ~200 spheres for the dim knob) and 0.2 s of vibration: the CSV's
//! columns and rows, zero error on each reference row, finite errors elsewhere, a
//! setting that blows up reported as a failed row (not the end of the sweep), dt rows
//! sharing the scene's pile, the plot and the summary, the pile cache on a second
//! sweep, the continuum `ndt` tier row, and the errors for bad input. About 15 s in
//! --release on 2 cores.

use crate::common;
use crate::common::ScratchDir;
use std::path::Path;

fn tradeoff(args: &[&str]) -> (bool, String, String) {
    common::heapflow("tradeoff", args)
}

/// (header, rows) of a CSV whose only quoted field is the last.
fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| {
            let (head, note) = l.split_once(",\"").expect("a quoted note last");
            let mut f: Vec<String> = head.split(',').map(String::from).collect();
            f.push(note.trim_end_matches('"').to_string());
            f
        })
        .collect();
    (header, rows)
}

#[test]
fn tradeoff_writes_csv_plot_and_summary() {
    let dir = ScratchDir::new("tradeoff_cli");
    let scene = dir.path().join("tiny.yaml");
    std::fs::write(&scene, common::SMALL_PILE_SCENE).unwrap();
    let cache = dir.path().join("cache");
    let out = dir.path().join("out");
    let (s, c, o) = (
        scene.to_str().unwrap(),
        cache.to_str().unwrap(),
        out.to_str().unwrap(),
    );
    let args = [
        s,
        "--out",
        o,
        "--knobs",
        "kn,dt,dim,precision,tier",
        "--kn-values",
        "1e2,3e3,1e4",
        "--dt-values",
        "0.05,0.02",
        "--dt-scene-pile",
        "--vib-s",
        "0.2",
        "--seeds",
        "2",
        "--dim-radius-mm",
        "3",
        "--threads",
        "1",
        "--cache-dir",
        c,
    ];
    let (ok, stdout, stderr) = tradeoff(&args);
    assert!(ok, "{stdout}\n{stderr}");
    assert!(
        stdout.contains("precision: the DEM core is built for f64 only"),
        "{stdout}"
    );
    assert!(!stdout.contains("tier: only `dem` exists"), "{stdout}");
    for f in [
        "tradeoff.csv",
        "tradeoff.png",
        "tradeoff.svg",
        "summary.txt",
    ] {
        let len = std::fs::metadata(out.join(f)).map(|m| m.len()).unwrap_or(0);
        assert!(len > 0, "{f} missing or empty");
    }
    let png = std::fs::read(out.join("tradeoff.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");

    let (header, rows) = read_csv(&out.join("tradeoff.csv"));
    assert_eq!(header, heapflow::studies::tradeoff::CSV_COLUMNS);
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let knobs: Vec<(&str, &str)> = rows
        .iter()
        .map(|r| (r[col("knob")].as_str(), r[col("value")].as_str()))
        .collect();
    assert_eq!(
        knobs,
        [
            ("kn", "100"),
            ("kn", "3e3"),
            ("kn", "1e4"),
            ("dt", "0.05"),
            ("dt", "0.02"),
            ("dim", "2D"),
            ("dim", "3D"),
            ("tier", "dem"),
            ("tier", "ndt"),
            ("seed", "3"),
            ("seed", "4"),
        ],
        "no precision rows: only f64 exists"
    );
    let f = |r: &Vec<String>, name: &str| -> f64 {
        r[col(name)]
            .parse()
            .unwrap_or_else(|_| panic!("{name} = {:?} in {r:?}", r[col(name)]))
    };
    let errs = [
        "repose_err",
        "rms_mid_rel",
        "rms_end_rel",
        "flux_err",
        "max_err",
    ];
    // k_n = 100 is far too soft for grains falling onto the pile: a failed row.
    let soft = &rows[0];
    assert!(soft[col("note")].contains("failed:"), "{soft:?}");
    assert!(soft[col("note")].contains("blow-up"), "{soft:?}");
    for name in [
        "wall_s_per_sim_s",
        "repose_deg",
        "max_err",
        "within_seed_spread",
    ] {
        assert!(
            soft[col(name)].is_empty(),
            "{name} of a failed row: {soft:?}"
        );
    }
    let ndt_row = 8;
    for (k, r) in rows.iter().enumerate().skip(1) {
        let reference = r[col("reference")] == "true";
        for e in errs {
            let v = f(r, e);
            assert!(v.is_finite() && v >= 0.0, "{e} = {v} in {r:?}");
            if reference {
                assert_eq!(v, 0.0, "the reference row has zero {e}: {r:?}");
            }
        }
        if k == ndt_row {
            continue; // checked below
        }
        for name in [
            "wall_s_per_sim_s",
            "us_per_grain_step",
            "repose_deg",
            "grains",
        ] {
            let v = f(r, name);
            assert!(v.is_finite() && v > 0.0, "{name} = {v} in {r:?}");
        }
        // The fill is far steeper than repose; a settled pile of rough disks lies at
        // some 10-35 degrees.
        let repose = f(r, "repose_deg");
        assert!((5.0..40.0).contains(&repose), "repose {repose} in {r:?}");
        assert!(r[col("c")].is_empty(), "no --fit, no c: {r:?}");
        if !reference && r[col("knob")] != "tier" {
            assert!(f(r, "max_err") > 0.0, "a different run differs: {r:?}");
        }
    }
    // kn = 1e4 is the scene's own setting: the dt = 0.05 row, the tier row and the first
    // seed row are the same run, measured once.
    let same = |a: usize, b: usize, name: &str| assert_eq!(rows[a][col(name)], rows[b][col(name)]);
    for name in ["wall_s_per_sim_s", "repose_deg", "flux_frac_per_s"] {
        for b in [3, 7, 9] {
            same(2, b, name);
        }
    }
    // dt = 0.02 starts from the scene's pile: the same settled pile, a finer step.
    same(2, 4, "repose_deg");
    assert!(f(&rows[4], "steps") > 2.0 * f(&rows[3], "steps"));
    assert!(rows[4][col("note")].contains("pile settled at the scene's dt"));
    assert_eq!(f(&rows[6], "dimension"), 3.0);
    assert!(rows[5][col("note")].contains("base radius 3 mm"));
    // The continuum row: no grains, its own (relaxed) pile and profiles, errors against
    // the DEM that are not zero, and far cheaper than the DEM.
    let ndt = &rows[ndt_row];
    assert_eq!(f(ndt, "grains"), 0.0, "{ndt:?}");
    assert!(ndt[col("note")].contains("continuum NDT"), "{ndt:?}");
    assert!(ndt[col("c")].is_empty(), "no --fit, no c: {ndt:?}");
    assert!(
        ndt[col("flux_mass_per_s")].is_empty(),
        "no porosity: {ndt:?}"
    );
    for name in ["wall_s_per_sim_s", "steps", "repose_deg", "flux_frac_per_s"] {
        let v = f(ndt, name);
        assert!(v.is_finite() && v > 0.0, "{name} = {v} in {ndt:?}");
    }
    // Relaxed just below the tier's mu = 0.318 (paper_2d's grains, heapflow's DEM fit):
    // at most atan(0.98 * 0.318) = 17.3 deg, less where the top is rounded.
    let repose = f(ndt, "repose_deg");
    assert!((12.0..17.4).contains(&repose), "ndt repose {repose}");
    for e in ["repose_err", "rms_mid_rel", "rms_end_rel", "flux_err"] {
        assert!(f(ndt, e) > 0.0, "{e}: {ndt:?}");
    }
    assert!(f(ndt, "wall_s_per_sim_s") < f(&rows[7], "wall_s_per_sim_s"));
    // Softer springs: fewer steps per simulated second, so cheaper.
    assert!(f(&rows[1], "steps") < f(&rows[2], "steps"));
    // The within-spread verdict is given for the kn rows (the seed rows set it).
    assert!(["true", "false"].contains(&rows[1][col("within_seed_spread")].as_str()));
    assert!(stdout.contains("run-to-run noise floor"), "{stdout}");
    assert!(rows.iter().any(|r| r[col("pareto")] == "true"));

    // Same sweep again: every pile comes from the cache, with its settling time (the
    // one that blew up was never cached and blows up again).
    let out2 = dir.path().join("out2");
    let mut args2 = args;
    args2[2] = out2.to_str().unwrap();
    let (ok, stdout, stderr) = tradeoff(&args2);
    assert!(ok, "{stdout}\n{stderr}");
    let settled: Vec<&str> = stderr
        .lines()
        .filter(|l| l.starts_with("settling the pile"))
        .collect();
    assert_eq!(settled.len(), 1, "{stderr}");
    assert!(settled[0].contains("kn = 100"), "{stderr}");
    let (_, rows2) = read_csv(&out2.join("tradeoff.csv"));
    for (a, b) in rows
        .iter()
        .zip(&rows2)
        .skip(1)
        .filter(|(a, _)| a[col("value")] != "ndt")
    {
        assert_eq!(b[col("pile_cached")], "true");
        assert_eq!(a[col("settle_wall_s")], b[col("settle_wall_s")]);
        assert_eq!(a[col("repose_deg")], b[col("repose_deg")]);
    }

    // The output directory exists now: refused, nothing touched.
    let (ok, _, stderr) = tradeoff(&args);
    assert!(!ok);
    assert!(stderr.contains("already exists"), "{stderr}");
}

#[test]
fn tradeoff_refuses_bad_input() {
    let dir = ScratchDir::new("tradeoff_cli_bad");
    let scene = dir.path().join("tiny.yaml");
    std::fs::write(&scene, common::SMALL_PILE_SCENE).unwrap();
    let out = dir.path().join("out");
    let (s, o) = (scene.to_str().unwrap(), out.to_str().unwrap());
    let cases: [(&[&str], &str); 6] = [
        (&["--knobs", "kn,speed"], "unknown knob `speed`"),
        (&["--knobs", "kn,kn"], "`kn` is given twice"),
        (&["--kn-values", "1e4,-3"], "-3 is not a positive number"),
        (&["--kn-values", "1e4,1e9"], "contact.k_n"),
        (&["--vib-s", "1", "--fit"], "--fit needs at least 2 s"),
        (&["--seeds", "0"], "--seeds must be at least 1"),
    ];
    for (extra, msg) in cases {
        let args = [&[s, "--out", o, "--threads", "1"][..], extra].concat();
        let (ok, stdout, stderr) = tradeoff(&args);
        assert!(!ok, "{extra:?} accepted: {stdout}");
        assert!(stderr.contains(msg), "{extra:?}: {stderr}");
        assert!(!out.exists(), "{extra:?} left an output directory");
    }
}
