//! `heapflow analyze` as a user runs it: on a profile CSV of a pile that relaxes exactly
//! by the NDT model (written with the synthetic generator, the format lab software
//! exports), on a bag that `heapflow sim` wrote, and on bad input, which must give an
//! error saying what and where and leave nothing behind; and the paper's protocol
//! (`--protocol paper`, `--times paper`) on both kinds of input.

use crate::common;
use crate::common::{ScratchDir, heapflow_run};
use heapflow::analysis::Geometry;
use heapflow::analysis::io::write_profile_csv;
use heapflow::analysis::synthetic::{NdtPile, Profiler};
use serde_json::Value;
use std::path::Path;

const C: f64 = 0.068;
const MU: f64 = 0.35;
const V_VIB: f64 = 0.05;

fn fit_json(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("fit.json")).expect("fit.json"))
        .expect("fit.json is JSON")
}

/// A cone 12 mm high (slope 0.30) on a 40 mm disk relaxing by the NDT model, 3 s of
/// 50 Hz scans of the 800-pixel profiler, as a profile CSV.
fn ndt_csv(path: &Path, geometry: Geometry, noise: f64) {
    let mut pile = NdtPile::cone(geometry, C, MU, V_VIB, 0.04, 0.012, 0.30, 1600).unwrap();
    let mut profiler = Profiler::new(7).with_noise(noise);
    let scans: Vec<_> = (0..=150)
        .map(|k| {
            if k > 0 {
                pile.advance(0.02).unwrap();
            }
            profiler.scan(k as f64 * 0.02, |x| pile.height_at(x))
        })
        .collect();
    write_profile_csv(path, &scans).unwrap();
}

#[test]
fn a_lab_csv_of_an_ndt_pile_gives_back_c_and_mu() {
    let dir = ScratchDir::new("analyze_csv");
    let csv = dir.path().join("profiles.csv");
    ndt_csv(&csv, Geometry::Axisymmetric, 20e-6);
    let out = dir.path().join("out");
    let o = heapflow_run(&[
        "analyze",
        csv.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--geometry",
        "axisymmetric",
        "--v-vib",
        "0.05",
        "--fit-start",
        "0.1",
    ]);
    assert!(o.ok(), "{}", o.text());
    let f = fit_json(&out);
    let c = f["c"].as_f64().unwrap();
    let mu = f["mu"].as_f64().unwrap();
    assert!((c / C - 1.0).abs() < 0.05, "c = {c}\n{f}");
    assert!((mu / MU - 1.0).abs() < 0.05, "mu = {mu}\n{f}");
    assert_eq!(f["mu_fixed"], false);
    assert_eq!(f["geometry"], "axisymmetric");
    assert_eq!(f["v_vib"], 0.05);
    assert!(f["n_points"].as_u64().unwrap() > 100, "{f}");
    assert!(f.get("a").is_none(), "a CSV has no velocity profiles: {f}");
    // The lab positions by default, each a row per scan in flow.csv.
    let flow = std::fs::read_to_string(out.join("flow.csv")).unwrap();
    let mut lines = flow.lines();
    assert!(
        lines
            .next()
            .unwrap()
            .starts_with("t_s,r_m,slope,h_m,q_m2_s,v_mean_m_s,v_surface_m_s,fcc")
    );
    assert_eq!(lines.count(), 151 * 4);
    for stem in [
        "velocity_mean_vs_slope",
        "velocity_surface_vs_slope",
        "height_profiles",
    ] {
        for ext in ["png", "svg"] {
            let p = out.join(format!("{stem}.{ext}"));
            assert!(
                std::fs::metadata(&p)
                    .map(|m| m.len() > 1000)
                    .unwrap_or(false),
                "{p:?}"
            );
        }
    }
    // mu fixed (the laboratory convention): c alone.
    let out2 = dir.path().join("out_fixed");
    let o = heapflow_run(&[
        "analyze",
        csv.to_str().unwrap(),
        "--out",
        out2.to_str().unwrap(),
        "--geometry",
        "axisymmetric",
        "--v-vib",
        "0.05",
        "--mu",
        "0.35",
        "--fit-start",
        "0.1",
    ]);
    assert!(o.ok(), "{}", o.text());
    let f = fit_json(&out2);
    assert_eq!(f["mu_fixed"], true);
    assert_eq!(f["mu"], 0.35);
    assert!((f["c"].as_f64().unwrap() / C - 1.0).abs() < 0.05, "{f}");
}

/// `--times paper` on 3 s of 50 Hz scans from t = 0: the estimates of the scans nearest
/// 0.1 sqrt(2)^n s enter the fits, while every scan is still read and estimated (flow.csv
/// is the same file as with every scan); `--protocol paper` on the axisymmetric (3D)
/// CSV holds mu at 0.35, the synthetic pile's, and reports the mu-free fit beside it.
#[test]
fn the_paper_times_select_the_fitted_estimates_and_the_protocol_holds_mu() {
    let dir = ScratchDir::new("analyze_protocol_csv");
    let csv = dir.path().join("profiles.csv");
    ndt_csv(&csv, Geometry::Axisymmetric, 20e-6);
    let run = |name: &str, extra: &[&str]| -> (std::path::PathBuf, Value) {
        let out = dir.path().join(name);
        let mut args = vec![
            "analyze",
            csv.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--geometry",
            "axisymmetric",
            "--v-vib",
            "0.05",
        ];
        args.extend(extra);
        let o = heapflow_run(&args);
        assert!(o.ok(), "{name}: {}", o.text());
        let f = fit_json(&out);
        (out, f)
    };
    let (every_dir, every) = run("every", &[]);
    let (paper_dir, paper) = run("paper", &["--protocol", "paper"]);
    // Every scan: no selection recorded, no protocol, no mu-free block.
    assert_eq!(every["times"], "every", "{every}");
    assert_eq!(every["n_scans_fitted"], 151, "{every}");
    assert!(every["protocol"].is_null() && every.get("mu_free").is_none());
    assert!(every.get("fit_times_s").is_none() && every.get("protocol_overrides").is_none());
    // The paper's times up to 3 s, each the nearest 0.02 s scan.
    assert_eq!(paper["protocol"], "paper", "{paper}");
    assert_eq!(paper["times"], "paper", "{paper}");
    assert_eq!(
        paper["protocol_overrides"],
        serde_json::json!([]),
        "{paper}"
    );
    assert!((paper["times_tolerance_s"].as_f64().unwrap() - 0.01).abs() < 1e-9);
    let got: Vec<f64> = paper["fit_times_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_f64().unwrap())
        .collect();
    let want = [0.1, 0.14, 0.2, 0.28, 0.4, 0.56, 0.8, 1.14, 1.6, 2.26];
    assert_eq!(got.len(), want.len(), "{got:?}");
    assert!(
        got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-9),
        "{got:?}"
    );
    assert_eq!(paper["n_scans_fitted"], 10);
    // Four positions at ten times: at most 40 points (fewer where a flux is invalid or a
    // slope not below mu), against the hundreds of every scan.
    let n = paper["n_points"].as_u64().unwrap();
    assert!((30..=40).contains(&n), "{paper}");
    assert!(every["n_points"].as_u64().unwrap() > 400, "{every}");
    // mu held at the 3D value, c recovered; the free fit of the same selection too.
    assert_eq!(paper["mu_fixed"], true);
    assert_eq!(paper["mu"], 0.35);
    let c = paper["c"].as_f64().unwrap();
    assert!((c / C - 1.0).abs() < 0.05, "c = {c}\n{paper}");
    let free = &paper["mu_free"];
    for key in ["c", "c_err", "mu", "mu_err", "n_points"] {
        assert!(free[key].is_number(), "mu_free.{key}: {paper}");
    }
    assert_eq!(free["valid"], true, "{paper}");
    assert!(free["n_points"].as_u64().unwrap() >= n, "{paper}");
    let (c_free, mu_free) = (free["c"].as_f64().unwrap(), free["mu"].as_f64().unwrap());
    assert!((c_free / C - 1.0).abs() < 0.1, "{paper}");
    assert!((mu_free / MU - 1.0).abs() < 0.05, "{paper}");
    // Which scans are read does not change: the same estimates, row for row.
    let flow = |d: &Path| std::fs::read_to_string(d.join("flow.csv")).unwrap();
    assert_eq!(flow(&every_dir), flow(&paper_dir));
    // Explicit flags override the protocol, and fit.json says which.
    let (_, over) = run(
        "override",
        &["--protocol", "paper", "--mu", "free", "--times", "every"],
    );
    assert_eq!(over["protocol"], "paper");
    assert_eq!(
        over["protocol_overrides"],
        serde_json::json!(["mu", "times"])
    );
    assert_eq!(over["mu_fixed"], false);
    assert_eq!(over["times"], "every");
    assert!(over.get("mu_free").is_none(), "{over}");
    assert_eq!(over["c"], every["c"], "the same analysis as the default");
}

#[test]
fn bad_input_says_what_and_where_and_leaves_nothing_behind() {
    let dir = ScratchDir::new("analyze_bad");
    let good = dir.path().join("good.csv");
    ndt_csv(&good, Geometry::Planar, 0.0);
    let text_of = |p: &Path| std::fs::read_to_string(p).unwrap();
    let lines: Vec<String> = text_of(&good).lines().map(str::to_string).collect();
    let cases: Vec<(&str, String, Vec<&str>, &str)> = vec![
        (
            "ragged.csv",
            {
                let mut l = lines.clone();
                l[5] = l[5].rsplit_once(',').unwrap().0.to_string();
                l.join("\n")
            },
            vec!["--v-vib", "0.05", "--geometry", "planar"],
            "line 6",
        ),
        (
            "word.csv",
            {
                let mut l = lines.clone();
                l[3] = l[3]
                    .replacen(',', ",abc,", 1)
                    .rsplit_once(',')
                    .unwrap()
                    .0
                    .to_string();
                l.join("\n")
            },
            vec!["--v-vib", "0.05", "--geometry", "planar"],
            "line 4",
        ),
        (
            "short.csv",
            lines[..5].join("\n"),
            vec!["--v-vib", "0.05", "--geometry", "planar"],
            "4 scan(s)",
        ),
        (
            "no_vvib.csv",
            lines.join("\n"),
            vec!["--geometry", "planar"],
            "--v-vib",
        ),
        (
            "no_geometry.csv",
            lines.join("\n"),
            vec!["--v-vib", "0.05"],
            "--geometry",
        ),
    ];
    for (name, body, flags, want) in cases {
        let p = dir.path().join(name);
        std::fs::write(&p, body).unwrap();
        let out = dir.path().join(format!("out_{name}"));
        let mut args = vec![
            "analyze",
            p.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend(flags);
        let o = heapflow_run(&args);
        let t = o.text();
        assert_eq!(o.code(), Some(1), "{name}: {t}");
        assert!(t.contains(want), "{name}: the error names {want:?}: {t}");
        assert!(!out.exists(), "{name}: nothing may be written: {t}");
    }
    // Nothing half-written beside the target either.
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains("partial"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    // An existing, non-empty output directory is refused.
    let busy = dir.path().join("busy");
    std::fs::create_dir_all(&busy).unwrap();
    std::fs::write(busy.join("x"), "keep").unwrap();
    let o = heapflow_run(&[
        "analyze",
        good.to_str().unwrap(),
        "--out",
        busy.to_str().unwrap(),
        "--v-vib",
        "0.05",
        "--geometry",
        "planar",
    ]);
    assert_eq!(o.code(), Some(1), "{}", o.text());
    assert_eq!(std::fs::read_to_string(busy.join("x")).unwrap(), "keep");
}

/// A bag of the default scene: geometry (planar), v_vib and the disk size come from the
/// bag; its velocity profiles give the shear band and Eq. (19). The default pile is
/// small and noisy, so mu is held (with a free mu its slopes do not pin one down).
#[test]
fn a_heapflow_bag_is_analysed_with_its_scene_and_velocity_profiles() {
    let dir = ScratchDir::new("analyze_bag");
    let bag = dir.path().join("bag");
    let o = heapflow_run(&[
        "sim",
        common::launch_config("default.yaml").to_str().unwrap(),
        "--out",
        bag.to_str().unwrap(),
        "--duration",
        "1",
        "--quiet",
    ]);
    assert!(o.ok(), "{}", o.text());
    let out = dir.path().join("out");
    let o = heapflow_run(&[
        "analyze",
        bag.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--mu",
        "0.35",
    ]);
    assert!(o.ok(), "{}", o.text());
    let f = fit_json(&out);
    assert_eq!(f["geometry"], "planar", "{f}");
    // v_vib = 2 pi f A = 2 pi 200 Hz 0.04 mm.
    let v = f["v_vib"].as_f64().unwrap();
    assert!(
        (v - 2.0 * std::f64::consts::PI * 200.0 * 4e-5).abs() < 1e-9,
        "{f}"
    );
    // Positions scaled to the 10 mm disk: 2.5, 5, 7.5 mm.
    assert_eq!(
        f["positions_m"],
        serde_json::json!([0.0025, 0.005, 0.0075]),
        "{f}"
    );
    // The fit is made, with mu held as asked, from the bag's (slope, velocity) points.
    // Its c is not checked: the default pile drains off its 10 mm disk within a second
    // (some 70 of 270 grains are left), and c comes out consistent with zero (seen:
    // -0.0005 +- 0.001); the paper's c is checked on its own pile (issue 14's campaign).
    assert_eq!(f["mu_fixed"], true, "{f}");
    assert_eq!(f["mu"], 0.35, "{f}");
    assert!(f["n_points"].as_u64().unwrap() >= 30, "{f}");
    let c_err = f["c_err"].as_f64().unwrap();
    assert!(c_err.is_finite() && c_err > 0.0, "{f}");
    assert!(
        f.get("n_profiles").is_some(),
        "the bag's velocity profiles were used: {f}"
    );
    for stem in ["velocity_profiles_collapsed", "shear_band_vs_slope"] {
        assert!(out.join(format!("{stem}.png")).is_file(), "{stem}");
    }
    // The paper's protocol on the same bag: mu held at the 2D 0.28, the estimates of
    // the scans nearest t = 0.1 sqrt(2)^n s up to 1 s (the bag's scans lie at odd
    // multiples of 10 ms of paper time, so 0.1, 0.2, 0.4 and 0.8 s are ties, taken by
    // the earlier scan), the same positions, and the mu-free fit of the same points.
    let paper = dir.path().join("paper");
    let o = heapflow_run(&[
        "analyze",
        bag.to_str().unwrap(),
        "--out",
        paper.to_str().unwrap(),
        "--protocol",
        "paper",
    ]);
    assert!(o.ok(), "{}", o.text());
    let p = fit_json(&paper);
    assert_eq!(p["protocol"], "paper", "{p}");
    assert_eq!(p["protocol_overrides"], serde_json::json!([]), "{p}");
    assert_eq!(
        (&p["mu_fixed"], &p["mu"]),
        (&Value::from(true), &Value::from(0.28))
    );
    assert_eq!(p["times"], "paper");
    assert_eq!(p["positions_m"], f["positions_m"]);
    let got: Vec<f64> = p["fit_times_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_f64().unwrap())
        .collect();
    let want = [0.09, 0.15, 0.19, 0.29, 0.39, 0.57, 0.79];
    assert_eq!(got.len(), want.len(), "{got:?}");
    assert!(
        got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-6),
        "{got:?}"
    );
    let n = p["n_points"].as_u64().unwrap();
    assert!((2..=3 * 7).contains(&n), "{p}");
    let free = p["mu_free"].as_object().expect("a mu_free block");
    for key in ["c", "c_err", "mu", "mu_err", "n_points", "valid"] {
        assert!(free.contains_key(key), "mu_free.{key}: {p}");
    }
    assert!(free["n_points"].as_u64().unwrap() >= n, "{p}");
    assert_eq!(p["shear_band_window"], "upper_half", "{p}");
    // Eq. (18) over a fixed depth: recorded, and named as an override of the protocol.
    let fixed = dir.path().join("fixed");
    let o = heapflow_run(&[
        "analyze",
        bag.to_str().unwrap(),
        "--out",
        fixed.to_str().unwrap(),
        "--protocol",
        "paper",
        "--shear-band-depth",
        "4",
    ]);
    assert!(o.ok(), "{}", o.text());
    let q = fit_json(&fixed);
    assert_eq!(q["shear_band_window"], serde_json::json!({"depth_d": 4.0}));
    assert_eq!(
        q["protocol_overrides"],
        serde_json::json!(["shear_band_window"])
    );
    assert_eq!(q["c"], p["c"], "the window changes only the shear band");
    for bad in ["0", "-2", "nan"] {
        let out_bad = dir.path().join("fixed_bad");
        let o = heapflow_run(&[
            "analyze",
            bag.to_str().unwrap(),
            "--out",
            out_bad.to_str().unwrap(),
            "--shear-band-depth",
            bad,
        ]);
        assert_eq!(o.code(), Some(1), "{bad}: {}", o.text());
        assert!(o.text().contains("--shear-band-depth"), "{}", o.text());
        assert!(!out_bad.exists());
    }
    // A bag without /profile.
    let empty = dir.path().join("empty_bag");
    heapflow::io::bag::BagWriter::create(&empty)
        .unwrap()
        .finish()
        .unwrap();
    let out2 = dir.path().join("out2");
    let o = heapflow_run(&[
        "analyze",
        empty.to_str().unwrap(),
        "--out",
        out2.to_str().unwrap(),
    ]);
    assert_eq!(o.code(), Some(1));
    assert!(o.text().contains("/profile"), "{}", o.text());
    assert!(!out2.exists());
}
