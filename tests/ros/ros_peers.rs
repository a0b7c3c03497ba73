//! heapflow's ROS 2 nodes judged by an independent DDS implementation: Eclipse Cyclone
//! DDS (PyPI `cyclonedds`), driven by tests/peers/ros2_peer.py, which declares the
//! types from `msg/` the way rmw_cyclonedds does and subscribes, publishes and calls
//! parameter services as a ROS 2 (Jazzy) machine would.
//!
//! Every test that speaks DDS runs inside its own loopback-only network namespace
//! (tests/common/netns.rs): nothing it sends can leave the machine, and the tests
//! cannot see each other or any other ROS graph. Scenes are the default 2D pile with
//! short durations, so the file runs in well under a minute and a half with
//! `cargo test --release` on 2 cores.

use crate::common;
use crate::common::netns::{netns_script, netns_script_with_env};
use crate::common::{PROFILE_NS, RAMP_MS, ScratchDir, describe};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::Duration;

/// The hard limit of one namespace script; only reached when something hangs.
const SCRIPT_LIMIT: Duration = Duration::from_secs(240);

/// Shell functions every script below starts with: `peer ARGS` runs ros2_peer.py;
/// `wait_file F` waits (up to 60 s) for a peer's ready file; `wait_line F TEXT` waits
/// (up to 60 s) for a line containing TEXT in the log F; `stop PID NAME` ends a node
/// that runs until stopped (SIGINT, as Ctrl-C), waits for it and prints
/// `NAME=<status>`.
///
/// Nothing here races the machine's speed: a node that must be alive for a sequence of
/// calls runs until the script stops it, publishers wait for their readers'
/// acknowledgements, and a reader is matched (`--matched-file`, a node's "subscriber(s)
/// matched" line) before anything it must receive is published. The 60 s and 120 s
/// bounds are for hangs only.
const HELPERS: &str = r#"
peer() { "$PEER_PY" "$REPO/tests/peers/ros2_peer.py" "$@"; }
wait_file() {
    for _ in $(seq 1200); do [ -e "$1" ] && return 0; sleep 0.05; done
    echo "waited 60 s for $1" >&2; return 1
}
wait_line() {
    for _ in $(seq 1200); do grep -q -- "$2" "$1" 2>/dev/null && return 0; sleep 0.05; done
    echo "waited 60 s for '$2' in $1" >&2; return 1
}
stop() {
    kill -INT "$1" 2>/dev/null; wait "$1"; echo "$2=$?"
}
"#;

/// Runs `script` (after [`HELPERS`]) in a fresh namespace with `DIR` = `dir`.
fn run_in_netns(dir: &Path, script: &str) -> Output {
    netns_script_with_env(
        &format!("{HELPERS}\n{script}"),
        SCRIPT_LIMIT,
        &[("DIR", dir.to_str().expect("a UTF-8 scratch path"))],
    )
}

/// The value of the line `NAME=<int>` a script printed (exit statuses).
fn rc(out: &Output, name: &str) -> i32 {
    let text = String::from_utf8_lossy(&out.stdout);
    let prefix = format!("{name}=");
    text.lines()
        .rev()
        .find_map(|l| l.strip_prefix(&prefix))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("the script printed no {name}=<status>\n{}", describe(out)))
}

fn read_json(path: &Path, out: &Output) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| {
        panic!(
            "no summary {} ({e})\n{}\n{}",
            path.display(),
            describe(out),
            logs(path.parent().unwrap())
        )
    });
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}\n{text}", path.display()))
}

/// The heapflow logs (`*.log`) in `dir`, for failure messages.
fn logs(dir: &Path) -> String {
    let mut s = String::new();
    if let Ok(entries) = std::fs::read_dir(dir) {
        let mut paths: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
        paths.sort();
        for p in paths {
            if p.extension().is_some_and(|e| e == "log") {
                let text = std::fs::read_to_string(&p).unwrap_or_default();
                let tail: Vec<&str> = text.lines().rev().take(40).collect();
                s += &format!("--- {} (last lines) ---\n", p.display());
                for l in tail.iter().rev() {
                    s += l;
                    s += "\n";
                }
            }
        }
    }
    s
}

fn u64s(v: &Value) -> Vec<u64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_u64().unwrap_or_else(|| panic!("not a u64: {x}")))
        .collect()
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap_or_else(|| panic!("not a number: {x}")))
        .collect()
}

fn node_names(summary: &Value) -> Vec<String> {
    summary["node_names"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|n| n.as_str().map(String::from))
                .collect()
        })
        .unwrap_or_default()
}

/// The default scene with `from` replaced by `to` (which must occur), written to `dir`.
fn variant_of_default(dir: &Path, name: &str, from: &str, to: &str) -> PathBuf {
    let text = std::fs::read_to_string(common::launch_config("default.yaml"))
        .expect("read launch_configs/default.yaml");
    assert!(text.contains(from), "default.yaml has no `{from}`");
    let path = dir.join(name);
    std::fs::write(&path, text.replacen(from, to, 1)).unwrap();
    path
}

// --------------------------------------------------------------------------- harness

/// The namespace the DDS tests run in has `lo` and nothing else, multicast enabled on
/// it, and 224.0.0.0/4 routed through it; failures and timeouts of a script are
/// reported, and a timeout ends everything the script started.
#[test]
fn netns_has_only_loopback_with_multicast() {
    let out = netns_script(
        "ip -o link show | awk -F': ' '{print \"link=\" $2}'\n\
         ip -o link show lo | grep -o MULTICAST | sed 's/^/flag=/'\n\
         echo \"route=$(ip route get 224.0.0.1 | head -1)\"\n\
         echo \"routes=$(ip route show | wc -l)\"\n\
         for v in PEER_PY HEAPFLOW REPO; do [ -n \"${!v}\" ] && echo \"env=$v\"; done\n\
         [ -z \"${ROS_DOMAIN_ID:-}\" ] && echo env=no_domain",
        Duration::from_secs(30),
    );
    assert!(out.status.success(), "{}", describe(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    let links: Vec<&str> = text
        .lines()
        .filter_map(|l| l.strip_prefix("link="))
        .collect();
    assert_eq!(links, ["lo"], "interfaces in the namespace\n{text}");
    assert!(text.contains("flag=MULTICAST"), "lo multicast\n{text}");
    let route = text.lines().find_map(|l| l.strip_prefix("route=")).unwrap();
    assert!(
        route.contains("224.0.0.1") && route.contains(" dev lo"),
        "224.0.0.1 must route via lo: {route}"
    );
    // Only the multicast route exists: no default route, nothing to reach the outside.
    assert!(text.contains("routes=1"), "routes in the namespace\n{text}");
    for v in ["PEER_PY", "HEAPFLOW", "REPO"] {
        assert!(text.contains(&format!("env={v}")), "{v} unset\n{text}");
    }
    assert!(
        text.contains("env=no_domain"),
        "ROS_DOMAIN_ID leaked in\n{text}"
    );

    // A failing script's status comes back as it is.
    let out = netns_script("echo partial; exit 7", Duration::from_secs(30));
    assert_eq!(out.status.code(), Some(7), "{}", describe(&out));
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "partial");

    // A hung script is killed at the timeout, background jobs included.
    let dir = ScratchDir::new("netns_timeout");
    let marker = dir.path().join("survivor");
    let t0 = std::time::Instant::now();
    let out = netns_script_with_env(
        "(sleep 4; touch \"$MARK\") & sleep 60",
        Duration::from_secs(1),
        &[("MARK", marker.to_str().unwrap())],
    );
    assert!(!out.status.success(), "{}", describe(&out));
    // Killed at the 1 s limit, not after the script's 60 s (a bound far from both,
    // so a loaded machine does not fail it).
    assert!(
        t0.elapsed() < Duration::from_secs(30),
        "took {:?}",
        t0.elapsed()
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("timed out"));
    std::thread::sleep(Duration::from_secs(5));
    assert!(!marker.exists(), "a background job outlived the timeout");
}

/// The Cyclone peer against itself, as a check of the yardstick: what it publishes it
/// receives, with the stamps, lengths and line it was asked for. The echo keeps the
/// whole burst (depth 25): with `ros2 topic echo`'s depth 5, an echo starved for more
/// than 5 samples (25 ms at 200 Hz) loses the oldest (KEEP_LAST), although its
/// reader acknowledged them (18 of 25 once, at load average 18).
#[test]
fn cyclone_peer_round_trip() {
    let dir = ScratchDir::new("peer_round_trip");
    let out = run_in_netns(
        dir.path(),
        r#"
        peer echo /profile heapflow_msgs/msg/ProfileScan --count 25 --depth 25 --timeout 120 \
            --summary "$DIR/echo.json" --ready-file "$DIR/ready" \
            --matched-file "$DIR/matched" & E=$!
        wait_file "$DIR/ready"
        peer publish-profile --count 25 --rate 200 --wait 60 --start-file "$DIR/matched" \
            --summary "$DIR/pub.json"; echo pub=$?
        wait $E; echo echo=$?
        "#,
    );
    assert_eq!(rc(&out, "pub"), 0, "{}", describe(&out));
    assert_eq!(rc(&out, "echo"), 0, "{}", describe(&out));
    let s = read_json(&dir.path().join("echo.json"), &out);
    assert_eq!(s["count"], 25);
    assert!(u64s(&s["gaps_ns"]).iter().all(|&g| g == PROFILE_NS), "{s}");
    assert_eq!(s["array_lengths"]["heights"], serde_json::json!([800]));
    let h: Vec<f64> = s["first"]["heights"].as_array().unwrap()[..4]
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    // h = 10 mm - 0.35 x, x = p * 50 um (float32 on the wire)
    for (p, hp) in h.iter().enumerate() {
        let want = 0.010 - 0.35 * (p as f64 * 50e-6);
        assert!((hp - want).abs() < 1e-7, "pixel {p}: {hp} vs {want}");
    }
}

// ---------------------------------------------------------------- against heapflow

/// (a) `heapflow sim-node` publishes /profile through DDS: a Cyclone subscriber with
/// `ros2 topic echo`'s QoS gets ProfileScans of 800 heights, stamps exactly 0.02 s
/// apart, and sees the node `heapflow_sim` on ros_discovery_info.
#[test]
fn cyclone_echo_receives_profiles_from_sim_node() {
    let dir = ScratchDir::new("ros_profile");
    let out = run_in_netns(
        dir.path(),
        r#"
        peer echo /profile heapflow_msgs/msg/ProfileScan --count 20 --timeout 120 \
            --summary "$DIR/profile.json" --ready-file "$DIR/ready" & E=$!
        wait_file "$DIR/ready"
        # Runs until stopped, however long the echo takes to match and count.
        "$HEAPFLOW" sim-node "$REPO/launch_configs/default.yaml" --duration 3600 --quiet \
            > "$DIR/sim.log" 2>&1 & S=$!
        wait $E; echo echo=$?
        stop $S sim
        "#,
    );
    let ctx = || format!("{}\n{}", describe(&out), logs(dir.path()));
    assert_eq!(rc(&out, "sim"), 0, "sim-node failed\n{}", ctx());
    assert_eq!(rc(&out, "echo"), 0, "echo got too few messages\n{}", ctx());
    let s = read_json(&dir.path().join("profile.json"), &out);
    assert!(s["count"].as_u64().unwrap() >= 20, "{s}");
    assert_eq!(
        s["array_lengths"]["heights"],
        serde_json::json!([800]),
        "{s}"
    );
    assert_eq!(
        s["array_lengths"]["intensities"],
        serde_json::json!([800]),
        "{s}"
    );
    let stamps = u64s(&s["stamps_ns"]);
    assert!(stamps.len() >= 20, "{s}");
    for w in stamps.windows(2) {
        assert_eq!(w[1] - w[0], PROFILE_NS, "consecutive stamps: {stamps:?}");
    }
    // Stamps are simulated time on the bag clock: multiples of 0.02 s from the ramp.
    assert_eq!(stamps[0] % PROFILE_NS, 0, "first stamp {}", stamps[0]);
    assert_eq!(s["first"]["header"]["frame_id"], "profiler", "{s}");
    assert!(
        node_names(&s).iter().any(|n| n == "heapflow_sim"),
        "heapflow_sim not seen on ros_discovery_info: {}",
        s["nodes"]
    );
    assert_eq!(
        s["writers"][0]["type_name"], "heapflow_msgs::msg::dds_::ProfileScan_",
        "{s}"
    );
}

/// (b) /clock (the standard rosgraph_msgs/Clock) and /vibration reach Cyclone too.
#[test]
fn cyclone_echo_receives_clock_and_vibration() {
    let dir = ScratchDir::new("ros_clock_vib");
    let out = run_in_netns(
        dir.path(),
        r#"
        peer echo /clock rosgraph_msgs/msg/Clock --count 10 --timeout 120 --qos best_effort \
            --summary "$DIR/clock.json" --ready-file "$DIR/ready_clock" & C=$!
        peer echo /vibration heapflow_msgs/msg/VibrationState --count 20 --timeout 120 \
            --qos best_effort --series frequency --series amplitude \
            --summary "$DIR/vibration.json" --ready-file "$DIR/ready_vib" & V=$!
        wait_file "$DIR/ready_clock"; wait_file "$DIR/ready_vib"
        "$HEAPFLOW" sim-node "$REPO/launch_configs/default.yaml" --duration 3600 --quiet \
            > "$DIR/sim.log" 2>&1 & S=$!
        wait $C; echo clock=$?
        wait $V; echo vibration=$?
        stop $S sim
        "#,
    );
    let ctx = || format!("{}\n{}", describe(&out), logs(dir.path()));
    assert_eq!(rc(&out, "sim"), 0, "sim-node failed\n{}", ctx());
    assert_eq!(rc(&out, "clock"), 0, "/clock\n{}", ctx());
    assert_eq!(rc(&out, "vibration"), 0, "/vibration\n{}", ctx());

    let c = read_json(&dir.path().join("clock.json"), &out);
    assert_eq!(
        c["writers"][0]["type_name"], "rosgraph_msgs::msg::dds_::Clock_",
        "{c}"
    );
    let stamps = u64s(&c["stamps_ns"]);
    assert!(stamps.len() >= 10, "{c}");
    assert!(
        stamps.windows(2).all(|w| w[1] > w[0]),
        "/clock not increasing: {stamps:?}"
    );

    let v = read_json(&dir.path().join("vibration.json"), &out);
    assert!(v["count"].as_u64().unwrap() >= 20, "{v}");
    let stamps = u64s(&v["stamps_ns"]);
    assert!(
        stamps.windows(2).all(|w| w[1] > w[0]),
        "/vibration stamps: {stamps:?}"
    );
    // The default scene: f = 200 Hz, A = 0.04 mm (SI units on the wire).
    assert!(
        f64s(&v["series"]["frequency"]).iter().all(|&f| f == 200.0),
        "{v}"
    );
    assert!(
        f64s(&v["series"]["amplitude"])
            .iter()
            .all(|&a| (a - 4e-5).abs() < 1e-12),
        "{v}"
    );
}

/// With `velocity_profile.enabled` unset (the default scene), the sim node makes
/// `/velocity_profile` only while something subscribes to it: none for a peer that
/// reads only `/profile`, whole-interval averages for one that reads them.
#[test]
fn velocity_profiles_are_made_only_while_subscribed() {
    let dir = ScratchDir::new("ros_velprof_auto");
    let out = run_in_netns(
        dir.path(),
        r#"
        peer echo /profile heapflow_msgs/msg/ProfileScan --count 10 --timeout 120 \
            --summary "$DIR/profile.json" --ready-file "$DIR/ready_p" & P=$!
        wait_file "$DIR/ready_p"
        "$HEAPFLOW" sim-node "$REPO/launch_configs/default.yaml" --duration 3600 \
            > "$DIR/sim_unasked.log" 2>&1 & S=$!
        wait $P; echo profile=$?
        stop $S unasked
        peer echo /velocity_profile heapflow_msgs/msg/VelocityProfile --count 10 \
            --timeout 120 --series steps --summary "$DIR/vp.json" \
            --ready-file "$DIR/ready_v" & V=$!
        wait_file "$DIR/ready_v"
        "$HEAPFLOW" sim-node "$REPO/launch_configs/default.yaml" --duration 3600 \
            > "$DIR/sim_asked.log" 2>&1 & S=$!
        wait $V; echo vp=$?
        stop $S asked
        "#,
    );
    let ctx = || format!("{}\n{}", describe(&out), logs(dir.path()));
    assert_eq!(rc(&out, "unasked"), 0, "sim-node failed\n{}", ctx());
    assert_eq!(rc(&out, "asked"), 0, "sim-node failed\n{}", ctx());
    assert_eq!(rc(&out, "profile"), 0, "/profile\n{}", ctx());
    assert_eq!(rc(&out, "vp"), 0, "/velocity_profile\n{}", ctx());
    let unasked = std::fs::read_to_string(dir.path().join("sim_unasked.log")).unwrap();
    assert!(
        unasked.contains(" 0 velocity profiles"),
        "profiles made with nobody subscribed\n{}",
        ctx()
    );
    let asked = std::fs::read_to_string(dir.path().join("sim_asked.log")).unwrap();
    assert!(
        !asked.contains(" 0 velocity profiles"),
        "no profiles for a subscriber\n{}",
        ctx()
    );
    let v = read_json(&dir.path().join("vp.json"), &out);
    assert!(v["count"].as_u64().unwrap() >= 10, "{v}");
    // Each averages a whole frame interval (the same number of steps).
    let steps = u64s(&v["series"]["steps"]);
    assert!(steps.len() >= 10 && steps[0] > 0, "{v}");
    assert!(steps.iter().all(|&s| s == steps[0]), "{steps:?}");
}

/// (c) Two sim-nodes on different ROS_DOMAIN_IDs share the namespace but not a graph:
/// a Cyclone subscriber on each domain gets only that domain's stream (the scenes
/// differ in vibration frequency and seed, so the streams can be told apart), and a
/// third domain sees no node at all.
#[test]
fn ros_domain_id_separates_two_sim_nodes() {
    let dir = ScratchDir::new("ros_domains");
    let scene17 = variant_of_default(dir.path(), "f200.yaml", "seed: 1 ", "seed: 2 ");
    let scene23 = variant_of_default(
        dir.path(),
        "f150.yaml",
        "frequency_hz: 200.0",
        "frequency_hz: 150.0",
    );
    let out = netns_script_with_env(
        &format!(
            "{HELPERS}\n{}",
            r#"
        for d in 17 23; do
            peer echo /vibration heapflow_msgs/msg/VibrationState --domain $d --count 30 \
                --timeout 120 --qos best_effort --series frequency \
                --summary "$DIR/vib$d.json" --ready-file "$DIR/ready$d" &
            eval "E$d=\$!"
        done
        wait_file "$DIR/ready17"; wait_file "$DIR/ready23"
        ROS_DOMAIN_ID=17 "$HEAPFLOW" sim-node "$SCENE17" --duration 3600 --quiet \
            > "$DIR/sim17.log" 2>&1 & S17=$!
        ROS_DOMAIN_ID=23 "$HEAPFLOW" sim-node "$SCENE23" --duration 3600 --quiet \
            > "$DIR/sim23.log" 2>&1 & S23=$!
        wait $E17; echo echo17=$?
        wait $E23; echo echo23=$?
        # A bystander on domain 5 for 4 s while both nodes still publish.
        peer nodes --domain 5 --timeout 4 --summary "$DIR/nodes5.json"; echo nodes5=$?
        stop $S17 sim17
        stop $S23 sim23
        "#
        ),
        SCRIPT_LIMIT,
        &[
            ("DIR", dir.path().to_str().unwrap()),
            ("SCENE17", scene17.to_str().unwrap()),
            ("SCENE23", scene23.to_str().unwrap()),
        ],
    );
    let ctx = || format!("{}\n{}", describe(&out), logs(dir.path()));
    for (name, what) in [
        ("sim17", "sim-node on domain 17"),
        ("sim23", "sim-node on domain 23"),
        ("echo17", "echo on domain 17"),
        ("echo23", "echo on domain 23"),
    ] {
        assert_eq!(rc(&out, name), 0, "{what} failed\n{}", ctx());
    }
    for (d, f) in [(17, 200.0), (23, 150.0)] {
        let s = read_json(&dir.path().join(format!("vib{d}.json")), &out);
        let freqs = f64s(&s["series"]["frequency"]);
        assert!(freqs.len() >= 30, "{s}");
        assert!(
            freqs.iter().all(|&x| x == f),
            "domain {d} must carry only its own {f} Hz stream: {freqs:?}"
        );
        assert_eq!(
            node_names(&s),
            ["heapflow_sim"],
            "domain {d}: {}",
            s["nodes"]
        );
        assert_eq!(
            s["participants_with_nodes"], 1,
            "domain {d}: one participant with nodes, not two: {s}"
        );
        assert_eq!(s["writers"].as_array().map(|w| w.len()), Some(1), "{s}");
    }
    // `nodes` exits 1 when it saw no node at all, which is what domain 5 must see.
    let n5 = read_json(&dir.path().join("nodes5.json"), &out);
    assert_eq!(
        n5["nodes"],
        serde_json::json!([]),
        "domain 5 saw nodes: {n5}"
    );
    assert_eq!(rc(&out, "nodes5"), 1, "{n5}");
}

/// Runs `heapflow launch` on the default scene for `duration_ms` of vibration and opens
/// the bag with the third-party readers; returns a per-topic count (asserting that both
/// readers and metadata.yaml agree), the readers' summary and their printed output.
fn launch_and_count(name: &str, duration_ms: u64) -> (impl Fn(&str) -> u64, Value, String) {
    let dir = ScratchDir::new(name);
    let script = format!(
        r#"
        "$HEAPFLOW" launch "$REPO/launch_configs/default.yaml" --bag-dir "$DIR/bag" \
            --duration {} --quiet > "$DIR/launch.log" 2>&1; echo launch=$?
        "#,
        duration_ms as f64 / 1000.0
    );
    let out = run_in_netns(dir.path(), &script);
    let ctx = || format!("{}\n{}", describe(&out), logs(dir.path()));
    assert_eq!(rc(&out, "launch"), 0, "launch failed\n{}", ctx());
    let bag = common::bag_in(&dir.path().join("bag"));
    let (v, printed) = common::bag_readers_agree(&bag, &dir.path().join("readers.json"));
    let vv = v.clone();
    let count = move |topic: &str| vv["topics"][topic]["mcap"]["count"].as_u64().unwrap_or(0);
    (count, v, printed)
}

/// (d) `heapflow launch` (simulation, analysis and recorder nodes in one process)
/// records, over DDS, a bag that the third-party readers decode, holding every message
/// published: 1 + floor((ramp + duration) * rate) per topic.
#[test]
fn launch_records_every_message_over_dds() {
    let duration_ms: u64 = 500;
    let (count, v, printed) = launch_and_count("ros_launch", duration_ms);
    let ms = RAMP_MS + duration_ms;
    assert_eq!(count("/profile"), 1 + ms * 50 / 1000, "/profile\n{printed}");
    assert_eq!(
        count("/velocity_profile"),
        ms * 50 / 1000,
        "/velocity_profile, with every profile but the first\n{printed}"
    );
    assert_eq!(count("/vibration"), 1 + ms, "/vibration (1 kHz)\n{printed}");
    assert_eq!(
        count("/clock"),
        1 + ms * 100 / 1000,
        "/clock (100 Hz)\n{printed}"
    );
    for reader in ["rosbags", "mcap"] {
        let p = &v["topics"]["/profile"][reader];
        assert_eq!(
            p["lengths"]["heights"],
            serde_json::json!([800]),
            "{reader}"
        );
        assert_eq!(p["first_stamp"], serde_json::json!([0, 0]), "{reader}");
        assert_eq!(
            p["last_stamp"],
            serde_json::json!([0, (ms * 1_000_000 / 20_000_000) * 20_000_000]),
            "{reader}"
        );
    }
    // The QoS the recorder saw offered is recorded with the channel.
    assert!(
        !v["topics"]["/profile"]["qos"]
            .as_array()
            .unwrap()
            .is_empty(),
        "no offered_qos_profiles for /profile\n{printed}"
    );
}

/// (f) The reverse direction: ProfileScans published by Cyclone (a tilted line,
/// h = 10 mm - 0.35 x) are received and analysed by `heapflow analysis-node`, whose
/// /flow carries, for every scan, its stamp and a slope of -0.35 at each valid
/// position.
#[test]
fn analysis_node_analyses_cyclone_profiles() {
    let dir = ScratchDir::new("ros_analysis");
    let out = run_in_netns(
        dir.path(),
        r#"
        "$HEAPFLOW" analysis-node > "$DIR/analysis.log" 2>&1 & A=$!
        peer echo /flow heapflow_msgs/msg/FlowEstimate --count 30 --timeout 120 \
            --series r --series slope --series height --series valid --series flux \
            --series flux_valid --summary "$DIR/flow.json" --ready-file "$DIR/ready" \
            --matched-file "$DIR/matched" & E=$!
        wait_file "$DIR/ready"
        peer nodes --until heapflow_analysis --timeout 60 > /dev/null; echo nodes=$?
        # /flow matched on both sides (the echo's reader, the node's writer) before the
        # first estimate is published.
        wait_file "$DIR/matched"; wait_line "$DIR/analysis.log" "/flow: 1 subscriber"
        # Returns once the node has acknowledged every scan.
        peer publish-profile --count 30 --rate 50 --wait 60 --summary "$DIR/pub.json"
        echo pub=$?
        # The last estimates wait for later profiles; at the end of the stream (Ctrl-C)
        # the node publishes them too, and waits for the echo to acknowledge them.
        stop $A analysis
        wait $E; echo echo=$?
        "#,
    );
    let ctx = || format!("{}\n{}", describe(&out), logs(dir.path()));
    for name in ["nodes", "pub", "echo", "analysis"] {
        assert_eq!(rc(&out, name), 0, "{name} failed\n{}", ctx());
    }
    let s = read_json(&dir.path().join("flow.json"), &out);
    assert_eq!(s["count"], 30, "{s}");
    let stamps = u64s(&s["stamps_ns"]);
    let want: Vec<u64> = (0..30).map(|i| i * PROFILE_NS).collect();
    assert_eq!(
        stamps, want,
        "/flow is stamped with the analysed scans' stamps"
    );
    let series = |f: &str| s["series"][f].as_array().unwrap().clone();
    let mut valid_fits = 0;
    for (k, ((r, slope), (height, valid))) in series("r")
        .iter()
        .zip(series("slope"))
        .zip(series("height").iter().zip(series("valid")))
        .enumerate()
    {
        let (r, slope, height) = (f64s(r), f64s(&slope), f64s(height));
        let valid: Vec<bool> = valid
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v == true)
            .collect();
        assert!(!r.is_empty(), "message {k}: no analysis positions");
        for i in 0..r.len() {
            if !valid[i] {
                continue;
            }
            valid_fits += 1;
            assert!(
                (slope[i] + 0.35).abs() < 1e-4,
                "message {k}, r = {}: slope {}",
                r[i],
                slope[i]
            );
            let h = 0.010 - 0.35 * r[i];
            assert!(
                (height[i] - h).abs() < 1e-6,
                "message {k}, r = {}: height {} vs {h}",
                r[i],
                height[i]
            );
        }
    }
    assert!(valid_fits >= 30, "too few valid fits: {valid_fits}\n{s}");
    // The profile does not move: where the flux could be computed it is zero.
    let mut fluxes = 0;
    for (q, ok) in series("flux").iter().zip(series("flux_valid")) {
        // NaN (JSON "NaN") where not valid.
        let q: Vec<f64> = q
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap_or(f64::NAN))
            .collect();
        for (q, ok) in q.iter().zip(ok.as_array().unwrap()) {
            if ok == true {
                fluxes += 1;
                assert!(q.abs() < 1e-12, "a still profile has flux {q}\n{s}");
            }
        }
    }
    assert!(fluxes > 0, "no valid flux at all\n{s}");
}

/// (e) The parameter services answer a ROS 2 client of either common middleware: a
/// vibration amplitude set through them (rmw_cyclonedds framing, then rmw_fastrtps
/// framing) shows on /vibration, while an invalid amplitude and a parameter that
/// cannot change live (the dimension) are refused with a reason and change nothing.
#[test]
fn parameters_set_from_cyclone_change_the_vibration() {
    let dir = ScratchDir::new("ros_params");
    let out = run_in_netns(
        dir.path(),
        r#"
        # Collects /vibration from its first message until 0.06 mm, then the last
        # change (0.05 mm), have ramped in.
        peer echo /vibration heapflow_msgs/msg/VibrationState --until amplitude=6e-05 \
            --until amplitude=5e-05 \
            --timeout 120 --qos best_effort --depth 5000 --series amplitude \
            --summary "$DIR/vibration.json" --ready-file "$DIR/ready" \
            --first-file "$DIR/first" & E=$!
        wait_file "$DIR/ready"
        # Paced vibration until the script stops it, however long the peer calls take.
        "$HEAPFLOW" sim-node "$REPO/launch_configs/default.yaml" --duration 3600 --realtime \
            --quiet > "$DIR/sim.log" 2>&1 & S=$!
        peer nodes --until heapflow_sim --timeout 60 > /dev/null
        # Vibrating (the pile has settled), and the echo has its first state: from here
        # on it shows each change.
        wait_file "$DIR/first"
        peer param-set heapflow_sim vibration.amplitude_mm 0.06 --summary "$DIR/set_cyclone.json" > /dev/null
        echo set_cyclone=$?
        peer param-set heapflow_sim vibration.amplitude_mm -1.0 --summary "$DIR/set_invalid.json" > /dev/null
        echo set_invalid=$?
        peer param-set heapflow_sim dimension 3 --summary "$DIR/set_dimension.json" > /dev/null
        echo set_dimension=$?
        peer param-get heapflow_sim vibration.amplitude_mm --summary "$DIR/get.json" > /dev/null
        echo get=$?
        # 0.06 mm has ramped in before the next change.
        peer echo /vibration heapflow_msgs/msg/VibrationState --until amplitude=6e-05 \
            --timeout 60 --qos best_effort > /dev/null; echo ramped=$?
        peer param-set heapflow_sim vibration.amplitude_mm 0.05 --framing basic \
            --summary "$DIR/set_basic.json" > /dev/null
        echo set_basic=$?
        wait $E; echo echo=$?
        stop $S sim
        "#,
    );
    let ctx = || format!("{}\n{}", describe(&out), logs(dir.path()));
    for name in [
        "set_cyclone",
        "set_invalid",
        "set_dimension",
        "get",
        "ramped",
        "set_basic",
        "sim",
        "echo",
    ] {
        assert_eq!(rc(&out, name), 0, "{name}: no reply or failure\n{}", ctx());
    }
    let summary = |name: &str| read_json(&dir.path().join(format!("{name}.json")), &out);
    let ok = summary("set_cyclone");
    assert_eq!(ok["successful"], true, "{ok}");
    for name in ["set_invalid", "set_dimension"] {
        let s = summary(name);
        assert_eq!(s["successful"], false, "{name} must be refused: {s}");
        assert!(
            !s["reason"].as_str().unwrap_or("").is_empty(),
            "{name}: a refusal gives a reason: {s}"
        );
    }
    let got = summary("get");
    assert_eq!(got["type"], "double", "{got}");
    assert_eq!(
        got["value"], 0.06,
        "the refused sets changed nothing: {got}"
    );
    assert_eq!(summary("set_basic")["successful"], true);

    let v = summary("vibration");
    let amps = f64s(&v["series"]["amplitude"]);
    let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
    assert!(
        close(amps[0], 4e-5),
        "starts at the scene's 0.04 mm: {}",
        amps[0]
    );
    assert!(
        amps.iter().any(|&a| close(a, 6e-5)),
        "0.06 mm never showed: {amps:?}"
    );
    assert!(
        close(*amps.last().unwrap(), 5e-5),
        "ends at 0.05 mm (a change ramps in over vibration.ramp_s = 0.25 s): {}",
        amps.last().unwrap()
    );
    assert!(
        amps.iter()
            .all(|&a| (4e-5 - 1e-12..=6e-5 + 1e-12).contains(&a)),
        "the refused -1 mm must not reach the base: {amps:?}"
    );
}

/// The counting test: every message published in a 60 s (simulated) run, at full speed
/// (about 70 000 messages in some ten seconds of wall time), is in the bag, and every
/// profile got its /flow.
#[test]
fn launch_loses_nothing_in_a_60_s_run() {
    let duration_ms: u64 = 60_000;
    let (count, _, printed) = launch_and_count("ros_launch_60s", duration_ms);
    let ms = RAMP_MS + duration_ms;
    let profiles = 1 + ms * 50 / 1000;
    assert_eq!(count("/profile"), profiles, "/profile\n{printed}");
    assert_eq!(
        count("/velocity_profile"),
        profiles - 1,
        "/velocity_profile\n{printed}"
    );
    assert_eq!(count("/vibration"), 1 + ms, "/vibration (1 kHz)\n{printed}");
    assert_eq!(
        count("/clock"),
        1 + ms * 100 / 1000,
        "/clock (100 Hz)\n{printed}"
    );
    assert_eq!(
        count("/flow"),
        profiles,
        "/flow, one per profile\n{printed}"
    );
    assert_eq!(
        count("/shear_band"),
        profiles - 1,
        "/shear_band, one per velocity profile\n{printed}"
    );
    // /ndt_fit every 0.5 s of profile time (the first at the first estimate) and once
    // at the end of the stream.
    let fits = count("/ndt_fit");
    assert!(
        (ms / 500..=ms / 500 + 2).contains(&fits),
        "/ndt_fit: {fits}\n{printed}"
    );
}

/// `list_parameters` answers clients of both request framings with every scene key
/// under its dotted name.
#[test]
fn parameters_are_listed_for_both_framings() {
    let dir = ScratchDir::new("ros_param_list");
    let out = run_in_netns(
        dir.path(),
        r#"
        # Runs until the script stops it, after the last call.
        "$HEAPFLOW" sim-node "$REPO/launch_configs/default.yaml" --duration 3600 --realtime \
            --quiet > "$DIR/sim.log" 2>&1 & S=$!
        peer nodes --until heapflow_sim --timeout 60 > /dev/null
        # Vibrating: the node's loop (which answers rmw_cyclonedds framing) is running.
        peer echo /vibration heapflow_msgs/msg/VibrationState --count 1 --timeout 60 \
            --qos best_effort > /dev/null
        peer param-list heapflow_sim --summary "$DIR/cyclone.json" > /dev/null; echo cyclone=$?
        peer param-list heapflow_sim --framing basic --summary "$DIR/basic.json" > /dev/null
        echo basic=$?
        peer param-describe heapflow_sim vibration.amplitude_mm dimension contact.restitution \
            no.such_key --summary "$DIR/describe.json" > /dev/null; echo describe=$?
        peer param-types heapflow_sim vibration.amplitude_mm seed base.enabled no.such_key \
            --summary "$DIR/types.json" > /dev/null; echo types=$?
        stop $S sim
        "#,
    );
    let ctx = || format!("{}\n{}", describe(&out), logs(dir.path()));
    for name in ["cyclone", "basic", "describe", "types", "sim"] {
        assert_eq!(rc(&out, name), 0, "{name}: no reply or failure\n{}", ctx());
    }
    let keys: Vec<String> = heapflow::scene::descriptors()
        .iter()
        .map(|d| d.name.to_string())
        .collect();
    for framing in ["cyclone", "basic"] {
        let s = read_json(&dir.path().join(format!("{framing}.json")), &out);
        let names: Vec<String> = s["names"]
            .as_array()
            .unwrap_or_else(|| panic!("{framing}: no names: {s}"))
            .iter()
            .map(|n| n.as_str().unwrap().to_string())
            .collect();
        for k in &keys {
            assert!(names.contains(k), "{framing}: {k} not listed: {names:?}");
        }
    }
    // describe_parameters and get_parameter_types, rmw_cyclonedds framing: the scene
    // table's unit, default, range and liveness reach a ROS 2 tool.
    let d = read_json(&dir.path().join("describe.json"), &out);
    let ds = d["descriptors"].as_array().expect("descriptors");
    assert_eq!(ds.len(), 4, "{d}");
    let amp = &ds[0];
    assert_eq!(amp["name"], "vibration.amplitude_mm", "{d}");
    assert_eq!(amp["type"], "double", "{d}");
    assert_eq!(amp["read_only"], false, "amplitude changes live: {d}");
    assert!(amp["description"].as_str().unwrap().contains("[mm]"), "{d}");
    assert_eq!(ds[1]["read_only"], true, "dimension is fixed at start: {d}");
    assert_eq!(ds[1]["type"], "integer", "{d}");
    assert_eq!(
        ds[2]["floating_point_range"].as_array().map(Vec::len),
        Some(1),
        "restitution has a closed range: {d}"
    );
    assert_eq!(ds[3]["type"], "not_set", "{d}");
    let t = read_json(&dir.path().join("types.json"), &out);
    assert_eq!(
        t["types"],
        serde_json::json!(["double", "integer", "bool", "not_set"]),
        "{t}"
    );
}

/// `heapflow record --topic` records topics of types heapflow does not know, whose
/// definitions it finds in `--msg-path`: a reliable one whose type it takes from the
/// publisher, and a best-effort one named with its type (a reliable reader would not
/// match it). Both third-party readers decode every message from the assembled schema,
/// with the values the Cyclone publisher sent.
#[test]
fn recorder_records_foreign_topics_named_on_its_command_line() {
    let dir = ScratchDir::new("ros_record_foreign");
    let out = run_in_netns(
        dir.path(),
        r#"
        "$HEAPFLOW" record --bag-dir "$DIR/bag" --topic /lab/reading \
            --topic /lab/fast:lab_msgs/msg/Reading --msg-path "$REPO/tests/peers" \
            > "$DIR/record.log" 2>&1 & R=$!
        M="--msg-dir $REPO/tests/peers/lab_msgs --msg-dir $REPO/msg"
        peer publish-reading /lab/reading --count 25 $M --summary "$DIR/pub1.json" > /dev/null
        echo pub1=$?
        peer publish-reading /lab/fast --count 15 --rate 10 --reliability best_effort $M \
            --summary "$DIR/pub2.json" > /dev/null
        echo pub2=$?
        # Both publishers returned once the recorder had acknowledged every reading.
        stop $R record
        "$HEAPFLOW" record --bag-dir "$DIR/bad" --topic /x:lab_msgs/msg/Missing \
            --msg-path "$REPO/tests/peers" > "$DIR/bad.log" 2>&1; echo bad=$?
        "#,
    );
    let ctx = || format!("{}\n{}", describe(&out), logs(dir.path()));
    for name in ["pub1", "pub2", "record"] {
        assert_eq!(rc(&out, name), 0, "{name}\n{}", ctx());
    }
    let bad = std::fs::read_to_string(dir.path().join("bad.log")).unwrap();
    assert_eq!(rc(&out, "bad"), 1, "{}", ctx());
    assert!(
        bad.contains("lab_msgs/msg/Missing.msg"),
        "the error names the file looked for: {bad}"
    );
    assert!(
        !dir.path().join("bad").exists(),
        "no bag left behind: {bad}"
    );
    let (ok, printed, v) = common::bag_readers(&dir.path().join("bag"), &dir.path().join("r.json"));
    assert!(ok, "{printed}\n{}", ctx());
    for (topic, n, best_effort) in [("/lab/reading", 25u64, false), ("/lab/fast", 15, true)] {
        let t = &v["topics"][topic];
        assert_eq!(t["type"], "lab_msgs/msg/Reading", "{printed}");
        for reader in ["rosbags", "mcap"] {
            let r = &t[reader];
            // Best effort on loopback loses nothing in practice; still, allow it.
            let count = r["count"].as_u64().unwrap();
            if best_effort {
                assert!(count >= n - 2 && count <= n, "{topic} {reader}: {count}");
            } else {
                assert_eq!(count, n, "{topic} {reader}\n{printed}");
            }
            let idx = u64s(&r["scalars"]["index"]);
            let temp = f64s(&r["scalars"]["temperature_k"]);
            for (k, &i) in idx.iter().enumerate() {
                assert!(
                    (temp[k] - (290.0 + 0.5 * i as f64)).abs() < 1e-12,
                    "{topic}: {r}"
                );
            }
            if !best_effort {
                assert_eq!(idx, (0..n).collect::<Vec<_>>(), "{topic} {reader}");
            }
            assert_eq!(
                r["lengths"]["channels"],
                serde_json::json!([2]),
                "{topic} {reader}"
            );
        }
        let q = &t["qos"][0];
        assert_eq!(
            q["reliability"],
            if best_effort {
                "best_effort"
            } else {
                "reliable"
            },
            "{topic}: the publisher's reliability is recorded: {t}"
        );
    }
}

/// A launch file's `heapflow_launch.nodes` chooses the nodes: here the simulation and
/// the recorder, no analysis, so the bag has every simulation topic and no /flow.
#[test]
fn launch_file_chooses_the_nodes() {
    let dir = ScratchDir::new("ros_launch_nodes");
    let launch = variant_of_default(
        dir.path(),
        "nodes.yaml",
        "heapflow_analysis:\n",
        "heapflow_launch:\n  ros__parameters:\n    nodes: [heapflow_sim, heapflow_recorder]\n\
         heapflow_analysis:\n",
    );
    let out = run_in_netns(
        dir.path(),
        &format!(
            r#"
        "$HEAPFLOW" launch "{}" --bag-dir "$DIR/bag" --duration 0.3 --quiet \
            > "$DIR/launch.log" 2>&1; echo launch=$?
        "#,
            launch.display()
        ),
    );
    let ctx = || format!("{}\n{}", describe(&out), logs(dir.path()));
    assert_eq!(rc(&out, "launch"), 0, "{}", ctx());
    let (ok, printed, v) = common::bag_readers(&dir.path().join("bag"), &dir.path().join("r.json"));
    assert!(ok, "{printed}");
    let ms = RAMP_MS + 300;
    assert_eq!(
        v["topics"]["/profile"]["mcap"]["count"].as_u64(),
        Some(1 + ms * 50 / 1000),
        "{printed}"
    );
    assert!(
        v["topics"].get("/flow").is_none(),
        "no analysis node, no /flow: {printed}"
    );
    let log = std::fs::read_to_string(dir.path().join("launch.log")).unwrap();
    assert!(!log.contains("heapflow_analysis published"), "{log}");
}

/// `heapflow play` republishes a recorded bag with its timing (scaled by `--rate`) so
/// the analysis node analyses a recorded run: a recorder on the graph gets every
/// profile played and a /flow for each, stamped like the profile.
#[test]
fn play_feeds_a_recorded_run_to_the_analysis_node() {
    let dir = ScratchDir::new("ros_play");
    let out = run_in_netns(
        dir.path(),
        r#"
        "$HEAPFLOW" sim "$REPO/launch_configs/default.yaml" --duration 0.5 --quiet \
            --out "$DIR/src" > "$DIR/sim.log" 2>&1; echo sim=$?
        "$HEAPFLOW" record --bag-dir "$DIR/rec" > "$DIR/record.log" 2>&1 & R=$!
        "$HEAPFLOW" analysis-node "$REPO/launch_configs/default.yaml" > "$DIR/analysis.log" 2>&1 & A=$!
        peer nodes --until heapflow_analysis --timeout 60 > /dev/null; echo nodes=$?
        # The analysis node's /flow writer has matched the recorder: every /flow will
        # reach the bag. play waits for the two /profile readers itself.
        wait_line "$DIR/analysis.log" "/flow: 1 subscriber"
        t0=$(date +%s.%N)
        "$HEAPFLOW" play "$DIR/src" --rate 2 --wait-for-subscribers 2 \
            --topics /profile,/vibration,/clock > "$DIR/play.log" 2>&1; echo play=$?
        t1=$(date +%s.%N)
        awk "BEGIN { print $t1 - $t0 }" > "$DIR/wall"
        # play returned once both readers had acknowledged every message; the analysis
        # node, stopped, publishes its last estimates and waits for the recorder's
        # acknowledgements before it exits.
        stop $A analysis
        stop $R record
        "#,
    );
    let ctx = || format!("{}\n{}", describe(&out), logs(dir.path()));
    for name in ["sim", "nodes", "play", "analysis", "record"] {
        assert_eq!(rc(&out, name), 0, "{name}\n{}", ctx());
    }
    // 0.75 s of bag (ramp + 0.5 s) at twice the speed: at least 0.37 s of wall time
    // (no upper bound: a loaded machine may take longer).
    let wall: f64 = std::fs::read_to_string(dir.path().join("wall"))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    assert!(wall >= 0.37, "played in {wall} s\n{}", ctx());
    let (ok, printed, v) = common::bag_readers(&dir.path().join("rec"), &dir.path().join("r.json"));
    assert!(ok, "{printed}");
    let profiles = 1 + (RAMP_MS + 500) * 50 / 1000;
    let count = |t: &str| v["topics"][t]["mcap"]["count"].as_u64().unwrap_or(0);
    assert_eq!(count("/profile"), profiles, "{printed}");
    assert_eq!(
        count("/flow"),
        profiles,
        "a /flow for every profile played\n{printed}"
    );
    assert_eq!(
        v["topics"]["/flow"]["mcap"]["first_stamp"], v["topics"]["/profile"]["mcap"]["first_stamp"],
        "{printed}"
    );
    assert_eq!(
        v["topics"]["/flow"]["mcap"]["last_stamp"], v["topics"]["/profile"]["mcap"]["last_stamp"],
        "{printed}"
    );
    assert!(
        v["topics"].get("/velocity_profile").is_none(),
        "--topics left it out: {printed}"
    );
}

/// What broke (issue 16): any participant can publish bytes under a topic's type name,
/// and one sample that did not decode stopped `analysis-node` and `record` ("error:
/// reading /profile: Deserialization"). Now each such sample is counted, logged once per
/// burst, and dropped: after three malformed /profile samples both nodes go on, the
/// analysis publishes a /flow for each of the 10 good scans that follow, the bag holds
/// them, and both exit 0.
#[test]
fn malformed_samples_are_dropped_and_the_nodes_go_on() {
    let dir = ScratchDir::new("ros_malformed");
    let out = run_in_netns(
        dir.path(),
        r#"
        "$HEAPFLOW" record --bag-dir "$DIR/bag" > "$DIR/record.log" 2>&1 & R=$!
        "$HEAPFLOW" analysis-node > "$DIR/analysis.log" 2>&1 & A=$!
        peer echo /flow heapflow_msgs/msg/FlowEstimate --count 10 --timeout 120 \
            --summary "$DIR/flow.json" --ready-file "$DIR/ready" \
            --matched-file "$DIR/matched" & E=$!
        wait_file "$DIR/ready"
        peer nodes --until heapflow_analysis --until heapflow_recorder --timeout 60 \
            > /dev/null; echo nodes=$?
        wait_file "$DIR/matched"; wait_line "$DIR/analysis.log" "/flow: 2 subscriber"
        peer publish-bad /profile heapflow_msgs/msg/ProfileScan --count 3 \
            --min-readers 2 > /dev/null; echo bad=$?
        peer publish-profile --count 10 --rate 50 --wait 60 --min-readers 2 \
            --summary "$DIR/pub.json"; echo pub=$?
        stop $A analysis
        wait $E; echo echo=$?
        stop $R record
        "#,
    );
    let ctx = || format!("{}\n{}", describe(&out), logs(dir.path()));
    for name in ["nodes", "bad", "pub", "analysis", "echo", "record"] {
        assert_eq!(rc(&out, name), 0, "{name}\n{}", ctx());
    }
    let analysis = std::fs::read_to_string(dir.path().join("analysis.log")).unwrap();
    assert_eq!(
        analysis
            .matches("does not decode as heapflow_msgs/msg/ProfileScan")
            .count(),
        1,
        "one line for the burst\n{}",
        ctx()
    );
    assert!(
        analysis.contains("received 10 profiles")
            && analysis.contains("3 input samples did not decode"),
        "{}",
        ctx()
    );
    // The line names the writer, so that a user can find the participant that sent it.
    assert!(
        analysis.contains("Writer = GUID {"),
        "the writer's GUID\n{}",
        ctx()
    );
    let record = std::fs::read_to_string(dir.path().join("record.log")).unwrap();
    assert!(record.contains("does not decode"), "{}", ctx());
    assert!(
        record.contains("3 samples did not decode and were dropped"),
        "{}",
        ctx()
    );
    let s = read_json(&dir.path().join("flow.json"), &out);
    assert_eq!(s["count"], 10, "{s}");
    let (ok, printed, v) = common::bag_readers(&dir.path().join("bag"), &dir.path().join("r.json"));
    assert!(ok, "{printed}");
    assert_eq!(v["topics"]["/profile"]["mcap"]["count"], 10, "{printed}");
    assert_eq!(v["topics"]["/flow"]["mcap"]["count"], 10, "{printed}");
}

/// What broke (issue 16): one sample that did not decode stopped a whole `heapflow
/// launch`, whose analysis and recorder threads returned the reader's error. A launch of
/// the analysis and the recorder (no simulation: it runs until Ctrl-C) gets three
/// truncated /profile samples (a valid header, then one float32 and nothing more), then
/// 10 good scans: it goes on, logs one line per node for
/// the burst (naming the writer's GUID), and its bag holds the 10 scans and a /flow for
/// each; Ctrl-C then ends it with rc 0.
#[test]
fn malformed_samples_do_not_stop_a_launch() {
    let dir = ScratchDir::new("ros_malformed_launch");
    let launch = variant_of_default(
        dir.path(),
        "nodes.yaml",
        "heapflow_analysis:\n",
        "heapflow_launch:\n  ros__parameters:\n    nodes: [heapflow_analysis, heapflow_recorder]\n\
         heapflow_analysis:\n",
    );
    let out = run_in_netns(
        dir.path(),
        &format!(
            r#"
        "$HEAPFLOW" launch "{}" --bag-dir "$DIR/bag" > "$DIR/launch.log" 2>&1 & L=$!
        peer nodes --until heapflow_analysis --until heapflow_recorder --timeout 60 \
            > /dev/null; echo nodes=$?
        wait_line "$DIR/launch.log" "/flow: 1 subscriber"
        peer publish-bad /profile heapflow_msgs/msg/ProfileScan --count 3 \
            --shape truncated --min-readers 2 > /dev/null; echo bad=$?
        peer publish-profile --count 10 --rate 50 --wait 60 --min-readers 2 \
            --summary "$DIR/pub.json"; echo pub=$?
        kill -0 $L; echo alive=$?
        stop $L launch
        "#,
            launch.display()
        ),
    );
    let ctx = || format!("{}\n{}", describe(&out), logs(dir.path()));
    for name in ["nodes", "bad", "pub", "alive", "launch"] {
        assert_eq!(rc(&out, name), 0, "{name}\n{}", ctx());
    }
    let log = std::fs::read_to_string(dir.path().join("launch.log")).unwrap();
    for node in [
        "[heapflow_analysis] /profile: dropped",
        "[heapflow_recorder] /profile: dropped",
    ] {
        assert_eq!(log.matches(node).count(), 1, "{node}\n{}", ctx());
    }
    assert!(log.contains("Writer = GUID {"), "{}", ctx());
    let (ok, printed, v) = common::bag_readers(&dir.path().join("bag"), &dir.path().join("r.json"));
    assert!(ok, "{printed}");
    assert_eq!(v["topics"]["/profile"]["mcap"]["count"], 10, "{printed}");
    assert_eq!(v["topics"]["/flow"]["mcap"]["count"], 10, "{printed}");
}

/// What broke (issue 16): the analysis node kept every /velocity_profile waiting for the
/// /profile of its stamp, without bound: 20 000 with no /profile grew its RSS from 17 to
/// 362 MB. Now at most 500 (and 64 MiB) wait; the oldest go, are counted and logged once
/// per burst. Here a bag of one scan (t = 0) and 20 000 velocity profiles of 18 kB
/// (3 positions x 500 bins), 20 ms apart, is played at 20 times its speed into
/// `analysis-node`, whose peak RSS (VmHWM) is read before it is stopped. (RustDDS's
/// reader cache holds the last of them, 64 MiB at most: see READER_DEPTH.)
#[test]
fn velocity_profiles_without_their_profiles_keep_the_analysis_node_bounded() {
    use heapflow::io::bag::{BagWriter, Qos};
    use heapflow::io::msgs::{Header, ProfileScan, Time, VelocityProfile};
    const N: u64 = 20_000;
    let dir = ScratchDir::new("ros_vp_flood");
    let src = dir.path().join("src");
    let mut w = BagWriter::create(&src).unwrap();
    let scans = w
        .add_topic::<ProfileScan>("/profile", Qos::reliable_volatile(10))
        .unwrap();
    let vps = w
        .add_topic::<VelocityProfile>("/velocity_profile", Qos::reliable_volatile(10))
        .unwrap();
    let header = |ns: u64| Header {
        stamp: Time::from_nanos(ns).unwrap(),
        frame_id: "profiler".into(),
    };
    let heights = vec![0.01f32; 800];
    let scan = ProfileScan {
        header: header(0),
        x_min: 0.0,
        x_increment: 50e-6,
        scan_time: 0.02,
        z_min: -0.01,
        z_max: 0.05,
        intensities: ProfileScan::return_intensities(&heights),
        heights,
        ..ProfileScan::default()
    };
    w.write(&scans, 0, &scan).unwrap();
    let bins = 500;
    for k in 1..=N {
        let ns = k * PROFILE_NS;
        let vp = VelocityProfile {
            header: header(ns),
            r: vec![0.01, 0.02, 0.03],
            height: vec![0.01; 3],
            half_width: 5e-4,
            bin_size: 5e-4,
            n_bins: bins,
            depth: vec![1e-3; 3 * bins as usize],
            v_t: vec![1e-3; 3 * bins as usize],
            occupancy: vec![1.0; 3 * bins as usize],
            interval: 0.02,
            steps: 100,
        };
        w.write(&vps, ns, &vp).unwrap();
    }
    w.finish().unwrap();
    let out = run_in_netns(
        dir.path(),
        r#"
        "$HEAPFLOW" analysis-node > "$DIR/analysis.log" 2>&1 & A=$!
        peer nodes --until heapflow_analysis --timeout 60 > /dev/null; echo nodes=$?
        wait_line "$DIR/analysis.log" "Ctrl-C to stop"
        "$HEAPFLOW" play "$DIR/src" --rate 20 --wait-for-subscribers 1 \
            > "$DIR/play.log" 2>&1; echo play=$?
        # play returned once the node's readers had acknowledged everything; the node
        # takes what its readers hold within a few polls.
        sleep 2
        grep VmHWM /proc/$A/status > "$DIR/hwm"
        stop $A analysis
        "#,
    );
    let ctx = || format!("{}\n{}", describe(&out), logs(dir.path()));
    for name in ["nodes", "play", "analysis"] {
        assert_eq!(rc(&out, name), 0, "{name}\n{}", ctx());
    }
    let kb = vm_hwm_kb(&dir.path().join("hwm"), &ctx);
    eprintln!("analysis-node VmHWM {kb} kB after {N} velocity profiles");
    let log = std::fs::read_to_string(dir.path().join("analysis.log")).unwrap();
    let received: u64 = log
        .split(" velocity profiles received")
        .next()
        .and_then(|s| s.rsplit(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no count\n{}", ctx()));
    // Reliable delivery: every one (play waited for the reader); the node's own queue
    // holds the last 500 and drops the rest, counted.
    assert_eq!(received, N, "{}", ctx());
    assert!(
        log.contains(&format!(
            "{} dropped waiting for their /profile",
            received - 500
        )),
        "{}",
        ctx()
    );
    // Unbounded, the queue held all 20 000 (454 MB VmHWM, measured); bounded, 500 of
    // 18 kB wait, and the reader's cache held 10 000 (211-241 MB) before it was
    // bounded at 64 MiB a topic (99 MB measured).
    assert!(kb < 150_000, "VmHWM {kb} kB\n{}", ctx());
    // Dropping is logged once per burst (again after a second without a drop).
    let lines = log
        .matches("waiting for their /profile, dropped the oldest")
        .count();
    assert!((1..=20).contains(&lines), "{lines} lines\n{}", ctx());
}

/// Pixels of a dense scan: 1e6 across 40 mm (40 nm apart), as in issue 16's probe.
const DENSE_PIXELS: usize = 1_000_000;

/// A bag of `n` dense scans (20 ms apart) of a textured pile flank that moves down the
/// slope at 1 mm/s, so the pattern matching has work to do on every scan.
fn dense_scan_bag(dir: &Path, n: u64) {
    use heapflow::io::bag::{BagWriter, Qos};
    use heapflow::io::msgs::{Header, ProfileScan, Time};
    let mut w = BagWriter::create(dir).unwrap();
    let scans = w
        .add_topic::<ProfileScan>("/profile", Qos::reliable_volatile(10))
        .unwrap();
    let pitch = 0.04 / DENSE_PIXELS as f64;
    for k in 0..n {
        let ns = k * PROFILE_NS;
        let shift = 1e-3 * ns as f64 * 1e-9;
        let heights: Vec<f32> = (0..DENSE_PIXELS)
            .map(|p| {
                let x = p as f64 * pitch;
                let u = x - shift;
                (0.02 - 0.35 * x
                    + 2e-5 * (u / 3.1e-4 * std::f64::consts::TAU).sin()
                    + 1e-5 * (u / 1.7e-3 * std::f64::consts::TAU).sin()) as f32
            })
            .collect();
        let scan = ProfileScan {
            header: Header {
                stamp: Time::from_nanos(ns).unwrap(),
                frame_id: "profiler".into(),
            },
            x_min: 0.0,
            x_increment: pitch as f32,
            scan_time: 0.02,
            z_min: -0.01,
            z_max: 0.05,
            intensities: ProfileScan::return_intensities(&heights),
            heights,
            ..ProfileScan::default()
        };
        w.write(&scans, ns, &scan).unwrap();
    }
    w.finish().unwrap();
}

/// VmHWM in kB from a saved `grep VmHWM /proc/PID/status`.
fn vm_hwm_kb(path: &Path, ctx: &dyn Fn() -> String) -> u64 {
    let hwm = std::fs::read_to_string(path).unwrap_or_default();
    hwm.split_whitespace()
        .nth(1)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("VmHWM: {hwm}\n{}", ctx()))
}

/// What broke (issue 16): under dense input the analysis node's memory was bounded by
/// message count only, and it ignored Ctrl-C for 10 s (15 scans of 1e6 px). RustDDS kept the 10 000 latest samples
/// of a topic in its reader cache even once taken (8 MB each for a 1e6-px scan); the
/// vendored copy now keeps at most 64 MiB a topic, and the node's own queue of recent
/// scans counts their intensities too. Here 32 scans of 1e6 px (8 MB each) are played
/// into `analysis-node` at a fifth of their speed; once 12 /flow came back, the node's
/// peak RSS (VmHWM) is read and it gets SIGINT while scans still arrive: it exits 0
/// within a few seconds, having published its last /ndt_fit and printed its counts.
/// (Measured with main's binary: 572 MB VmHWM, exit 336 ms after SIGINT, as the
/// pattern matching was made linear before; now 353-369 MB, of which about 160 MB are
/// the analyzer's prepared scans, and 250-1300 ms under load.)
#[test]
fn dense_scans_keep_the_analysis_node_bounded_and_ctrl_c_ends_it() {
    const N: u64 = 32;
    let dir = ScratchDir::new("ros_dense_flood");
    dense_scan_bag(&dir.path().join("src"), N);
    // A v_vib, so that the node fits and its last /ndt_fit comes at the end.
    std::fs::write(
        dir.path().join("analysis.yaml"),
        "heapflow_analysis:\n  ros__parameters:\n    v_vib_mm_s: 50.0\n",
    )
    .unwrap();
    let out = run_in_netns(
        dir.path(),
        r#"
        HEAPFLOW_LOG=rustdds=info "$HEAPFLOW" analysis-node "$DIR/analysis.yaml" \
            > "$DIR/analysis.log" 2>&1 & A=$!
        peer nodes --until heapflow_analysis --timeout 60 > /dev/null; echo nodes=$?
        peer echo /flow heapflow_msgs/msg/FlowEstimate --count 12 --timeout 120 \
            --summary "$DIR/flow.json" --matched-file "$DIR/matched" & E=$!
        wait_file "$DIR/matched"; wait_line "$DIR/analysis.log" "/flow: 1 subscriber"
        "$HEAPFLOW" play "$DIR/src" --rate 0.2 --wait-for-subscribers 1 \
            > "$DIR/play.log" 2>&1 & P=$!
        wait $E; echo echo=$?
        grep VmHWM /proc/$A/status > "$DIR/hwm"
        kill -0 $P 2>/dev/null; echo playing=$?
        T0=$(date +%s%N)
        stop $A analysis
        echo "exit_ms=$(( ($(date +%s%N) - T0) / 1000000 ))"
        wait $P
        "#,
    );
    // Series 7 and 8 (issue 16) saw the node's /flow writer lose the echo's reader
    // mid-run, once each in about 20 runs under load; the DDS layer's lines say why.
    let dds_lines = || {
        let t = std::fs::read_to_string(dir.path().join("analysis.log")).unwrap_or_default();
        let why: Vec<&str> = t
            .lines()
            .filter(|l| {
                [
                    "reader_lost",
                    "participant cleanup",
                    "Dispose",
                    "Rediscovered",
                    "lost",
                ]
                .iter()
                .any(|k| l.contains(k))
            })
            .collect();
        format!(
            "--- analysis.log: the DDS lines on losses ({} lines in all) ---\n{}",
            t.lines().count(),
            why.join("\n")
        )
    };
    let ctx = || format!("{}\n{}\n{}", describe(&out), logs(dir.path()), dds_lines());
    for name in ["nodes", "echo", "analysis"] {
        assert_eq!(rc(&out, name), 0, "{name}\n{}", ctx());
    }
    let kb = vm_hwm_kb(&dir.path().join("hwm"), &ctx);
    let exit_ms = rc(&out, "exit_ms");
    let playing = rc(&out, "playing") == 0;
    eprintln!(
        "analysis-node VmHWM {kb} kB with {N} scans of {DENSE_PIXELS} px; exited \
         {exit_ms} ms after SIGINT (play still running: {playing})"
    );
    let log = std::fs::read_to_string(dir.path().join("analysis.log")).unwrap();
    assert!(
        log.lines().any(|l| l.contains(" rustdds::")),
        "HEAPFLOW_LOG gave no DDS log lines\n{}",
        ctx()
    );
    // Finalized: the counts line comes after the last /ndt_fit was acknowledged.
    let counts = log
        .lines()
        .find_map(|l| l.strip_prefix("[heapflow_analysis] received "))
        .unwrap_or_else(|| panic!("no counts line\n{}", ctx()));
    let count_before = |what: &str| -> u64 {
        counts
            .split(what)
            .next()
            .and_then(|s| s.rsplit(' ').next())
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no `N{what}` in {counts}"))
    };
    let received = count_before(" profiles,");
    assert!((12..=N).contains(&received), "{received}\n{}", ctx());
    assert!(count_before(" /ndt_fit;") >= 1, "{}", ctx());
    assert!(!log.contains("did not acknowledge"), "{}", ctx());
    assert!(exit_ms < 5_000, "{exit_ms} ms after SIGINT\n{}", ctx());
    // 572 MB before the byte bound; 353-369 MB with it.
    assert!(kb < 460_000, "VmHWM {kb} kB\n{}", ctx());
}

/// What broke (issue 16): a peer whose lease ran out while it was alive (a process
/// stopped past its 10 s lease here; in the dense-scan test's failures of series 7 and
/// 8, a peer that a loaded machine had not heard from in time) was never matched
/// again. Cyclone DDS resends its SPDP and SEDP samples with the sequence numbers
/// heapflow's DDS layer already held, which discarded them as duplicates, so the lost
/// participant stayed unknown while it went on sending. Here a Cyclone echo of
/// /profile is stopped (SIGSTOP) until `sim-node` declares it lost, then resumed: it
/// must be matched again and receive /profile again.
#[test]
fn a_peer_lost_past_its_lease_is_matched_again_when_it_returns() {
    let dir = ScratchDir::new("ros_lease_return");
    let out = run_in_netns(
        dir.path(),
        r#"
        lines() { wc -l < "$DIR/echo.out"; }
        HEAPFLOW_LOG=rustdds=info "$HEAPFLOW" sim-node --realtime --duration 200 --quiet \
            > "$DIR/sim.log" 2>&1 & S=$!
        # Not through `peer`: $! must be the Python process itself, for SIGSTOP.
        "$PEER_PY" "$REPO/tests/peers/ros2_peer.py" echo /profile \
            heapflow_msgs/msg/ProfileScan --count 1000000 --timeout 200 --print \
            --first-file "$DIR/first" > "$DIR/echo.out" 2> "$DIR/echo.err" & E=$!
        wait_file "$DIR/first"; echo first=$?
        kill -STOP $E
        wait_line "$DIR/sim.log" "remote_participant_lost"; echo lost=$?
        kill -CONT $E
        N0=$(lines)
        R=1
        for _ in $(seq 1200); do
            [ "$(lines)" -ge $((N0 + 25)) ] && { R=0; break; }
            sleep 0.05
        done
        echo resumed=$R
        echo "before=$N0 after=$(lines)"
        kill $E 2>/dev/null; wait $E
        stop $S sim
        "#,
    );
    let ctx = || {
        let sim = std::fs::read_to_string(dir.path().join("sim.log")).unwrap_or_default();
        let dds: Vec<&str> = sim
            .lines()
            .filter(|l| ["participant", "rt/profile"].iter().any(|k| l.contains(k)))
            .collect();
        format!(
            "{}
{}
--- sim.log: participant and /profile lines ---
{}",
            describe(&out),
            logs(dir.path()),
            dds.join("\n")
        )
    };
    assert_eq!(rc(&out, "first"), 0, "{}", ctx());
    assert_eq!(rc(&out, "lost"), 0, "the lease did not run out\n{}", ctx());
    assert_eq!(
        rc(&out, "resumed"),
        0,
        "no /profile after the return\n{}",
        ctx()
    );
    assert_eq!(rc(&out, "sim"), 0, "{}", ctx());
    let sim = std::fs::read_to_string(dir.path().join("sim.log")).unwrap();
    let matches = sim
        .lines()
        .filter(|l| l.contains("Matched new remote reader on topic=\"rt/profile\""))
        .count();
    assert!(
        matches >= 2,
        "the echo's reader matched {matches} times\n{}",
        ctx()
    );
}

/// What broke (issue 16, item 9): a parameter call to a live node now and then got no
/// reply (1 of 100 fresh `heapflow param` clients under load here, 4 of 92 in the
/// issue's probe). A client learns of the service's endpoints before the service has
/// learnt of all of the client's, so a request can arrive before the service's reply
/// writer has matched the client's reply reader; the reply, written at once on a
/// volatile writer, was then lost. The services now wait (up to 2 s) for that reader.
/// Here Cyclone DDS clients of both framings make their reply reader only 0.3 s after
/// sending their one request (never resent): each gets its reply.
#[test]
fn a_parameter_reply_waits_for_the_clients_reply_reader() {
    let dir = ScratchDir::new("ros_param_late_reader");
    let out = run_in_netns(
        dir.path(),
        r#"
        "$HEAPFLOW" analysis-node > "$DIR/analysis.log" 2>&1 & A=$!
        wait_line "$DIR/analysis.log" "Ctrl-C to stop"
        for f in basic cyclone; do
            peer param-get heapflow_analysis fit_interval_s --framing $f --late-reader 0.3 \
                --retry 100 --timeout 10 --summary "$DIR/$f.json" > /dev/null
            echo $f=$?
        done
        stop $A analysis
        "#,
    );
    let ctx = || format!("{}\n{}", describe(&out), logs(dir.path()));
    for name in ["basic", "cyclone", "analysis"] {
        assert_eq!(rc(&out, name), 0, "{name}\n{}", ctx());
    }
    for f in ["basic", "cyclone"] {
        let s = read_json(&dir.path().join(format!("{f}.json")), &out);
        assert_eq!(s["replied"], true, "{f}: {s}");
        assert_eq!(s["requests_sent"], 1, "{f}: {s}");
        assert_eq!(s["value"], 0.5, "{f}: {s}");
    }
}
