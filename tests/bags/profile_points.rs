//! `profiler.points`: every scan also as sensor_msgs/PointCloud2 on /profile/points.
//! Judged by the third-party readers (tests/peers/bag_readers.py `--every-scan`, rosbags
//! and mcap decoding from the bag's embedded schemas): every cloud holds exactly its
//! scan's pixels with a return, at x = x_min + p x_increment, y = 0, z = the height, in
//! bags of `heapflow sim` and of `heapflow launch`. Off (the default), the topic is
//! absent and the other topics' messages are byte for byte those of a run with it on.

use crate::common;
use crate::common::netns::netns_script_with_env;
use crate::common::{ScratchDir, describe};
use heapflow::BagReader;
use heapflow::io::msgs::{PointCloud2, PointField, RosMessage};
use heapflow::io::type_hash;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The default launch file's profiler line, and the same with 10 % dropouts (NaN
/// pixels to be left out) and /profile/points on.
const PROFILER_LINE: &str = "profiler: {pixels: 800, pitch_um: 50.0, rate_hz: 50.0, noise_um: 0.0}";
const POINTS_LINE: &str = "profiler: {pixels: 800, pitch_um: 50.0, rate_hz: 50.0, noise_um: 0.0, \
                           dropout_prob: 0.1, points: true}";

/// launch_configs/default.yaml (a 2D pile of R = 10 mm, 800 px of which those past the
/// disk have no return) with dropouts, /profile/points `on` or not, written into `dir`.
fn scene_file(dir: &Path, on: bool) -> PathBuf {
    let text = std::fs::read_to_string(common::launch_config("default.yaml")).unwrap();
    assert!(
        text.contains(PROFILER_LINE),
        "default.yaml changed:\n{text}"
    );
    let line = if on {
        POINTS_LINE.to_string()
    } else {
        POINTS_LINE.replace("points: true", "points: false")
    };
    let path = dir.join(if on { "on.yaml" } else { "off.yaml" });
    std::fs::write(&path, text.replace(PROFILER_LINE, &line)).unwrap();
    path
}

/// `heapflow sim SCENE --duration 0.3 --out DIR/NAME`; returns the bag.
fn sim(dir: &Path, scene: &Path, name: &str) -> PathBuf {
    let bag = dir.join(name);
    let (ok, _, err) = common::heapflow(
        "sim",
        &[
            scene.to_str().unwrap(),
            "--duration",
            "0.3",
            "--quiet",
            "--out",
            bag.to_str().unwrap(),
        ],
    );
    assert!(ok, "heapflow sim {}: {err}", scene.display());
    bag
}

/// bag_readers.py `--every-scan` on `bag`: both readers must decode every message and
/// agree; returns their summary.
fn readers(bag: &Path, json: &Path) -> Value {
    let out = common::run_peer(
        "bag_readers.py",
        &[
            bag.as_os_str(),
            "--summary".as_ref(),
            json.as_os_str(),
            "--every-scan".as_ref(),
        ],
    );
    let printed = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(json)
        .unwrap_or_else(|e| panic!("bag_readers.py wrote no summary ({e}):\n{printed}"));
    let v: Value = serde_json::from_str(&text).unwrap();
    assert!(
        out.status.success() && v["ok"] == true,
        "third-party readers rejected {}:\n{printed}",
        bag.display()
    );
    v
}

fn bits_list(v: &Value) -> Vec<u32> {
    v.as_array()
        .unwrap_or_else(|| panic!("not a list: {v}"))
        .iter()
        .map(|b| b.as_u64().unwrap() as u32)
        .collect()
}

/// The assertions on one reader's view: each /profile/points message is the scan of
/// the same index and stamp, reduced to its pixels with a return. Returns (scans,
/// points, pixels left out).
fn check_reader(v: &Value, reader: &str) -> (usize, usize, usize) {
    let scans = v["topics"]["/profile"][reader]["every"]
        .as_array()
        .unwrap_or_else(|| panic!("{reader}: no /profile"));
    let clouds = v["topics"]["/profile/points"][reader]["every"]
        .as_array()
        .unwrap_or_else(|| panic!("{reader}: no /profile/points"));
    assert_eq!(
        v["topics"]["/profile/points"]["type"],
        PointCloud2::TYPE_NAME
    );
    assert_eq!(clouds.len(), scans.len(), "{reader}: a cloud per scan");
    let xyz = serde_json::json!([
        {"name": "x", "offset": 0, "datatype": PointField::FLOAT32, "count": 1},
        {"name": "y", "offset": 4, "datatype": PointField::FLOAT32, "count": 1},
        {"name": "z", "offset": 8, "datatype": PointField::FLOAT32, "count": 1},
    ]);
    let (mut points, mut left_out) = (0, 0);
    for (k, (s, c)) in scans.iter().zip(clouds).enumerate() {
        let at = format!("{reader}: scan {k} at {}", s["stamp"]);
        assert_eq!(c["stamp"], s["stamp"], "{at}");
        assert_eq!(s["frame_id"], "profiler", "{at}");
        assert_eq!(c["frame_id"], "profiler", "{at}");
        assert_eq!(c["fields"], xyz, "{at}");
        assert_eq!(
            (
                &c["height"],
                &c["point_step"],
                &c["is_dense"],
                &c["is_bigendian"]
            ),
            (
                &Value::from(1),
                &Value::from(12),
                &Value::from(true),
                &Value::from(false)
            ),
            "{at}"
        );
        let x_min = f32::from_bits(s["x_min_bits"].as_u64().unwrap() as u32);
        let dx = f32::from_bits(s["x_increment_bits"].as_u64().unwrap() as u32);
        let mut want = (Vec::new(), Vec::new());
        let heights = bits_list(&s["heights_bits"]);
        for (p, h) in heights.iter().enumerate() {
            if f32::from_bits(*h).is_nan() {
                left_out += 1;
                continue;
            }
            // ProfileScan.msg: pixel p lies at x = x_min + p x_increment.
            let x = (f64::from(x_min) + p as f64 * f64::from(dx)) as f32;
            want.0.push(x.to_bits());
            want.1.push(*h);
        }
        let n = want.0.len();
        assert_eq!(c["width"], n, "{at}");
        assert_eq!(c["row_step"], 12 * n, "{at}");
        assert_eq!(bits_list(&c["x_bits"]), want.0, "{at}: x");
        assert_eq!(bits_list(&c["y_bits"]), vec![0u32; n], "{at}: y");
        assert_eq!(bits_list(&c["z_bits"]), want.1, "{at}: z = the heights");
        points += n;
    }
    (scans.len(), points, left_out)
}

/// The bag's `type_description_hash` of `topic` (metadata.yaml).
fn metadata_hash(bag: &Path, topic: &str) -> String {
    let meta = std::fs::read_to_string(bag.join("metadata.yaml")).unwrap();
    let at = meta
        .find(&format!("name: {topic}\n"))
        .unwrap_or_else(|| panic!("{topic} not in metadata.yaml:\n{meta}"));
    let rest = &meta[at..];
    let rest = &rest[rest.find("type_description_hash: ").unwrap()..];
    rest["type_description_hash: ".len()..]
        .lines()
        .next()
        .unwrap()
        .to_string()
}

/// Checks a bag recorded with /profile/points on; returns (scans, points, left out).
fn check_points_bag(bag: &Path, json: &Path) -> (usize, usize, usize) {
    let v = readers(bag, json);
    let r = check_reader(&v, "rosbags");
    assert_eq!(check_reader(&v, "mcap"), r);
    assert_eq!(
        metadata_hash(bag, "/profile/points"),
        type_hash::of::<PointCloud2>()
    );
    r
}

#[test]
fn sim_bag_profile_points_are_each_scans_pixels_with_a_return() {
    let dir = ScratchDir::new("profile_points_sim");
    let d = dir.path();
    let bag = sim(d, &scene_file(d, true), "on");
    let (scans, points, left_out) = check_points_bag(&bag, &d.join("on.json"));
    // 0.25 s ramp + 0.3 s at 50 Hz, the first scan at 0.
    assert_eq!(scans, 28);
    // Pixels past the disk (r > 10 mm) and the dropouts are left out; the rest stay.
    assert!(
        points > 0 && left_out > 0,
        "{points} points, {left_out} left out"
    );
}

#[test]
fn off_no_profile_points_and_the_other_messages_unchanged() {
    let dir = ScratchDir::new("profile_points_off");
    let d = dir.path();
    let on = sim(d, &scene_file(d, true), "on");
    let off = sim(d, &scene_file(d, false), "off");
    // Per topic: (log time [ns], CDR bytes) of each message.
    let messages = |bag: &Path| -> BTreeMap<String, Vec<(u64, Vec<u8>)>> {
        let r = BagReader::open(bag).unwrap();
        let mut m: BTreeMap<String, Vec<(u64, Vec<u8>)>> = BTreeMap::new();
        for msg in r.messages() {
            let msg = msg.unwrap();
            m.entry(msg.topic)
                .or_default()
                .push((msg.log_time_ns, msg.data));
        }
        m
    };
    let mut with = messages(&on);
    let without = messages(&off);
    assert!(
        BagReader::open(&off)
            .unwrap()
            .topics()
            .iter()
            .all(|t| t.name != "/profile/points"),
        "/profile/points in a bag with profiler.points off"
    );
    assert_eq!(with.remove("/profile/points").map(|m| m.len()), Some(28));
    assert_eq!(
        without.keys().collect::<Vec<_>>(),
        ["/clock", "/profile", "/velocity_profile", "/vibration"]
    );
    assert!(with == without, "profiler.points changed other messages");
}

/// `heapflow launch` records /profile/points (the recorder subscribes to it), and each
/// cloud is its scan's pixels with a return, as in a `heapflow sim` bag.
#[test]
fn launch_bag_records_profile_points() {
    let dir = ScratchDir::new("profile_points_launch");
    let d = dir.path();
    scene_file(d, true);
    let out = netns_script_with_env(
        r#""$HEAPFLOW" launch "$DIR/on.yaml" --bag-dir "$DIR/launch" --duration 0.3 \
            --quiet > "$DIR/launch.log" 2>&1; echo launch=$?"#,
        Duration::from_secs(240),
        &[("DIR", d.to_str().unwrap())],
    );
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("launch=0"),
        "{}\n{}",
        describe(&out),
        std::fs::read_to_string(d.join("launch.log")).unwrap_or_default()
    );
    let bag = common::bag_in(&d.join("launch"));
    let (scans, points, left_out) = check_points_bag(&bag, &d.join("launch.json"));
    assert_eq!(scans, 28);
    assert!(
        points > 0 && left_out > 0,
        "{points} points, {left_out} left out"
    );
}
