//! heapflow's parameter services judged by a real ROS 2 Jazzy client: rclpy on
//! rmw_fastrtps_cpp (tests/peers/rclpy_params.py), plus the bare request framing of the
//! Cyclone peer. The rclpy environment is the one of tests/peers/ros2_real
//! ([`crate::common::ros2::ros2_env`]: built once in the target dir, or named by
//! `HEAPFLOW_ROS2_ENV`). Without its toolchain the tests fail and say what to install;
//! they are never skipped. Every DDS program runs in a loopback-only namespace (tests/common/netns.rs).

use crate::common::netns::netns_script_with_env;
use crate::common::ros2::ros2_env;
use crate::common::{ScratchDir, describe};
use serde_json::Value;
use std::path::Path;
use std::process::Output;
use std::time::Duration;

/// Runs `script` in a namespace with rclpy's environment sourced; `rclpy ARGS` runs
/// rclpy_params.py, `peer ARGS` the Cyclone peer, `stop PID NAME` ends a node with
/// SIGINT and prints `NAME=<status>`.
fn run(dir: &Path, script: &str) -> Output {
    let env = ros2_env().display().to_string();
    let helpers = r#"
rclpy() { python "$REPO/tests/peers/rclpy_params.py" "$@"; }
peer() { "$PEER_PY" "$REPO/tests/peers/ros2_peer.py" "$@"; }
stop() { kill -INT "$1" 2>/dev/null; wait "$1"; echo "$2=$?"; }
wait_line() {
    for _ in $(seq 1200); do grep -q -- "$2" "$1" 2>/dev/null && return 0; sleep 0.05; done
    echo "waited 60 s for '$2' in $1" >&2; return 1
}
"#;
    netns_script_with_env(
        &format!("source \"$ROS2_ENV\"\n{helpers}\n{script}"),
        Duration::from_secs(400),
        &[
            ("DIR", dir.to_str().expect("a UTF-8 scratch path")),
            ("ROS2_ENV", &env),
        ],
    )
}

fn rc(out: &Output, name: &str) -> i32 {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .find_map(|l| l.strip_prefix(&format!("{name}=")))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("the script printed no {name}=<status>\n{}", describe(out)))
}

fn json(dir: &Path, name: &str, out: &Output) -> Value {
    let p = dir.join(name);
    let text = std::fs::read_to_string(&p)
        .unwrap_or_else(|e| panic!("{}: {e}\n{}", p.display(), describe(out)));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}: {text}", p.display()))
}

/// Script lines that start sim-node (until stopped) and wait until it runs.
const SIM: &str = r#"
"$HEAPFLOW" sim-node "$REPO/launch_configs/default.yaml" --duration 3600 --realtime \
    > "$DIR/sim.log" 2>&1 & S=$!
wait_line "$DIR/sim.log" "vibrating for"
"#;

/// describe_parameters and get_parameter_types, asked by rclpy (rmw_fastrtps framing)
/// and by the Cyclone peer's bare framing, give the scene table's description, unit,
/// default and range, and read_only for keys fixed at start.
#[test]
fn scene_parameters_are_described_to_rclpy_and_cyclone() {
    let dir = ScratchDir::new("params_real_describe");
    let names = "seed vibration.amplitude_mm contact.restitution profiler.pixels no.such_key";
    let out = run(
        dir.path(),
        &format!(
            r#"{SIM}
rclpy describe heapflow_sim {names} --summary "$DIR/rclpy.json" > /dev/null; echo rclpy=$?
peer param-describe heapflow_sim {names} --framing basic --summary "$DIR/basic.json" \
    > /dev/null; echo basic=$?
peer param-types heapflow_sim {names} --framing basic --summary "$DIR/types.json" \
    > /dev/null; echo types=$?
stop $S sim
"#
        ),
    );
    for n in ["rclpy", "basic", "types", "sim"] {
        assert_eq!(rc(&out, n), 0, "{n}\n{}", describe(&out));
    }
    let r = json(dir.path(), "rclpy.json", &out);
    let b = json(dir.path(), "basic.json", &out);
    assert_eq!(
        r["types"],
        serde_json::json!(["integer", "double", "double", "integer", "not_set"]),
        "{r}"
    );
    let t = json(dir.path(), "types.json", &out);
    assert_eq!(t["types"], r["types"], "{t}");
    for (who, d) in [("rclpy", &r), ("cyclone basic", &b)] {
        let ds = d["descriptors"]
            .as_array()
            .unwrap_or_else(|| panic!("{who}: {d}"));
        assert_eq!(ds.len(), 5, "{who}: {d}");
        let seed = &ds[0];
        assert_eq!(
            seed["read_only"], true,
            "{who}: seed is fixed at start: {d}"
        );
        assert!(
            seed["description"]
                .as_str()
                .unwrap()
                .starts_with("seed of the random pile"),
            "{who}: {d}"
        );
        let amp = &ds[1];
        assert_eq!(amp["read_only"], false, "{who}: {d}");
        let desc = amp["description"].as_str().unwrap();
        assert!(
            desc.contains("[mm]") && desc.contains("default 0.04"),
            "{who}: {d}"
        );
        let range = |v: &Value, k: &str| -> Vec<f64> {
            v[k].as_array()
                .unwrap()
                .iter()
                .flat_map(|r| r.as_array().unwrap().iter())
                .take(2)
                .map(|x| x.as_f64().unwrap())
                .collect()
        };
        assert_eq!(
            range(amp, "floating_point_range"),
            [0.0, 10.0],
            "{who}: {d}"
        );
        assert_eq!(
            range(&ds[2], "floating_point_range"),
            [0.01, 1.0],
            "{who}: {d}"
        );
        assert_eq!(range(&ds[3], "integer_range"), [1.0, 1e5], "{who}: {d}");
        assert_eq!(ds[3]["read_only"], true, "{who}: {d}");
        assert_eq!(ds[4]["description"], "no such parameter", "{who}: {d}");
    }
}

/// 100 first calls from 100 fresh rclpy clients (each its own DDS participant, as a
/// `ros2 param get` process is), each sent as soon as rclpy's wait_for_service returns:
/// all answered, at most one near the 3 s resend (the latency figures are printed).
/// Before RustDDS's preemptive ACKNACK was one Fast DDS takes as such, a request that
/// reached heapflow before it knew the client's writer came again only on Fast DDS's
/// 3 s heartbeat: 9 of 30 calls in issue 15's measurement, which this test catches.
/// A residual 3 s call of unknown cause remains (once in 5100 calls under load on
/// 2026-12-25, docs/reliability.md); one is tolerated so that it does not make the
/// suite flaky.
#[test]
fn first_calls_from_fresh_rclpy_clients_are_prompt() {
    let dir = ScratchDir::new("params_real_first_calls");
    let out = run(
        dir.path(),
        &format!(
            r#"{SIM}
rclpy first-calls heapflow_sim --count 100 --summary "$DIR/calls.json" > /dev/null
echo calls=$?
stop $S sim
"#
        ),
    );
    let s = json(dir.path(), "calls.json", &out);
    assert_eq!(rc(&out, "calls"), 0, "{s}\n{}", describe(&out));
    assert_eq!(s["answered"], 100, "{s}");
    let max = s["max_ms"].as_f64().unwrap();
    // The figures (the target: median < 20 ms, max < 300 ms on an idle machine) are
    // printed and recorded in docs/ros.md, not asserted: on a loaded 2-core machine
    // scheduling alone delays a call by up to ~0.9 s. What is asserted is the defect's
    // signature: a request dropped before the match comes back only with Fast DDS's
    // next heartbeat, 3 s later (more than once in 100 calls: see above).
    eprintln!(
        "first calls: {} answered, median {} ms, p90 {} ms, max {max} ms",
        s["answered"], s["median_ms"], s["p90_ms"]
    );
    let slow = s["latencies_ms"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|x| x.as_f64().unwrap() >= 2000.0)
        .count();
    assert!(
        slow <= 1,
        "{slow} first calls took 2 s or more (the 3 s resend): {s}"
    );
    assert_eq!(rc(&out, "sim"), 0, "{}", describe(&out));
}

/// heapflow_analysis's settings are parameters with descriptors; a live one set from
/// rclpy (mu) is used by the next /ndt_fit, and one fixed at start (geometry) is
/// refused with the reason.
#[test]
fn analysis_parameters_are_set_from_rclpy() {
    let dir = ScratchDir::new("params_real_analysis");
    let out = run(
        dir.path(),
        r#"
"$HEAPFLOW" launch "$REPO/launch_configs/default.yaml" --duration 3600 --realtime \
    --bag-dir "$DIR/bag" > "$DIR/launch.log" 2>&1 & L=$!
wait_line "$DIR/launch.log" "vibrating for"
rclpy describe heapflow_analysis mu geometry positions_mm fit_interval_s \
    --summary "$DIR/describe.json" > /dev/null; echo describe=$?
rclpy set heapflow_analysis geometry axisymmetric --summary "$DIR/geometry.json" > /dev/null
echo geometry=$?
rclpy set heapflow_analysis mu 0.3 --summary "$DIR/mu.json" > /dev/null; echo mu=$?
rclpy wait-fit heapflow_analysis --mu 0.3 --timeout 60 --summary "$DIR/fit.json" \
    > /dev/null; echo fit=$?
rclpy get heapflow_analysis mu geometry --summary "$DIR/get.json" > /dev/null; echo get=$?
stop $L launch
"#,
    );
    for n in ["describe", "geometry", "mu", "fit", "get"] {
        assert_eq!(rc(&out, n), 0, "{n}\n{}", describe(&out));
    }
    let d = json(dir.path(), "describe.json", &out);
    assert_eq!(
        d["types"],
        serde_json::json!(["double", "string", "double_array", "double"]),
        "{d}"
    );
    let ds = d["descriptors"].as_array().expect("descriptors");
    assert_eq!(ds[0]["read_only"], false, "mu is live: {d}");
    assert_eq!(ds[1]["read_only"], true, "geometry is fixed: {d}");
    assert_eq!(ds[2]["read_only"], true, "positions are fixed: {d}");
    assert!(
        ds[2]["description"].as_str().unwrap().contains("[mm]"),
        "{d}"
    );
    let g = json(dir.path(), "geometry.json", &out);
    assert_eq!(g["successful"], false, "{g}");
    assert!(
        g["reason"]
            .as_str()
            .unwrap()
            .contains("fixed while the node runs"),
        "{g}"
    );
    let m = json(dir.path(), "mu.json", &out);
    assert_eq!(m["successful"], true, "{m}");
    let f = json(dir.path(), "fit.json", &out);
    assert_eq!(f["found"], true, "{f}");
    let v = json(dir.path(), "get.json", &out);
    assert_eq!(v["values"][0]["value"], 0.3, "{v}");
    assert_eq!(v["values"][1]["value"], "planar", "{v}");
}
