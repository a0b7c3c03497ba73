//! `heapflow analyze` as a user runs it: on a profile CSV of a pile that relaxes exactly
//! by the NDT model (written with the synthetic generator, the format lab software
//! exports), on a bag that `heapflow sim` wrote, and on bad input, which must give an
//! error saying what and where and leave nothing behind.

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
