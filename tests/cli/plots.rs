//! The figures of `heapflow::studies::plots`: every function writes a PNG that decodes to the
//! promised size and is not blank, and a well-formed SVG whose text holds the legend,
//! axis and fit labels; empty, NaN-ridden and degenerate data give a figure (with a
//! "no data" note where nothing is left), never an error or a panic.

use crate::common::ScratchDir;
use heapflow::studies::plots::{
    HEIGHT, NdtCurve, PlotFiles, PointSet, VelocitySlopeFigure, WIDTH, collapsed_velocity_profiles,
    height_profile_bands, height_profiles, shear_band_thickness, velocity_vs_slope,
};
use std::path::Path;

/// Checks both files and returns the SVG's text content, one string per `<text>`.
fn check(files: &PlotFiles, stem: &Path) -> Vec<String> {
    assert_eq!(
        files.png,
        stem.with_file_name(format!("{}.png", name(stem)))
    );
    assert_eq!(
        files.svg,
        stem.with_file_name(format!("{}.svg", name(stem)))
    );
    let img = image::open(&files.png)
        .unwrap_or_else(|e| panic!("{} does not decode: {e}", files.png.display()))
        .to_rgb8();
    assert_eq!(img.dimensions(), (WIDTH, HEIGHT));
    // Not a blank canvas: dark pixels of axes and text, and some in colour.
    let dark = img.pixels().filter(|p| p.0.iter().all(|&c| c < 80)).count();
    assert!(
        dark > 2000,
        "{}: only {dark} dark pixels",
        files.png.display()
    );
    let svg = std::fs::read_to_string(&files.svg).unwrap();
    let doc = roxmltree::Document::parse(&svg)
        .unwrap_or_else(|e| panic!("{} is not well-formed XML: {e}", files.svg.display()));
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "svg");
    assert_eq!(root.attribute("width"), Some(WIDTH.to_string().as_str()));
    assert_eq!(root.attribute("height"), Some(HEIGHT.to_string().as_str()));
    doc.descendants()
        .filter(|n| n.has_tag_name("text"))
        .map(|n| n.text().unwrap_or("").trim().to_string())
        .collect()
}

fn name(stem: &Path) -> String {
    stem.file_name().unwrap().to_string_lossy().into_owned()
}

fn assert_texts(texts: &[String], want: &[&str]) {
    for w in want {
        assert!(
            texts.iter().any(|t| t == w),
            "no text {w:?} in the SVG; it has {texts:?}"
        );
    }
}

/// Coloured (not grey) pixels: the data points and lines.
fn coloured_pixels(png: &Path) -> usize {
    let img = image::open(png).unwrap().to_rgb8();
    img.pixels()
        .filter(|p| {
            let [r, g, b] = p.0;
            let (hi, lo) = (r.max(g).max(b), r.min(g).min(b));
            hi - lo > 60
        })
        .count()
}

/// Fig. 3a-like data: v = c v_vib / mu^2 s / (1 - (s / mu)^2) at three positions.
fn ndt_sets(with_nan: bool) -> (Vec<PointSet>, NdtCurve) {
    let fit = NdtCurve {
        c: 0.068,
        c_err: 0.003,
        mu: 0.28,
        mu_err: Some(0.012),
        v_vib: 0.0503,
    };
    let sets = [10, 20, 30]
        .iter()
        .enumerate()
        .map(|(k, r)| {
            let mut points: Vec<(f64, f64)> = (0..40)
                .map(|i| {
                    let s = 0.04 + 0.005 * i as f64 + 0.01 * k as f64;
                    (
                        s,
                        fit.velocity(s) * (1.0 + 0.05 * ((i * 7 + k) % 5) as f64 - 0.1),
                    )
                })
                .collect();
            if with_nan {
                points.push((f64::NAN, 0.01));
                points.push((0.1, f64::NAN));
                points.push((f64::INFINITY, 0.01));
            }
            PointSet::new(format!("r = {r} mm"), points)
        })
        .collect();
    (sets, fit)
}

#[test]
fn velocity_against_slope_with_the_ndt_fit() {
    let work = ScratchDir::new("plots_velocity");
    let (sets, fit) = ndt_sets(true);
    let stem = work.path().join("figs/fig3a");
    let files = velocity_vs_slope(
        &stem,
        &VelocitySlopeFigure {
            title: "Depth-averaged velocity (Fig. 3a)",
            velocity: "v̄ₜ",
            efficiency: "c",
            sets: &sets,
            fit: Some(fit),
        },
    )
    .unwrap();
    let texts = check(&files, &stem);
    assert_texts(
        &texts,
        &[
            "r = 10 mm",
            "r = 20 mm",
            "r = 30 mm",
            "NDT model",
            "μ = 0.28",
            "c = 0.068 ± 0.003",
            "μ = 0.280 ± 0.012",
            "v_vib = 50.3 mm/s",
            "|∇h|",
            "v̄ₜ [mm/s]",
            "Depth-averaged velocity (Fig. 3a)",
        ],
    );
    assert!(!texts.iter().any(|t| t == "no data"));
    assert!(coloured_pixels(&files.png) > 1000);

    // Fig. 3c: the surface velocity with a fixed mu.
    let stem = work.path().join("fig3c");
    let fixed = NdtCurve {
        mu_err: None,
        c: 0.11,
        c_err: 0.0221,
        ..fit
    };
    let files = velocity_vs_slope(
        &stem,
        &VelocitySlopeFigure {
            title: "Surface velocity (Fig. 3c)",
            velocity: "vₜ₀",
            efficiency: "c₀",
            sets: &sets,
            fit: Some(fixed),
        },
    )
    .unwrap();
    assert_texts(
        &check(&files, &stem),
        &["c₀ = 0.11 ± 0.02", "μ = 0.28 (fixed)", "vₜ₀ [mm/s]"],
    );
}

#[test]
fn velocity_plots_of_nothing_nan_or_one_point_still_draw() {
    let work = ScratchDir::new("plots_velocity_empty");
    let (_, fit) = ndt_sets(false);
    let nan_only = [PointSet::new("r = 10 mm", vec![(f64::NAN, f64::NAN)])];
    let one = [PointSet::new("r = 20 mm", vec![(0.1, 0.002), (0.1, 0.002)])];
    let zero = [PointSet::new("r = 30 mm", vec![(0.0, 0.0)])];
    let cases: [(&str, &[PointSet], Option<NdtCurve>, bool); 6] = [
        ("empty", &[], None, true),
        ("empty_fit", &[], Some(fit), true),
        ("nan_only", &nan_only, None, true),
        ("one_point", &one, None, false),
        ("zero", &zero, Some(fit), false),
        (
            "bad_fit",
            &one,
            Some(NdtCurve {
                mu: f64::NAN,
                ..fit
            }),
            false,
        ),
    ];
    for (name, sets, fit, no_data) in cases {
        let stem = work.path().join(name);
        let files = velocity_vs_slope(
            &stem,
            &VelocitySlopeFigure {
                title: name,
                velocity: "v̄ₜ",
                efficiency: "c",
                sets,
                fit,
            },
        )
        .unwrap_or_else(|e| panic!("{name}: {e:#}"));
        let texts = check(&files, &stem);
        assert_eq!(
            texts.iter().any(|t| t == "no data"),
            no_data,
            "{name}: {texts:?}"
        );
        for s in sets {
            assert_texts(&texts, &[s.label.as_str()]);
        }
    }
}

#[test]
fn height_profiles_at_several_times() {
    let work = ScratchDir::new("plots_heights");
    let profiles: Vec<PointSet> = [0.0, 0.26, 0.5, 1.0, 2.0, 3.0, 5.0]
        .iter()
        .enumerate()
        .map(|(k, t)| {
            let h0 = 0.014 - 0.0015 * k as f64;
            let points = (0..800)
                .map(|p| {
                    let r = p as f64 * 50e-6;
                    // Dropouts in the middle, nothing beyond the pile's foot.
                    let h = (h0 - 0.35 * r).max(0.0);
                    (r, if p % 97 == 3 { f64::NAN } else { h })
                })
                .collect();
            PointSet::new(format!("t = {t} s"), points)
        })
        .collect();
    let stem = work.path().join("fig1c");
    let files = height_profiles(&stem, "Surface profiles (Fig. 1c)", &profiles).unwrap();
    let texts = check(&files, &stem);
    assert_texts(
        &texts,
        &["t = 0 s", "t = 0.26 s", "t = 5 s", "r [mm]", "h [mm]"],
    );
    assert!(coloured_pixels(&files.png) > 2000);

    let stem = work.path().join("fig1c_empty");
    let files = height_profiles(&stem, "none", &[]).unwrap();
    assert_texts(&check(&files, &stem), &["no data"]);
    let stem = work.path().join("fig1c_dropouts");
    let all_nan = [PointSet::new("t = 1 s", vec![(0.0, f64::NAN); 10])];
    let files = height_profiles(&stem, "all dropouts", &all_nan).unwrap();
    assert_texts(&check(&files, &stem), &["no data", "t = 1 s"]);
}

#[test]
fn mean_height_profiles_with_their_spread() {
    let work = ScratchDir::new("plots_height_bands");
    let (mut profiles, mut spread) = (Vec::new(), Vec::new());
    for (k, t) in [0.1, 1.0].iter().enumerate() {
        let h0 = 0.012 - 0.003 * k as f64;
        let pts: Vec<(f64, f64)> = (0..800)
            .map(|p| {
                let r = p as f64 * 50e-6;
                (r, if p == 400 { f64::NAN } else { h0 - 0.2 * r })
            })
            .collect();
        // A spread everywhere but the first tenth (one seed there, say).
        spread.push(
            (0..800)
                .map(|p| if p < 80 { f64::NAN } else { 3e-4 })
                .collect(),
        );
        profiles.push(PointSet::new(format!("t = {t} s"), pts));
    }
    let stem = work.path().join("fig2a");
    let files = height_profile_bands(&stem, "Mean profiles (Fig. 2a)", &profiles, &spread).unwrap();
    assert_texts(&check(&files, &stem), &["t = 0.1 s", "t = 1 s", "h [mm]"]);
    // The bands are drawn: many more tinted pixels than the lines alone have.
    let tinted = |png: &Path| {
        let img = image::open(png).unwrap().to_rgb8();
        img.pixels()
            .filter(|p| {
                let [r, g, b] = p.0;
                r.max(g).max(b) - r.min(g).min(b) > 15
            })
            .count()
    };
    let stem = work.path().join("fig2a_lines");
    let lines = height_profiles(&stem, "lines", &profiles).unwrap();
    let (with, without) = (tinted(&files.png), tinted(&lines.png));
    assert!(
        with > 3 * without,
        "bands {with} against lines {without} tinted pixels"
    );
    let e = height_profile_bands(&stem, "short", &profiles, &spread[..1]).unwrap_err();
    assert!(format!("{e:#}").contains("spread"), "{e:#}");
}

#[test]
fn collapsed_velocity_profiles_with_the_exponential() {
    let work = ScratchDir::new("plots_collapse");
    let sets: Vec<PointSet> = [10, 20, 30]
        .iter()
        .map(|r| {
            let points = (0..30)
                .map(|i| {
                    let x = i as f64 * 0.1;
                    (x, (-x).exp() * (1.0 + 0.02 * f64::from(*r % 7) - 0.04))
                })
                .chain([(f64::NAN, 1.0)])
                .collect();
            PointSet::new(format!("r = {r} mm"), points)
        })
        .collect();
    let stem = work.path().join("fig4e");
    let files = collapsed_velocity_profiles(&stem, "Velocity profiles (Fig. 4e)", &sets).unwrap();
    assert_texts(
        &check(&files, &stem),
        &["r = 10 mm", "r = 30 mm", "exp(−z′/hₛ)", "z′/hₛ", "vₜ/vₜ₀"],
    );
    let stem = work.path().join("fig4e_empty");
    let files = collapsed_velocity_profiles(&stem, "none", &[]).unwrap();
    assert_texts(&check(&files, &stem), &["no data", "exp(−z′/hₛ)"]);
}

#[test]
fn shear_band_thickness_with_the_linear_law() {
    let work = ScratchDir::new("plots_shear");
    let sets: Vec<PointSet> = [10, 20, 30]
        .iter()
        .enumerate()
        .map(|(k, r)| {
            let points = (0..20)
                .map(|i| {
                    let s = 0.05 + 0.01 * i as f64 + 0.003 * k as f64;
                    (s, 2.41 * s * (1.0 + 0.03 * ((i + k) % 3) as f64))
                })
                .collect();
            PointSet::new(format!("r = {r} mm"), points)
        })
        .collect();
    let stem = work.path().join("fig4h");
    let files = shear_band_thickness(
        &stem,
        "Shear band (Fig. 4h)",
        &sets,
        Some((2.2, 0.05)),
        None,
    )
    .unwrap();
    let texts = check(&files, &stem);
    assert_texts(
        &texts,
        &["r = 20 mm", "a|∇h|, a = 2.20 ± 0.05", "|∇h|", "hₛ/h"],
    );
    assert!(!texts.iter().any(|t| t.starts_with("paper")), "{texts:?}");
    let stem = work.path().join("fig4h_paper");
    let files = shear_band_thickness(&stem, "with the paper's a", &sets, None, Some(2.41)).unwrap();
    assert_texts(&check(&files, &stem), &["r = 10 mm", "paper: a = 2.41"]);
    for (name, sets, fit, paper) in [
        ("fig4h_empty", &[][..], None, None),
        ("fig4h_fit_only", &[][..], Some((2.41, f64::NAN)), None),
        ("fig4h_paper_only", &[][..], None, Some(2.41)),
        ("fig4h_flat", &sets[..1], Some((0.0, 0.0)), Some(f64::NAN)),
    ] {
        let stem = work.path().join(name);
        let files = shear_band_thickness(&stem, name, sets, fit, paper)
            .unwrap_or_else(|e| panic!("{name}: {e:#}"));
        check(&files, &stem);
    }
}

#[test]
fn an_unwritable_stem_is_an_error_naming_it() {
    let work = ScratchDir::new("plots_unwritable");
    let blocker = work.path().join("file");
    std::fs::write(&blocker, "not a directory").unwrap();
    let stem = blocker.join("fig");
    let e = height_profiles(&stem, "x", &[]).unwrap_err();
    assert!(format!("{e:#}").contains("file"), "{e:#}");
}
