//! Scene files: the shipped launch configs load, every kind of mistake in a scene
//! file is refused with a message naming the key, parameters set at run time get the
//! same validation, scenes round-trip through YAML, and docs/scene.md is in sync
//! with the parameter table.

use std::path::Path;

use crate::common;
use heapflow::scene::{
    DOC_BEGIN, DOC_END, Model, ParamValue, Scene, SceneError, descriptor, descriptors,
    markdown_table,
};

fn parse(body: &str) -> Result<Scene, SceneError> {
    Scene::from_yaml_str(&common::scene_yaml(body), "test.yaml")
}

/// Parses `body`, expecting an error about `key`; returns the displayed message.
fn error_for(body: &str, key: &str) -> String {
    let e = parse(body).expect_err("the scene should be refused");
    assert_eq!(e.key.as_deref(), Some(key), "wrong key in: {e}");
    assert_eq!(e.origin, "test.yaml");
    let shown = e.to_string();
    assert!(
        shown.starts_with(&format!("test.yaml: scene key `{key}`: ")),
        "{shown}"
    );
    shown
}

#[test]
fn every_launch_config_parses() {
    let mut n = 0;
    for entry in std::fs::read_dir(common::repo_root().join("launch_configs")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "yaml") {
            let s = Scene::from_file(&path).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(s.node_name, "heapflow_sim");
            n += 1;
        }
    }
    assert!(n >= 4, "expected the four shipped configs, found {n}");
}

#[test]
fn launch_configs_say_what_they_promise() {
    let load = |name: &str| Scene::from_file(&common::launch_config(name)).unwrap();

    // The LAMMPS comparison scenes take the decks' step: t_col / 50 of two largest
    // grains, 4.454e-4 sqrt(d/g) (../shared/peers/lammps/common_params.lmp).
    for name in ["bench_2d.yaml", "bench_3d.yaml"] {
        let ts = heapflow::tier::time_step::time_step(&load(name)).unwrap();
        assert!(
            (ts.dt / (ts.t_col_largest / 50.0) - 1.0).abs() < 1e-3,
            "{name}: dt {} vs t_col(largest)/50 {}",
            ts.dt,
            ts.t_col_largest / 50.0
        );
        assert!(
            (ts.dt / 4.45408e-4 - 1.0).abs() < 1e-3,
            "{name}: dt {}",
            ts.dt
        );
    }

    let d = load("default.yaml");
    assert_eq!(d.dimension, 2);
    assert_eq!(d.base.radius_mm, 10.0);
    assert_eq!(d.duration_s, 2.0);
    assert_eq!(d.pile.fill_slope, 0.6);
    let mut paper = Scene::default();
    paper.base.radius_mm = 10.0;
    paper.duration_s = 2.0;
    paper.pile.packing_fraction = Some(0.75);
    assert_eq!(
        d, paper,
        "default.yaml should differ from the paper only in R and duration"
    );

    let p2 = load("paper_2d.yaml");
    assert_eq!(
        (p2.dimension, p2.base.radius_mm, p2.packing_fraction()),
        (2, 40.0, 0.75)
    );
    assert_eq!(
        (
            p2.vibration.amplitude_mm,
            p2.vibration.frequency_hz,
            p2.contact.restitution
        ),
        (0.04, 200.0, 0.8)
    );
    assert_eq!(p2.duration_s, 5.0);

    let p3 = load("paper_3d.yaml");
    assert_eq!(
        (
            p3.dimension,
            p3.base.radius_mm,
            p3.packing_fraction(),
            p3.pile.fill_slope
        ),
        (3, 40.0, 0.55, 0.6)
    );

    let c = load("collision.yaml");
    let g = c.grains.as_ref().expect("explicit grains");
    assert_eq!(g.len(), 2);
    assert!(!c.base.enabled, "explicit grains default to no base");
    assert_eq!((c.duration_s, c.vibration.ramp_s), (0.05, 0.0));
    assert_eq!(c.integrator.dt_over_tcol, 0.01);
    assert_eq!((g[0].vx_mm_s, g[1].vx_mm_s), (10.0, -10.0));
    assert_eq!((g[0].z_mm, g[1].z_mm), (10.0, 10.0));
}

#[test]
fn the_contract_example_parses() {
    let text = "\
heapflow_sim:
  ros__parameters:
    dimension: 2                 # 2 or 3
    seed: 1
    duration_s: 5.0              # simulated time after the ramp
    grain: {diameter_mm: 0.5, size_ratio: 0.7071, density_g_cm3: 3.9}
    contact: {k_n: 1.0e4, kt_over_kn: 0.2857, friction: 0.8, restitution: 0.8}  # k_n in m g / d
    integrator: {dt_over_tcol: 0.05}
    base: {enabled: true, radius_mm: 40.0}
    pile: {fill_slope: 0.6, packing_fraction: 0.75}
    vibration: {amplitude_mm: 0.04, frequency_hz: 200.0, ramp_s: 0.25}
    profiler: {pixels: 800, pitch_um: 50.0, rate_hz: 50.0, noise_um: 0.0}
    grains_topic_rate_hz: 0.0    # /grains output, 0 = off
";
    let s = Scene::from_yaml_str(text, "example").unwrap();
    let mut want = Scene::default();
    want.pile.packing_fraction = Some(0.75);
    assert_eq!(s, want);
}

#[test]
fn malformed_yaml_reports_line_and_column() {
    let text = "heapflow_sim:\n  ros__parameters:\n    dimension: 2\n   seed: [1\n";
    let e = Scene::from_yaml_str(text, "bad.yaml").unwrap_err();
    assert_eq!(e.key, None);
    let shown = e.to_string();
    assert!(
        shown.starts_with("bad.yaml: YAML syntax error at line 4"),
        "{shown}"
    );
    assert!(shown.contains("column"), "{shown}");

    let e = Scene::from_yaml_str("heapflow_sim: {ros__parameters: {seed: 1, seed: 2}}", "dup")
        .unwrap_err();
    assert!(e.to_string().contains("line 1"), "{e}");
}

#[test]
fn unknown_keys_are_named_with_a_suggestion() {
    let shown = error_for(
        "    contact: {k_n: 1.0e4, friciton: 0.8}\n",
        "contact.friciton",
    );
    assert!(
        shown.contains("did you mean `contact.friction`?"),
        "{shown}"
    );

    // A key in the wrong section still finds its home.
    let shown = error_for("    friction: 0.8\n", "friction");
    assert!(
        shown.contains("did you mean `contact.friction`?"),
        "{shown}"
    );

    let shown = error_for("    contcat: {k_n: 1.0e4}\n", "contcat.k_n");
    assert!(shown.contains("did you mean `contact.k_n`?"), "{shown}");

    // Nothing close: the section's keys are listed instead.
    let shown = error_for("    contact: {zzzzzzzzzzzz: 1}\n", "contact.zzzzzzzzzzzz");
    assert!(
        shown.contains("k_n, kt_over_kn, friction, restitution"),
        "{shown}"
    );

    let shown = error_for(
        "    grains: [{x_mm: 0, z_mm: 1, diameter_mm: 0.5, vq_mm_s: 1}]\n",
        "grains[0].vq_mm_s",
    );
    assert!(
        shown.contains("did you mean `grains[0].vx_mm_s`?"),
        "{shown}"
    );
}

#[test]
fn wrong_types_are_refused() {
    let shown = error_for("    contact: {k_n: \"1e4\"}\n", "contact.k_n");
    assert!(shown.contains("expected a double"), "{shown}");
    assert!(shown.contains("string \"1e4\""), "{shown}");

    // Integers are fine for doubles, not the reverse.
    assert_eq!(parse("    duration_s: 3\n").unwrap().duration_s, 3.0);
    let shown = error_for("    dimension: 2.0\n", "dimension");
    assert!(shown.contains("expected an integer"), "{shown}");
    let shown = error_for("    profiler: {pixels: 800.5}\n", "profiler.pixels");
    assert!(shown.contains("double 800.5"), "{shown}");

    let shown = error_for("    base: {enabled: yes}\n", "base.enabled");
    assert!(shown.contains("expected a bool"), "{shown}");
    let shown = error_for("    seed: [1, 2]\n", "seed");
    assert!(shown.contains("got a list"), "{shown}");
    let shown = error_for("    duration_s:\n", "duration_s");
    assert!(shown.contains("null"), "{shown}");
    let shown = error_for("    contact: 3\n", "contact");
    assert!(shown.contains("is a section"), "{shown}");
    let shown = error_for("    contact: {k_n: {a: 1}}\n", "contact.k_n");
    assert!(shown.contains("got a map"), "{shown}");
}

#[test]
fn out_of_range_values_name_the_range_and_the_value() {
    let shown = error_for("    contact: {k_n: -1}\n", "contact.k_n");
    assert_eq!(
        shown,
        "test.yaml: scene key `contact.k_n`: must be in [100, 1e8], got -1"
    );
    let shown = error_for("    contact: {restitution: 1.5}\n", "contact.restitution");
    assert!(shown.ends_with("must be in [0.01, 1], got 1.5"), "{shown}");
    let shown = error_for("    dimension: 4\n", "dimension");
    assert!(shown.ends_with("must be in [2, 3], got 4"), "{shown}");
    let shown = error_for("    profiler: {pixels: 0}\n", "profiler.pixels");
    assert!(shown.ends_with("must be in [1, 100000], got 0"), "{shown}");
    let shown = error_for("    seed: -1\n", "seed");
    assert!(shown.ends_with("must be in [0, inf), got -1"), "{shown}");
    let shown = error_for(
        "    integrator: {dt_over_tcol: 0}\n",
        "integrator.dt_over_tcol",
    );
    assert!(shown.ends_with("must be in (0, 0.5], got 0"), "{shown}");
    // Open upper bound.
    let shown = error_for(
        "    pile: {packing_fraction: 0.9}\n",
        "pile.packing_fraction",
    );
    assert!(shown.ends_with("must be in (0, 0.9), got 0.9"), "{shown}");
}

#[test]
fn nan_and_infinity_are_refused() {
    for text in [".nan", ".inf", "-.inf", "nan", "inf"] {
        let shown = error_for(
            &format!("    vibration: {{amplitude_mm: {text}}}\n"),
            "vibration.amplitude_mm",
        );
        assert!(shown.contains("must be a finite number"), "{shown}");
    }
    let shown = error_for(
        "    grains: [{x_mm: .nan, z_mm: 1, diameter_mm: 0.5}]\n",
        "grains[0].x_mm",
    );
    assert!(shown.contains("finite"), "{shown}");
}

#[test]
fn grains_out_of_the_2d_plane_are_refused() {
    let list = "    grains:\n      - {x_mm: 0, z_mm: 1.0, diameter_mm: 0.5}\n      - {x_mm: 1, z_mm: 1.0, vy_mm_s: 5, diameter_mm: 0.5}\n";
    let shown = error_for(list, "grains[1].vy_mm_s");
    assert!(shown.contains("must be 0 in 2D"), "{shown}");
    error_for(
        "    grains: [{x_mm: 0, y_mm: 0.1, z_mm: 1, diameter_mm: 0.5}]\n",
        "grains[0].y_mm",
    );
    error_for(
        "    grains: [{x_mm: 0, z_mm: 1, wz_rad_s: 1, diameter_mm: 0.5}]\n",
        "grains[0].wz_rad_s",
    );
    // The 2D spin is about y.
    let s = parse("    grains: [{x_mm: 0, z_mm: 1, wy_rad_s: 3, diameter_mm: 0.5}]\n").unwrap();
    assert_eq!(s.grains.unwrap()[0].wy_rad_s, 3.0);
    // 3D takes any direction, whatever the key order.
    let s = parse(&format!("{list}    dimension: 3\n")).unwrap();
    assert_eq!(s.grains.unwrap()[1].vy_mm_s, 5.0);
}

#[test]
fn grain_entries_are_checked() {
    error_for(
        "    grains: [{x_mm: 0, z_mm: 1}]\n",
        "grains[0].diameter_mm",
    );
    let shown = error_for(
        "    grains: [{x_mm: 0, z_mm: 1, diameter_mm: 5.5}]\n",
        "grains[0].diameter_mm",
    );
    assert!(shown.contains("(0, 5]"), "{shown}");
    error_for(
        "    grains: [{x_mm: 0, z_mm: 1, diameter_mm: 0}]\n",
        "grains[0].diameter_mm",
    );
    error_for("    grains: []\n", "grains");
    error_for("    grains: {x_mm: 0}\n", "grains");
    error_for(
        "    grains: [{x_mm: 0, z_mm: 1, diameter_mm: 0.5, fixed: 1}]\n",
        "grains[0].fixed",
    );
    // A base can be asked for explicitly.
    let s = parse(
        "    base: {enabled: true, radius_mm: 5}\n    grains: [{x_mm: 0, z_mm: 1, diameter_mm: 0.5, fixed: true}]\n",
    )
    .unwrap();
    assert!(s.base.enabled);
    assert!(s.grains.unwrap()[0].fixed);
}

#[test]
fn cross_checks() {
    let shown = error_for(
        "    profiler: {z_min_mm: 10, z_max_mm: 5}\n",
        "profiler.z_min_mm",
    );
    assert!(shown.contains("below profiler.z_max_mm (5)"), "{shown}");
    let shown = error_for(
        "    base: {radius_mm: 10}\n    pile: {fill_radius_mm: 20}\n",
        "pile.fill_radius_mm",
    );
    assert!(shown.contains("base.radius_mm (10)"), "{shown}");
    // Without a base the fill may be wider.
    parse("    base: {enabled: false, radius_mm: 10}\n    pile: {fill_radius_mm: 20}\n").unwrap();
    error_for(
        "    pile: {min_settle_s: 6, max_settle_s: 5}\n",
        "pile.min_settle_s",
    );
}

#[test]
fn the_node_section_is_required() {
    let e = Scene::from_yaml_str("heapflow_sim:\n  dimension: 2\n", "t").unwrap_err();
    assert_eq!(e.key.as_deref(), Some("ros__parameters"), "{e}");
    assert!(e.to_string().contains("found `dimension`"), "{e}");
    let text = "heapflow_sim:\n  ros__parameters: {}\n  dimension: 2\n";
    let e = Scene::from_yaml_str(text, "t").unwrap_err();
    assert_eq!(e.key.as_deref(), Some("heapflow_sim.dimension"), "{e}");

    let e = Scene::from_yaml_str("heapflow_sim: {}\n", "t").unwrap_err();
    assert_eq!(e.key.as_deref(), Some("ros__parameters"), "{e}");
    assert!(e.to_string().contains("no `ros__parameters`"), "{e}");

    let e = Scene::from_yaml_str("heapflow_sim: 3\n", "t").unwrap_err();
    assert_eq!(e.key.as_deref(), Some("ros__parameters"), "{e}");

    // Scene keys written without the node wrapper.
    let e = Scene::from_yaml_str("dimension: 2\nseed: 1\n", "t").unwrap_err();
    assert_eq!(e.key.as_deref(), Some("dimension"), "{e}");
    assert!(e.to_string().contains("outside the node section"), "{e}");
    let e = Scene::from_yaml_str("dimension: 2\n", "t").unwrap_err();
    assert_eq!(e.key.as_deref(), Some("dimension"), "{e}");

    let e = Scene::from_yaml_str("", "t").unwrap_err();
    assert!(e.to_string().contains("empty"), "{e}");

    // `ros__parameters:` with nothing under it is the default scene.
    let s = Scene::from_yaml_str("heapflow_sim:\n  ros__parameters:\n", "t").unwrap();
    assert_eq!(s, Scene::default());
}

#[test]
fn several_node_sections() {
    let text = "\
heapflow_analysis:
  ros__parameters: {window_mm: 10.0}
/heapflow_sim:
  ros__parameters: {seed: 7}
";
    let s = Scene::from_yaml_str(text, "launch.yaml").unwrap();
    assert_eq!(s.seed, 7);
    assert_eq!(s.node_name, "/heapflow_sim");
    // The round trip keeps the node's key.
    assert_eq!(Scene::from_yaml_str(&s.to_yaml(), "again").unwrap(), s);

    let text = "\
heapflow_sim:
  ros__parameters: {seed: 7}
sim_b:
  ros__parameters: {seed: 8}
";
    let s = Scene::from_yaml_section(text, "launch.yaml", "sim_b").unwrap();
    assert_eq!((s.seed, s.node_name.as_str()), (8, "sim_b"));
    let e = Scene::from_yaml_section(text, "launch.yaml", "sim_c").unwrap_err();
    assert!(e.to_string().contains("no section for node `sim_c`"), "{e}");

    // Only other nodes' sections are ignored.
    let text = "heapflow_sim:\n  ros__parameters: {seed: 7}\nseed: 3\n";
    let e = Scene::from_yaml_str(text, "t").unwrap_err();
    assert_eq!(e.key.as_deref(), Some("seed"), "{e}");
    // Several nodes, none of them ours.
    let text = "a:\n  ros__parameters: {}\nb:\n  ros__parameters: {}\n";
    let e = Scene::from_yaml_str(text, "t").unwrap_err();
    assert!(
        e.to_string().contains("no section for node `heapflow_sim`"),
        "{e}"
    );
}

#[test]
fn dotted_and_nested_keys_are_the_same_parameter() {
    let s = parse("    contact.k_n: 2.0e4\n    vibration: {amplitude_mm: 0.05}\n").unwrap();
    assert_eq!((s.contact.k_n, s.vibration.amplitude_mm), (2e4, 0.05));
    let shown = error_for(
        "    contact.k_n: 2.0e4\n    contact: {k_n: 3.0e4}\n",
        "contact.k_n",
    );
    assert!(shown.contains("given twice"), "{shown}");
}

#[test]
fn set_param_validates_like_the_file() {
    let mut s = Scene::default();
    s.set_param("duration_s", ParamValue::Integer(3)).unwrap();
    assert_eq!(s.duration_s, 3.0);
    s.set_param("seed", ParamValue::Integer(42)).unwrap();
    assert_eq!(s.seed, 42);
    s.set_param_str("contact.k_n", "1e5").unwrap();
    assert_eq!(s.contact.k_n, 1e5);

    let before = s.clone();
    let e = s
        .set_param("contact.k_n", ParamValue::Double(-5.0))
        .unwrap_err();
    assert_eq!(
        e.to_string(),
        "set_param: scene key `contact.k_n`: must be in [100, 1e8], got -5"
    );
    let e = s
        .set_param("dimension", ParamValue::Double(3.0))
        .unwrap_err();
    assert!(e.message.contains("expected an integer"), "{e}");
    let e = s
        .set_param("vibration.amplitude_mm", ParamValue::Double(f64::NAN))
        .unwrap_err();
    assert!(e.message.contains("finite"), "{e}");
    let e = s
        .set_param("contact.friciton", ParamValue::Double(0.5))
        .unwrap_err();
    assert!(
        e.message.contains("did you mean `contact.friction`?"),
        "{e}"
    );
    // Cross-checks too.
    let e = s
        .set_param("profiler.z_max_mm", ParamValue::Double(-10.0))
        .unwrap_err();
    assert_eq!(e.key.as_deref(), Some("profiler.z_min_mm"), "{e}");
    let e = s.set_param_str("seed", "many").unwrap_err();
    assert!(e.message.contains("expected an integer"), "{e}");
    assert_eq!(s, before, "a refused set leaves the scene unchanged");

    // Live sets refuse what is fixed at start, and say why.
    s.set_param_live("vibration.amplitude_mm", ParamValue::Double(0.06))
        .unwrap();
    s.set_param_live("profiler.dropout_prob", ParamValue::Double(0.1))
        .unwrap();
    s.set_param_live("grains_topic_rate_hz", ParamValue::Double(5.0))
        .unwrap();
    let e = s
        .set_param_live("contact.k_n", ParamValue::Double(2e4))
        .unwrap_err();
    assert_eq!(e.key.as_deref(), Some("contact.k_n"));
    assert!(e.message.contains("fixed at start"), "{e}");
    assert_eq!(s.contact.k_n, 1e5);
}

#[test]
fn the_live_keys_are_exactly_the_agreed_ones() {
    let live: Vec<&str> = descriptors()
        .iter()
        .filter(|d| d.live)
        .map(|d| d.name)
        .collect();
    assert_eq!(
        live,
        [
            "vibration.amplitude_mm",
            "vibration.frequency_hz",
            "profiler.noise_um",
            "profiler.dropout_prob",
            "grains_topic_rate_hz",
            "vibration_rate_hz",
            "clock_rate_hz",
        ]
    );
}

#[test]
fn params_lists_every_key_with_effective_values() {
    let mut s = Scene::default();
    let params = s.params();
    assert_eq!(params.len(), descriptors().len());
    for ((name, v), d) in params.iter().zip(descriptors()) {
        assert_eq!(name, d.name);
        assert_eq!(v.kind(), d.kind, "{name}");
    }
    assert_eq!(
        s.param("pile.fill_radius_mm"),
        Some(ParamValue::Double(40.0))
    );
    s.set_param("dimension", ParamValue::Integer(3)).unwrap();
    assert_eq!(
        s.param("pile.packing_fraction"),
        Some(ParamValue::Double(0.55))
    );
    assert_eq!(descriptor("contact.k_n").unwrap().unit, "m g/d");
}

#[test]
fn to_yaml_round_trips() {
    let mut s = Scene::default();
    s.set_param("contact.k_n", ParamValue::Double(12345.678))
        .unwrap();
    s.set_param("grain.size_ratio", ParamValue::Double(1.0 / 2f64.sqrt()))
        .unwrap();
    s.set_param("pile.settle_ke", ParamValue::Double(3e-7))
        .unwrap();
    s.set_param("seed", ParamValue::Integer(i64::MAX)).unwrap();
    s.set_param("integrator.allow_large_dt", ParamValue::Bool(true))
        .unwrap();
    let text = s.to_yaml();
    let back = Scene::from_yaml_str(&text, "round trip").unwrap_or_else(|e| panic!("{e}\n{text}"));
    assert_eq!(back, s, "{text}");
    // Derived defaults stay derived.
    assert_eq!(back.pile.fill_radius_mm, None);

    for name in ["default.yaml", "paper_3d.yaml", "collision.yaml"] {
        let s = Scene::from_file(&common::launch_config(name)).unwrap();
        let text = s.to_yaml();
        let back = Scene::from_yaml_str(&text, name).unwrap_or_else(|e| panic!("{e}\n{text}"));
        assert_eq!(back, s, "{text}");
    }
}

#[test]
fn from_file_names_the_path() {
    let e = Scene::from_file(Path::new("/nonexistent/scene.yaml")).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("/nonexistent/scene.yaml: cannot read"),
        "{e}"
    );
}

/// docs/scene.md's generated block must equal `markdown_table()`. Run with
/// `HEAPFLOW_BLESS=1` to rewrite the block from the table.
#[test]
fn docs_are_in_sync_with_the_table() {
    let path = common::repo_root().join("docs/scene.md");
    let doc = std::fs::read_to_string(&path).unwrap();
    let begin = doc
        .find(DOC_BEGIN)
        .expect("docs/scene.md lacks the BEGIN marker");
    let body_start = begin + DOC_BEGIN.len();
    let end = body_start
        + doc[body_start..]
            .find(DOC_END)
            .expect("docs/scene.md lacks the END marker");
    let want = format!("\n{}", markdown_table());
    if doc[body_start..end] == want {
        return;
    }
    if std::env::var_os("HEAPFLOW_BLESS").is_some() {
        let fresh = format!("{}{}{}", &doc[..body_start], want, &doc[end..]);
        std::fs::write(&path, fresh).unwrap();
        return;
    }
    panic!(
        "docs/scene.md is out of date with heapflow::scene::descriptors(); \
         regenerate it with `HEAPFLOW_BLESS=1 cargo test --test cli \
         scene_errors::docs_are_in_sync_with_the_table`"
    );
}

/// `fidelity` expands into the keys of its measured setting, says what it chose and
/// what error to expect, refuses a target no measured setting meets, and refuses a file
/// that contradicts the preset (naming the key), while the scene written back (as into a
/// bag) reads again to the same scene.
#[test]
fn fidelity_expands_says_what_it_chose_and_refuses_what_it_cannot_meet() {
    let s = parse("    fidelity: balanced\n").unwrap();
    assert_eq!(s.integrator.dt_over_tcol, 0.1);
    assert!(s.integrator.allow_large_dt);
    assert_eq!(s.contact.k_n, 1e4);
    let note = s.fidelity_note.clone().unwrap();
    assert!(
        note.contains("balanced") && note.contains("expected error 8.2 %"),
        "{note}"
    );
    let again = Scene::from_yaml_str(&s.to_yaml(), "written.yaml").unwrap();
    assert_eq!(again, s);

    let s = parse("    fidelity: paper\n    integrator: {dt_over_tcol: 0.05}\n").unwrap();
    assert_eq!(s.integrator.dt_over_tcol, 0.05);
    let e = error_for(
        "    fidelity: paper\n    integrator: {dt_over_tcol: 0.02}\n",
        "integrator.dt_over_tcol",
    );
    assert!(
        e.contains("fidelity: paper sets integrator.dt_over_tcol = 0.05"),
        "{e}"
    );

    let e = error_for("    fidelity: \"1%\"\n", "fidelity");
    assert!(e.contains("no measured setting reaches 1.0 %"), "{e}");
    let e = error_for("    fidelity: finest\n", "fidelity");
    assert!(e.contains("target error"), "{e}");
    // A target the table meets picks the cheapest setting within it.
    let s = parse("    fidelity: \"9%\"\n").unwrap();
    assert!(s.fidelity_note.unwrap().contains("chose `balanced`"));
    let s = parse("    fidelity: \"8%\"\n").unwrap();
    assert!(s.fidelity_note.unwrap().contains("chose `paper`"));
    let s = parse("    fidelity: \"70%\"\n").unwrap();
    assert_eq!(s.model, Model::Ndt);
    assert!(s.fidelity_note.unwrap().contains("chose `fast`"));
}

/// The readings of the paper's open details are scene keys; a value outside their list,
/// or a 2D-only key in a 3D scene, is refused by name.
#[test]
fn model_detail_keys_are_checked() {
    let s = parse(
        "    contact: {slip_rule: freeze, coulomb_normal: elastic, attraction: false}\n    \
         grain: {body_2d: sphere}\n",
    )
    .unwrap();
    let v = s.law_variant();
    assert_eq!(v.slip, heapflow::dem::contact::SlipRule::Freeze);
    assert_eq!(v.coulomb, heapflow::dem::contact::CoulombNormal::Elastic);
    assert!(v.no_attraction);
    assert_eq!(s.body::<heapflow::dem::dim::Dim2>().mass_exp, 3);
    let m = error_for("    contact.slip_rule: stick\n", "contact.slip_rule");
    assert!(m.contains("rescale, freeze"), "{m}");
    error_for(
        "    contact.coulomb_normal: dashpot\n",
        "contact.coulomb_normal",
    );
    let m = error_for(
        "    dimension: 3\n    grain.body_2d: sphere\n",
        "grain.body_2d",
    );
    assert!(m.contains("2D scenes only"), "{m}");
}

/// The base grains' size and spacing (issue 14's candidate causes): both default to
/// the paper's 1 d without gaps, and a layout that overlaps or lets the smallest grains
/// through is refused naming `base.spacing_d`.
#[test]
fn base_grain_keys_are_checked() {
    let s = parse("").unwrap();
    assert_eq!((s.base.grain_d, s.base.spacing_d), (1.0, 1.0));
    let s = parse("    base: {grain_diameter_d: 0.75, spacing_d: 1.0}\n").unwrap();
    assert_eq!((s.base.grain_d, s.base.spacing_d), (0.75, 1.0));
    let m = error_for(
        "    base: {grain_diameter_d: 1.0, spacing_d: 0.8}\n",
        "base.spacing_d",
    );
    assert!(m.contains("at least base.grain_diameter_d (1 d)"), "{m}");
    // A 0.75 d gap in 2D passes a 0.7071 d grain.
    let m = error_for("    base.spacing_d: 1.75\n", "base.spacing_d");
    assert!(m.contains("openings of 0.75 d"), "{m}");
    assert!(m.contains("grain.size_ratio = 0.7071 d"), "{m}");
    // The same spacing's 0.5 d gap is fine in 2D; in 3D the lattice's diagonal opens
    // 1.5 * sqrt(2) - 1 = 1.12 d.
    parse("    base.spacing_d: 1.5\n").unwrap();
    let m = error_for(
        "    dimension: 3\n    base.spacing_d: 1.5\n",
        "base.spacing_d",
    );
    assert!(m.contains("openings of 1.1213 d"), "{m}");
    error_for("    base.grain_diameter_d: 0.1\n", "base.grain_diameter_d");
    error_for("    base.spacing_d: 5\n", "base.spacing_d");
}
