//! What docs/ros.md claims of `heapflow launch`'s bags, checked: the recorded bag holds
//! the same messages, byte for byte, as `heapflow sim` writes for the same scene (plus
//! the analysis topics), and SIGTERM mid-run still leaves a complete, finalized bag
//! that a third-party reader opens. Every launch runs in a loopback-only namespace.

use crate::common;
use crate::common::netns::netns_script_with_env;
use crate::common::{ScratchDir, describe};
use heapflow::BagReader;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

/// Per topic, the messages in order: (log time [ns], CDR bytes).
fn messages(bag: &Path) -> BTreeMap<String, Vec<(u64, Vec<u8>)>> {
    let r = BagReader::open(bag).unwrap_or_else(|e| panic!("{}: {e}", bag.display()));
    let mut m: BTreeMap<String, Vec<(u64, Vec<u8>)>> = BTreeMap::new();
    for msg in r.messages() {
        let msg = msg.unwrap();
        m.entry(msg.topic)
            .or_default()
            .push((msg.log_time_ns, msg.data));
    }
    m
}

#[test]
fn a_launch_bag_holds_the_messages_of_heapflow_sim_byte_for_byte() {
    let dir = ScratchDir::new("launch_vs_sim");
    let d = dir.path();
    let out = netns_script_with_env(
        r#""$HEAPFLOW" launch "$REPO/launch_configs/default.yaml" --bag-dir "$DIR/launch" \
            --duration 0.3 --quiet > "$DIR/launch.log" 2>&1; echo launch=$?"#,
        Duration::from_secs(240),
        &[("DIR", d.to_str().unwrap())],
    );
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("launch=0"),
        "{}\n{}",
        describe(&out),
        std::fs::read_to_string(d.join("launch.log")).unwrap_or_default()
    );
    let (ok, _, err) = common::heapflow(
        "sim",
        &[
            common::launch_config("default.yaml").to_str().unwrap(),
            "--duration",
            "0.3",
            "--quiet",
            "--out",
            d.join("sim").to_str().unwrap(),
        ],
    );
    assert!(ok, "{err}");
    let launched = messages(&common::bag_in(&d.join("launch")));
    let simulated = messages(&d.join("sim"));
    assert_eq!(
        simulated.keys().collect::<Vec<_>>(),
        ["/clock", "/profile", "/velocity_profile", "/vibration"]
    );
    for (topic, want) in &simulated {
        let got = launched
            .get(topic)
            .unwrap_or_else(|| panic!("{topic} missing from the launch bag"));
        assert_eq!(got.len(), want.len(), "{topic}: message count");
        for (k, (g, w)) in got.iter().zip(want).enumerate() {
            assert!(
                g == w,
                "{topic}: message {k} differs (log times {} / {})",
                g.0,
                w.0
            );
        }
    }
    let extra: Vec<&String> = launched
        .keys()
        .filter(|t| !simulated.contains_key(*t))
        .collect();
    assert_eq!(
        extra,
        ["/flow", "/ndt_fit", "/shear_band"],
        "the analysis topics"
    );
}

/// SIGTERM once the launch publishes (a Cyclone DDS echo has had 5 profiles): exit 0,
/// and a finalized bag that rosbags and mcap open, with metadata.yaml's counts equal to
/// what they read, the profiles up to the stop included.
#[test]
fn sigterm_mid_run_leaves_a_complete_finalized_bag() {
    let dir = ScratchDir::new("launch_sigterm");
    let d = dir.path();
    let out = netns_script_with_env(
        r#"
        "$HEAPFLOW" launch "$REPO/launch_configs/default.yaml" --bag-dir "$DIR/bag" \
            --duration 3600 > "$DIR/launch.log" 2>&1 & L=$!
        "$PEER_PY" "$REPO/tests/peers/ros2_peer.py" echo /profile \
            heapflow_msgs/msg/ProfileScan --count 5 --timeout 120 > /dev/null; echo echo=$?
        kill -TERM $L; wait $L; echo launch=$?
        "#,
        Duration::from_secs(240),
        &[("DIR", d.to_str().unwrap())],
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let log = std::fs::read_to_string(d.join("launch.log")).unwrap_or_default();
    assert!(
        text.contains("echo=0") && text.contains("launch=0"),
        "{}\n{log}",
        describe(&out)
    );
    let bag = common::bag_in(&d.join("bag"));
    let (v, printed) = common::bag_readers_agree(&bag, &d.join("readers.json"));
    let profiles = v["topics"]["/profile"]["mcap"]["count"].as_u64().unwrap();
    assert!(profiles >= 5, "{profiles} profiles\n{printed}");
    // A /flow for every profile recorded: the analysis was drained too.
    assert_eq!(
        v["topics"]["/flow"]["mcap"]["count"].as_u64(),
        Some(profiles),
        "{printed}\n{log}"
    );
}
