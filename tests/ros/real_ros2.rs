//! heapflow judged by a real ROS 2 stack: rclpy (ROS 2 Jazzy) on rmw_fastrtps_cpp, the
//! default RMW, from the PyPI wheels, with `heapflow_msgs` colcon built from `msg/`
//! (tests/common/ros2.rs; the first run builds it, several minutes, then it is cached in
//! the target dir). tests/peers/ros2_real/judge.py does what a ROS 2 user's tools do.
//!
//! Every test runs inside its own loopback-only network namespace (tests/common/netns.rs).

use crate::common;
use crate::common::netns::netns_script_without_peer;
use crate::common::ros2::ros2_env;
use crate::common::{ScratchDir, describe};
use heapflow::BagReader;
use heapflow::io::msgs::{
    Clock, FlowEstimate, NdtFit, PointCloud2, ProfileScan, RosMessage, ShearBand, VelocityProfile,
    VibrationState,
};
use heapflow::io::type_hash;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Output;
use std::time::Duration;

/// The hard limit of one namespace script; only reached when something hangs.
const SCRIPT_LIMIT: Duration = Duration::from_secs(240);

/// Runs `script` in a fresh namespace with the ROS 2 env sourced, `DIR` = `dir`, and
/// `judge ARGS` running judge.py.
fn run_ros2(dir: &Path, script: &str) -> Output {
    let env = ros2_env();
    netns_script_without_peer(
        &format!(
            "source \"$ROS2_ENV\"\n\
             judge() {{ python \"$REPO/tests/peers/ros2_real/judge.py\" \"$@\"; }}\n\
             wait_file() {{ for _ in $(seq 1200); do [ -e \"$1\" ] && return 0; sleep 0.05; done; \
             echo \"waited 60 s for $1\" >&2; return 1; }}\n{script}"
        ),
        SCRIPT_LIMIT,
        &[
            ("DIR", dir.to_str().expect("a UTF-8 scratch path")),
            ("ROS2_ENV", env.to_str().expect("a UTF-8 env path")),
        ],
    )
}

fn read_json(path: &Path, out: &Output) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| {
        panic!(
            "no result {} ({e})\n{}\n{}",
            path.display(),
            describe(out),
            logs(path.parent().unwrap())
        )
    });
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}\n{text}", path.display()))
}

/// The `*.log` files in `dir`, for failure messages.
/// Asserts that the script printed `NAME=0` for each of `names` (each step it ran
/// succeeded), showing the output and the logs in `d` otherwise.
fn expect_ok(out: &Output, d: &Path, names: &[&str]) {
    let text = String::from_utf8_lossy(&out.stdout);
    for n in names {
        assert!(
            text.contains(&format!("{n}=0")),
            "{n}: {}\n{}",
            describe(out),
            logs(d)
        );
    }
}

fn logs(dir: &Path) -> String {
    let mut s = String::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.extension().is_some_and(|x| x == "log") {
            s += &format!(
                "--- {} ---\n{}\n",
                p.display(),
                std::fs::read_to_string(&p).unwrap_or_default()
            );
        }
    }
    s
}

/// Messages per topic in a bag.
fn bag_counts(bag: &Path) -> BTreeMap<String, u64> {
    bag_log_times(bag)
        .into_iter()
        .map(|(t, v)| (t, v.len() as u64))
        .collect()
}

/// The log times [ns] of each topic's messages (heapflow's: the messages' stamps).
fn bag_log_times(bag: &Path) -> BTreeMap<String, Vec<u64>> {
    let r = BagReader::open(bag).unwrap_or_else(|e| panic!("{}: {e}", bag.display()));
    let mut m: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for msg in r.messages() {
        let msg = msg.unwrap();
        m.entry(msg.topic).or_default().push(msg.log_time_ns);
    }
    m
}

/// heapflow's hash for each type it publishes, by ROS type name.
fn heapflow_hashes() -> BTreeMap<&'static str, String> {
    fn h<T: RosMessage>() -> (&'static str, String) {
        (T::TYPE_NAME, type_hash::of::<T>())
    }
    BTreeMap::from([
        h::<Clock>(),
        h::<PointCloud2>(),
        h::<ProfileScan>(),
        h::<VibrationState>(),
        h::<FlowEstimate>(),
        h::<NdtFit>(),
        h::<VelocityProfile>(),
        h::<ShearBand>(),
    ])
}

/// `heapflow launch` (simulation, analysis, recorder) as rclpy sees it: the three nodes,
/// every topic with one type (/clock: rosgraph_msgs/Clock only), the parameter services,
/// heapflow's endpoints announcing the type hashes of rclpy's own (colcon-built) types,
/// every /profile, /vibration, /clock and /flow message the bag holds also received by
/// rclpy, and a parameter set from rclpy taking effect on /vibration.
#[test]
fn rclpy_sees_the_launch_graph_and_every_message() {
    let dir = ScratchDir::new("real_ros2_launch");
    let d = dir.path();
    let out = run_ros2(
        d,
        r#"judge watch --out "$DIR/watch.json" --ready "$DIR/ready" --stop "$DIR/stop" \
            --nodes heapflow_sim,heapflow_analysis,heapflow_recorder \
            --set heapflow_sim vibration.amplitude_mm 0.05 \
            /profile=heapflow_msgs/msg/ProfileScan /vibration=heapflow_msgs/msg/VibrationState \
            /clock=rosgraph_msgs/msg/Clock /flow=heapflow_msgs/msg/FlowEstimate \
            > "$DIR/judge.log" 2>&1 &
        J=$!
        wait_file "$DIR/ready"
        "$HEAPFLOW" launch "$REPO/launch_configs/default.yaml" --duration 4.0 --realtime \
            --bag-dir "$DIR/bag" --quiet > "$DIR/launch.log" 2>&1
        echo launch=$?
        touch "$DIR/stop"; wait $J; echo judge=$?"#,
    );
    expect_ok(&out, d, &["launch", "judge"]);
    let w = read_json(&d.join("watch.json"), &out);
    let g = &w["graph"];
    assert!(
        g.is_object(),
        "rclpy never saw the three nodes at once:\n{w:#}"
    );

    // Nodes and services.
    let nodes: Vec<&str> = g["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    for n in ["heapflow_sim", "heapflow_analysis", "heapflow_recorder"] {
        assert!(nodes.contains(&n), "{n} missing from {nodes:?}");
        for s in [
            "describe_parameters",
            "get_parameter_types",
            "get_parameters",
            "list_parameters",
            "set_parameters",
            "set_parameters_atomically",
        ] {
            let name = format!("/{n}/{s}");
            assert!(
                g["services"].get(&name).is_some(),
                "service {name} missing:\n{:#}",
                g["services"]
            );
        }
    }
    // The parameter services' request and reply endpoints announce the hashes of the
    // request and response messages (`rcl_interfaces/srv/T_Request`, `_Response`), as
    // rclpy's own node's do.
    let judge = nodes
        .iter()
        .find(|n| n.starts_with("judge_"))
        .expect("rclpy's node in the graph");
    let sides = ["request_readers", "reply_writers"];
    for s in [
        "describe_parameters",
        "get_parameter_types",
        "get_parameters",
        "list_parameters",
        "set_parameters",
        "set_parameters_atomically",
    ] {
        for side in sides {
            let hashes = |node: &str| -> Vec<String> {
                g["service_endpoints"][format!("/{node}/{s}")][side]
                    .as_array()
                    .cloned()
                    .unwrap_or_default()
                    .iter()
                    .map(|x| x["hash"].as_str().unwrap_or_default().to_string())
                    .collect()
            };
            let want = hashes(judge);
            assert!(
                want.len() == 1 && want[0].starts_with("RIHS01_"),
                "rclpy's {s} {side}: {want:?}"
            );
            for n in ["heapflow_sim", "heapflow_analysis", "heapflow_recorder"] {
                let got = hashes(n);
                // The rmw_fastrtps framing's and the rmw_cyclonedds framing's endpoints.
                assert!(!got.is_empty(), "/{n}/{s} {side}: none");
                for h in &got {
                    assert_eq!(h, &want[0], "/{n}/{s} {side}: {got:?}, rclpy's {want:?}");
                }
            }
        }
    }

    // One type per topic; /clock is rosgraph_msgs/Clock (no builtin_interfaces/Time).
    for (topic, types) in g["topics"].as_object().unwrap() {
        assert_eq!(
            types.as_array().unwrap().len(),
            1,
            "{topic} has several types: {types}"
        );
    }
    assert_eq!(
        g["topics"]["/clock"],
        serde_json::json!(["rosgraph_msgs/msg/Clock"])
    );

    // Every endpoint of a heapflow node announces a type hash, heapflow's own computed
    // from its definitions; on the topics where rclpy has an endpoint of its own (the
    // colcon-built heapflow_msgs, the wheels' standard types) it is rclpy's hash.
    let ours = heapflow_hashes();
    let endpoints = |topic: &str| -> Vec<Value> {
        ["publishers", "subscriptions"]
            .iter()
            .flat_map(|k| g[k][topic].as_array().cloned().unwrap_or_default())
            .collect()
    };
    let node_of = |e: &Value| e["node"].as_str().unwrap().to_string();
    let mut compared = 0;
    for topic in g["topics"].as_object().unwrap().keys() {
        let eps = endpoints(topic);
        let judge = eps.iter().find(|e| node_of(e).starts_with("judge_"));
        for e in eps.iter().filter(|e| node_of(e).starts_with("heapflow_")) {
            let hash = e["hash"].as_str().unwrap();
            assert!(hash.starts_with("RIHS01_"), "{topic}: {e}");
            if let Some(want) = ours.get(e["type"].as_str().unwrap()) {
                assert_eq!(hash, want, "{topic}: {e}");
            }
            if let Some(j) = judge {
                assert_eq!(e["hash"], j["hash"], "{topic}: heapflow {e}, rclpy {j}");
                compared += 1;
            }
        }
    }
    for topic in [
        "/profile",
        "/vibration",
        "/clock",
        "/flow",
        "/rosout",
        "/parameter_events",
    ] {
        assert!(
            endpoints(topic)
                .iter()
                .any(|e| node_of(e).starts_with("judge_")),
            "rclpy's own {topic} endpoint not in the graph"
        );
    }
    assert!(
        compared >= 6,
        "heapflow endpoints compared with rclpy's: {compared}"
    );

    // rclpy received every message the recorder wrote from its first one on. The
    // simulation waits for its in-process readers only (a cached pile makes that
    // immediate), so rclpy's readers may match a few messages late: within the
    // ramp's first 0.25 s, or it is a discovery fault.
    let times = bag_log_times(&common::bag_in(&d.join("bag")));
    let counts = bag_counts(&common::bag_in(&d.join("bag")));
    for topic in ["/profile", "/vibration", "/clock", "/flow"] {
        let first = w["topics"][topic]["first"]
            .as_f64()
            .unwrap_or_else(|| panic!("rclpy received no {topic}\n{w:#}"));
        assert!(first < 0.25, "{topic}: rclpy's first message at {first} s");
        let first_ns = (first * 1e9).round() as u64;
        let want = times[topic]
            .iter()
            .filter(|&&t| t + 500 >= first_ns)
            .count() as u64;
        assert!(want > 0, "{topic}: none of {} in the bag", counts[topic]);
        assert_eq!(
            w["topics"][topic]["count"].as_u64(),
            Some(want),
            "{topic}: rclpy vs the bag (from {first} s on)\n{w:#}"
        );
    }
    // 4.0 s after the 0.25 s ramp at 50 Hz, the first at 0.
    assert_eq!(
        counts["/profile"],
        (4.25e9 as u64) / common::PROFILE_NS + 1,
        "{counts:?}"
    );

    // The amplitude set from rclpy reached the running simulation.
    let set = &w["set"];
    assert_eq!(set["successful"], true, "{set}");
    assert_eq!(set["double"].as_f64(), Some(0.05), "{set}");
    let last_a = w["topics"]["/vibration"]["last_msg"]["amplitude"]
        .as_f64()
        .unwrap();
    assert!(
        (last_a - 0.05e-3).abs() < 1e-12,
        "last /vibration amplitude {last_a} m, set 0.05 mm"
    );
}

/// rclpy drives `heapflow analysis-node` on simulated time: it sets `use_sim_time`, the
/// node's /clock reader matches rclpy's rosgraph_msgs/Clock writer and the node's time
/// follows it (the stamp of its next /parameter_events), and the ProfileScans rclpy
/// publishes come back as /flow with their stamps and slope.
#[test]
fn analysis_node_follows_a_fast_dds_clock_and_returns_flow() {
    let dir = ScratchDir::new("real_ros2_sim_time");
    let d = dir.path();
    let out = run_ros2(
        d,
        r#""$HEAPFLOW" analysis-node > "$DIR/analysis.log" 2>&1 &
        A=$!
        judge sim-time --out "$DIR/sim_time.json" > "$DIR/judge.log" 2>&1
        echo judge=$?
        kill -INT $A; wait $A; echo analysis=$?"#,
    );
    expect_ok(&out, d, &["judge", "analysis"]);
    let r = read_json(&d.join("sim_time.json"), &out);
    assert_eq!(r["set_on"]["successful"], true, "{r:#}");
    assert_eq!(r["set_on"]["bool"], true, "{r:#}");
    assert!(r["clock_subscribers"].as_u64() >= Some(1), "{r:#}");
    // The node's /clock reader is its own, and announces rclpy's Clock hash.
    let eps = r["clock_endpoints"].as_array().unwrap();
    let reader = eps
        .iter()
        .find(|e| e["node"] == "heapflow_analysis" && e["kind"] == "sub")
        .unwrap_or_else(|| panic!("no /clock reader of heapflow_analysis: {eps:?}"));
    let writer = eps.iter().find(|e| e["kind"] == "pub").unwrap();
    assert_eq!(reader["type"], "rosgraph_msgs/msg/Clock", "{reader}");
    assert_eq!(reader["hash"], writer["hash"], "{eps:?}");
    // The first event (use_sim_time turned on) has no /clock yet: 0; the second is
    // stamped with the simulated time rclpy published.
    let events: Vec<f64> = r["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(events.len(), 2, "{r:#}");
    assert!((events[1] - 1000.25).abs() < 1e-6, "{events:?}");

    let sent = r["profiles_sent"].as_u64().unwrap();
    let log = std::fs::read_to_string(d.join("analysis.log")).unwrap();
    assert!(
        log.contains(&format!(
            "received {sent} profiles, analysed {sent} (0 refused)"
        )),
        "{log}"
    );
    let flows = r["flows"].as_array().unwrap();
    assert!(!flows.is_empty(), "no /flow came back:\n{r:#}\n{log}");
    for f in flows {
        let t = f["stamp"].as_f64().unwrap();
        let k = (t - 1000.25) / 0.02;
        assert!(
            (k - k.round()).abs() < 1e-3 && (0.0..sent as f64).contains(&k.round()),
            "a /flow stamp {t} that is no profile's"
        );
        for s in f["slope"].as_array().unwrap() {
            let s = s.as_f64().unwrap();
            assert!((s + 0.5).abs() < 0.01, "slope {s} of a -0.5 ramp");
        }
    }
}

/// RIHS01 hashes: heapflow's, from its embedded definitions (and, for rcl_interfaces/Log,
/// from the wheels' .msg files as `heapflow record --topic` finds them), equal those the
/// endpoints of rclpy announce and the installed type descriptions hold.
#[test]
fn type_hashes_equal_the_ones_rclpy_announces() {
    let dir = ScratchDir::new("real_ros2_hashes");
    let d = dir.path();
    let ours = heapflow_hashes();
    let types: Vec<&str> = ours
        .keys()
        .copied()
        .chain(["rcl_interfaces/msg/Log"])
        .collect();
    let out = run_ros2(
        d,
        &format!(
            "judge hashes --out \"$DIR/hashes.json\" {} > \"$DIR/judge.log\" 2>&1; echo judge=$?\n\
             echo \"prefix=$AMENT_PREFIX_PATH\"",
            types.join(" ")
        ),
    );
    expect_ok(&out, d, &["judge"]);
    let text = String::from_utf8_lossy(&out.stdout);
    let r = read_json(&d.join("hashes.json"), &out);
    let prefixes: Vec<std::path::PathBuf> = text
        .lines()
        .find_map(|l| l.strip_prefix("prefix="))
        .unwrap()
        .split(':')
        .map(|p| Path::new(p).join("share"))
        .collect();
    let resolver = heapflow::ros::foreign::MsgResolver::new(&prefixes);
    let log_def = resolver
        .full_definition("rcl_interfaces/msg/Log")
        .expect("Log.msg in the wheels' share/");
    let mut all = ours.clone();
    all.insert(
        "rcl_interfaces/msg/Log",
        type_hash::rihs01("rcl_interfaces/msg/Log", &log_def).unwrap(),
    );
    for (ty, want) in &all {
        assert_eq!(
            r[ty]["installed"].as_str(),
            Some(want.as_str()),
            "{ty}: installed type description\n{r:#}"
        );
        assert_eq!(
            r[ty]["endpoint"],
            serde_json::json!([want]),
            "{ty}: rclpy's endpoint\n{r:#}"
        );
    }
}

/// `heapflow record --topic` of a sensor_msgs type that only rclpy publishes: the schema
/// comes from the wheels' share/ .msg files, every message is recorded, the bag's
/// `type_description_hash` is the hash rclpy announces, and third-party readers (rosbags,
/// mcap) decode the bag.
#[test]
fn record_topic_of_an_rclpy_sensor_msgs_type() {
    let dir = ScratchDir::new("real_ros2_record");
    let d = dir.path();
    let out = run_ros2(
        d,
        r#""$HEAPFLOW" record --bag-dir "$DIR/bag" --topic /temperature:sensor_msgs/msg/Temperature \
            > "$DIR/record.log" 2>&1 &
        R=$!
        judge publish /temperature --count 40 --out "$DIR/publish.json" > "$DIR/judge.log" 2>&1
        echo judge=$?
        kill -INT $R; wait $R; echo record=$?"#,
    );
    expect_ok(&out, d, &["judge", "record"]);
    let p = read_json(&d.join("publish.json"), &out);
    assert_eq!(p["sent"], 40, "{p}");
    let bag = common::bag_in(&d.join("bag"));
    assert_eq!(
        bag_counts(&bag).get("/temperature"),
        Some(&40),
        "{}",
        logs(d)
    );
    let meta = std::fs::read_to_string(bag.join("metadata.yaml")).unwrap();
    let rclpy_hash = p["hash"][0].as_str().unwrap();
    assert!(rclpy_hash.starts_with("RIHS01_"), "{p}");
    assert!(
        meta.contains(&format!("type_description_hash: {rclpy_hash}")),
        "metadata.yaml lacks rclpy's hash {rclpy_hash}:\n{meta}"
    );
    let (v, printed) = common::bag_readers_agree(&bag, &d.join("readers.json"));
    assert_eq!(
        v["topics"]["/temperature"]["rosbags"]["count"], 40,
        "{printed}"
    );
}

/// launch_configs/default.yaml with 10 % dropouts (pixels without a return, to be left
/// out of /profile/points) and `profiler.points` as given, written to `dir/NAME`.
fn points_scene(dir: &Path, name: &str, points: bool) -> std::path::PathBuf {
    const LINE: &str = "profiler: {pixels: 800, pitch_um: 50.0, rate_hz: 50.0, noise_um: 0.0}";
    let text = std::fs::read_to_string(common::launch_config("default.yaml")).unwrap();
    assert!(text.contains(LINE), "default.yaml changed:\n{text}");
    let path = dir.join(name);
    let line = format!(
        "profiler: {{pixels: 800, pitch_um: 50.0, rate_hz: 50.0, noise_um: 0.0, \
         dropout_prob: 0.1, points: {points}}}"
    );
    std::fs::write(&path, text.replace(LINE, &line)).unwrap();
    path
}

/// The sim node's closing line: (profiles, profile point clouds) it published.
fn published_profiles(log: &str) -> (u64, Option<u64>) {
    let line = log
        .lines()
        .find(|l| l.contains("published") && l.contains("profiles,"))
        .unwrap_or_else(|| panic!("no `published` line in the sim node's log:\n{log}"));
    let count = |after: &str| -> Option<u64> {
        let head = line.split(after).next()?;
        head.rsplit(|c: char| !c.is_ascii_digit())
            .find(|w| !w.is_empty())?
            .parse()
            .ok()
    };
    let profiles = count(" profiles,").unwrap();
    (
        profiles,
        line.contains(" profile point clouds")
            .then(|| count(" profile point clouds").unwrap()),
    )
}

/// `profiler.points` on: rclpy receives /profile/points (sensor_msgs/PointCloud2, as RViz2
/// and Foxglove subscribe to it) from `heapflow sim-node --realtime`, every cloud published
/// since its first, each equal to the /profile scan of its stamp reduced to the pixels with
/// a return; the topic has one type and heapflow_sim's publisher announces rclpy's hash.
#[test]
fn rclpy_receives_profile_points_from_the_sim_node() {
    let dir = ScratchDir::new("real_ros2_points");
    let d = dir.path();
    points_scene(d, "on.yaml", true);
    let out = run_ros2(
        d,
        r#"judge watch --out "$DIR/watch.json" --ready "$DIR/ready" --stop "$DIR/stop" \
            --nodes heapflow_sim --points /profile=/profile/points \
            /profile=heapflow_msgs/msg/ProfileScan /profile/points=sensor_msgs/msg/PointCloud2 \
            > "$DIR/judge.log" 2>&1 &
        J=$!
        wait_file "$DIR/ready"
        "$HEAPFLOW" sim-node "$DIR/on.yaml" --duration 2.0 --realtime > "$DIR/sim.log" 2>&1
        echo sim=$?
        touch "$DIR/stop"; wait $J; echo judge=$?"#,
    );
    expect_ok(&out, d, &["sim", "judge"]);
    let w = read_json(&d.join("watch.json"), &out);
    let g = &w["graph"];
    assert!(g.is_object(), "rclpy never saw heapflow_sim:\n{w:#}");
    assert_eq!(
        g["topics"]["/profile/points"],
        serde_json::json!([PointCloud2::TYPE_NAME]),
        "{:#}",
        g["topics"]
    );
    let publishers = g["publishers"]["/profile/points"].as_array().unwrap();
    let ours = publishers
        .iter()
        .find(|e| e["node"] == "heapflow_sim")
        .unwrap_or_else(|| panic!("no heapflow_sim publisher: {publishers:?}"));
    let hash = type_hash::of::<PointCloud2>();
    assert_eq!(ours["hash"].as_str(), Some(hash.as_str()), "{ours}");
    let rclpy = &g["subscriptions"]["/profile/points"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["node"].as_str().unwrap().starts_with("judge_"))
        .cloned()
        .expect("rclpy's own /profile/points reader");
    assert_eq!(rclpy["hash"], ours["hash"], "rclpy's hash");

    // Every message published from rclpy's first on, on both topics: 50 Hz from t = 0.
    let log = std::fs::read_to_string(d.join("sim.log")).unwrap();
    let (profiles, clouds) = published_profiles(&log);
    assert_eq!(clouds, Some(profiles), "{log}");
    // 2.0 s after the 0.25 s ramp at 50 Hz, the first at 0.
    assert_eq!(profiles, 2_250_000_000 / common::PROFILE_NS + 1, "{log}");
    for topic in ["/profile", "/profile/points"] {
        let first = w["topics"][topic]["first"]
            .as_f64()
            .unwrap_or_else(|| panic!("rclpy received no {topic}\n{w:#}"));
        let skipped = (first * 1e9 / common::PROFILE_NS as f64).round() as u64;
        assert_eq!(
            w["topics"][topic]["count"].as_u64(),
            Some(profiles - skipped),
            "{topic}: rclpy's count from its first message at {first} s\n{log}"
        );
    }
    let p = &w["points"];
    let received = w["topics"]["/profile/points"]["count"].as_u64().unwrap();
    assert_eq!(p["mismatches"], serde_json::json!([]), "{p:#}");
    assert_eq!(p["compared"].as_u64(), Some(received), "{p:#}");
    assert_eq!(p["equal"], p["compared"], "{p:#}");
    assert_eq!(p["clouds_without_scan"], 0, "{p:#}");
    assert_eq!(p["scans_without_cloud"], 0, "{p:#}");
    assert!(
        p["points"].as_u64() > Some(0) && p["left_out"].as_u64() > Some(0),
        "{p:#}"
    );
    eprintln!(
        "rclpy: {received} of {profiles} /profile/points from t = {} s, each its scan's: {} \
         points, {} pixels left out",
        w["topics"]["/profile/points"]["first"], p["points"], p["left_out"]
    );
}

/// `profiler.points` off (the default): rclpy sees heapflow_sim's /profile but no
/// /profile/points topic at all.
#[test]
fn no_profile_points_on_the_graph_when_off() {
    let dir = ScratchDir::new("real_ros2_points_off");
    let d = dir.path();
    points_scene(d, "off.yaml", false);
    let out = run_ros2(
        d,
        r#"judge watch --out "$DIR/watch.json" --ready "$DIR/ready" --stop "$DIR/stop" \
            --nodes heapflow_sim /profile=heapflow_msgs/msg/ProfileScan > "$DIR/judge.log" 2>&1 &
        J=$!
        wait_file "$DIR/ready"
        "$HEAPFLOW" sim-node "$DIR/off.yaml" --duration 2.0 --realtime > "$DIR/sim.log" 2>&1
        echo sim=$?
        touch "$DIR/stop"; wait $J; echo judge=$?"#,
    );
    expect_ok(&out, d, &["sim", "judge"]);
    let w = read_json(&d.join("watch.json"), &out);
    let topics = &w["graph"]["topics"];
    let publishers = w["graph"]["publishers"]["/profile"].as_array().unwrap();
    assert!(
        publishers.iter().any(|e| e["node"] == "heapflow_sim"),
        "the graph was seen without heapflow_sim's /profile: {publishers:?}"
    );
    assert!(
        topics.get("/profile/points").is_none(),
        "/profile/points on the graph with profiler.points off:\n{topics:#}"
    );
    let log = std::fs::read_to_string(d.join("sim.log")).unwrap();
    assert_eq!(published_profiles(&log).1, None, "{log}");
    assert!(w["topics"]["/profile"]["count"].as_u64() > Some(0), "{w:#}");
}
