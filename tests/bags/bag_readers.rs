//! The peer test of heapflow's bags: a bag written by [`BagWriter`] must be read,
//! message for message and value for value, by two third-party readers that know
//! nothing of heapflow (Python `rosbags`, and `mcap` + `mcap-ros2-support`, both
//! decoding from the schemas embedded in the bag). tests/peers/bag_readers.py runs
//! them and reports a JSON summary, on which the assertions here are made.

use crate::common;
use heapflow::io::bag::{BagWriter, Qos};
use heapflow::io::msgs::{
    Clock, GrainPoint, Header, PointCloud2, PointField, ProfileScan, ShearBand, Time,
    VelocityProfile, VibrationState, grains_cloud,
};
use serde_json::Value;
use std::path::Path;

const SCANS: u64 = 50;
const PIXELS: usize = 800;
const SCAN_NS: u64 = 20_000_000; // 50 Hz
const GRAINS: usize = 40;

fn stamp(i: u64) -> Time {
    Time::from_secs_f64(i as f64 * 0.02).unwrap()
}

/// Heights with dropouts (NaN), negatives, tiny and odd values: every bit must survive.
fn heights(i: u64) -> Vec<f32> {
    (0..PIXELS)
        .map(|p| match p % 50 {
            7 => f32::NAN,
            11 => -1.5e-4,
            13 => f32::MIN_POSITIVE,
            _ => (i as f32 + 1.0) * 1e-5 * (p as f32).sqrt() + 0.1f32.powi((p % 5) as i32),
        })
        .collect()
}

fn scan(i: u64) -> ProfileScan {
    let heights = heights(i);
    ProfileScan {
        header: Header {
            stamp: stamp(i),
            frame_id: "profiler".into(),
        },
        x_min: 0.0,
        x_increment: 50e-6,
        scan_time: 0.02,
        time_increment: 0.0,
        z_min: -0.005,
        z_max: 0.035,
        intensities: heights
            .iter()
            .map(|h| if h.is_nan() { 0.0 } else { 0.75 })
            .collect(),
        heights,
    }
}

fn vibration_t(k: u64) -> f64 {
    -1.0 + k as f64 / 3.0
}

fn vibration(k: u64, i: u64) -> VibrationState {
    VibrationState {
        header: Header {
            stamp: stamp(i),
            frame_id: "base".into(),
        },
        t: vibration_t(k),
        amplitude: 1e-4,
        frequency: 60.0,
        gamma: 1.45,
        v_vib: 0.0377,
        ramp: (k as f64 / 4.0).min(1.0),
        displacement: 1e-5 * k as f64,
        velocity: -0.02,
        phase: 1.0,
        grains_on_disk: 1000 - k as u32,
        grains_removed: k as u32,
    }
}

fn grain(j: usize) -> GrainPoint {
    let j32 = j as f32;
    GrainPoint {
        x: 0.001 * j32,
        y: -0.002 * j32,
        z: 0.0005 + 1e-6 * j32,
        vx: 0.01,
        vy: -0.01,
        vz: 0.0,
        diameter: 0.001,
        id: 1_000_000 + j as u32,
    }
}

fn cloud(i: u64) -> PointCloud2 {
    let grains: Vec<GrainPoint> = (0..GRAINS).map(grain).collect();
    grains_cloud(
        Header {
            stamp: stamp(i),
            frame_id: "world".into(),
        },
        &grains,
    )
}

/// A velocity profile with empty (NaN) bins, negative depths and velocities.
fn velocity_profile(i: u64) -> VelocityProfile {
    let (positions, n_bins) = (3usize, 7usize);
    let flat = positions * n_bins;
    VelocityProfile {
        header: Header {
            stamp: stamp(i),
            frame_id: "disk".into(),
        },
        r: vec![0.01, 0.02, 0.03],
        height: vec![0.012, 0.008, 0.0041],
        half_width: 1.25e-3,
        bin_size: 2.5e-4,
        n_bins: n_bins as u32,
        depth: (0..flat)
            .map(|k| ((k % n_bins) as f32 - 1.5) * 2.5e-4)
            .collect(),
        v_t: (0..flat)
            .map(|k| match k % n_bins {
                6 => f32::NAN,
                5 => -1.5e-5,
                j => 4e-3 * (-(j as f32) / 3.0).exp() + i as f32 * 1e-6,
            })
            .collect(),
        occupancy: (0..flat).map(|k| (k % n_bins) as f32 * 0.75).collect(),
        interval: 0.02,
        steps: 3548,
    }
}

fn shear_band(i: u64) -> ShearBand {
    ShearBand {
        header: Header {
            stamp: stamp(i),
            frame_id: "disk".into(),
        },
        r: vec![0.01, 0.02, 0.03],
        slope: vec![0.31, 0.22, 0.12],
        height: vec![0.012, 0.008, 0.0041],
        v_t0: vec![4.1e-3, 2.2e-3, f32::NAN],
        h_s: vec![1.9e-3, 1.1e-3, f32::NAN],
        h_s_over_h: vec![0.158, 0.1375, f32::NAN],
        valid: vec![true, true, false],
        a: 2.41 + i as f64 * 1e-9,
        a_err: 0.07,
        n_points: 2 * (i as u32 + 1),
    }
}

/// Scans every 20 ms from 0, /clock with each, /vibration every 5th and /grains
/// every 25th scan, /velocity_profile and /shear_band with every scan but the first.
/// Returns the written (vibration, grains) counts.
fn write_bag(dir: &Path) -> (u64, u64) {
    let mut w = BagWriter::create(dir).unwrap();
    let profile = w
        .add_topic::<ProfileScan>("/profile", Qos::reliable_volatile(10))
        .unwrap();
    let vib = w
        .add_topic::<VibrationState>("/vibration", Qos::reliable_volatile(10))
        .unwrap();
    let clock = w
        .add_topic::<Clock>("/clock", Qos::best_effort_volatile(1))
        .unwrap();
    let grains = w
        .add_topic::<PointCloud2>("/grains", Qos::reliable_transient_local(1))
        .unwrap();
    let vp = w
        .add_topic::<VelocityProfile>("/velocity_profile", Qos::reliable_volatile(10))
        .unwrap();
    let sb = w
        .add_topic::<ShearBand>("/shear_band", Qos::reliable_volatile(10))
        .unwrap();
    let (mut n_vib, mut n_grains) = (0, 0);
    for i in 0..SCANS {
        let t = i * SCAN_NS;
        assert_eq!(stamp(i), Time::from_nanos(t).unwrap());
        w.write(&clock, t, &Clock { clock: stamp(i) }).unwrap();
        w.write(&profile, t, &scan(i)).unwrap();
        if i % 5 == 0 {
            w.write(&vib, t, &vibration(n_vib, i)).unwrap();
            n_vib += 1;
        }
        if i % 25 == 0 {
            w.write(&grains, t, &cloud(i)).unwrap();
            n_grains += 1;
        }
        if i > 0 {
            w.write(&vp, t, &velocity_profile(i)).unwrap();
            w.write(&sb, t, &shear_band(i)).unwrap();
        }
    }
    let summary = w.finish().unwrap();
    assert_eq!(
        summary.message_count,
        2 * SCANS + n_vib + n_grains + 2 * (SCANS - 1)
    );
    assert_eq!(summary.duration_ns, (SCANS - 1) * SCAN_NS);
    (n_vib, n_grains)
}

/// Runs bag_readers.py on `bag`; returns (exit success, printed output, JSON summary).
fn peer_summary(bag: &Path, json: &Path) -> (bool, String, Value) {
    common::bag_readers(bag, json)
}

fn stamp_json(t: Time) -> Value {
    serde_json::json!([t.sec, t.nanosec])
}

/// The assertions for one reader's view of the bag.
fn check_reader(reader: &str, topics: &Value, n_vib: u64, n_grains: u64) {
    let r = |topic: &str| &topics[topic][reader];
    let last = stamp(SCANS - 1);

    for (topic, count, first, last) in [
        ("/profile", SCANS, stamp(0), last),
        ("/clock", SCANS, stamp(0), last),
        ("/vibration", n_vib, stamp(0), stamp((n_vib - 1) * 5)),
        ("/grains", n_grains, stamp(0), stamp((n_grains - 1) * 25)),
        ("/velocity_profile", SCANS - 1, stamp(1), last),
        ("/shear_band", SCANS - 1, stamp(1), last),
    ] {
        assert_eq!(r(topic)["count"], count, "{reader} {topic} count");
        assert_eq!(
            r(topic)["first_stamp"],
            stamp_json(first),
            "{reader} {topic}"
        );
        assert_eq!(r(topic)["last_stamp"], stamp_json(last), "{reader} {topic}");
    }

    let p = r("/profile");
    assert_eq!(
        p["lengths"]["heights"],
        serde_json::json!([PIXELS]),
        "{reader}"
    );
    assert_eq!(
        p["lengths"]["intensities"],
        serde_json::json!([PIXELS]),
        "{reader}"
    );
    let bits: Vec<u32> = p["first_heights_bits"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b.as_u64().unwrap() as u32)
        .collect();
    let want: Vec<u32> = heights(0).iter().map(|h| h.to_bits()).collect();
    assert_eq!(bits, want, "{reader}: heights must round-trip bit for bit");
    assert!(f32::from_bits(bits[7]).is_nan(), "{reader}: NaN stays NaN");
    // Intensity is 0 where the height is a dropout.
    assert_eq!(p["first_intensities"][7], 0.0, "{reader}");
    assert_eq!(p["first_intensities"][8], 0.75, "{reader}");

    // Compared as bit patterns: serde_json's default decimal parsing may be 1 ulp off.
    let ts: Vec<u64> = r("/vibration")["t_bits"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_u64().unwrap())
        .collect();
    let want: Vec<u64> = (0..n_vib).map(|k| vibration_t(k).to_bits()).collect();
    assert_eq!(
        ts, want,
        "{reader}: VibrationState.t must round-trip exactly"
    );
    assert_eq!(r("/vibration")["t"][0], -1.0, "{reader}");

    let c = &r("/grains")["cloud"];
    assert_eq!(c["height"], 1, "{reader}");
    assert_eq!(c["width"], GRAINS, "{reader}");
    assert_eq!(c["point_step"], 32, "{reader}");
    assert_eq!(c["row_step"], 32 * GRAINS, "{reader}");
    assert_eq!(c["n_points"], GRAINS, "{reader}");
    assert_eq!(c["is_dense"], true, "{reader}");
    assert_eq!(c["is_bigendian"], false, "{reader}");
    let fields: Vec<(String, u64, u64, u64)> = c["fields"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| {
            (
                f["name"].as_str().unwrap().to_string(),
                f["offset"].as_u64().unwrap(),
                f["datatype"].as_u64().unwrap(),
                f["count"].as_u64().unwrap(),
            )
        })
        .collect();
    let want: Vec<(String, u64, u64, u64)> = cloud(0)
        .fields
        .iter()
        .map(|f| {
            (
                f.name.clone(),
                f.offset.into(),
                f.datatype.into(),
                f.count.into(),
            )
        })
        .collect();
    assert_eq!(fields, want, "{reader}");
    assert_eq!(fields[7].2, u64::from(PointField::UINT32));
    for (k, pt) in c["first_points"].as_array().unwrap().iter().enumerate() {
        let g = grain(k);
        for (name, v) in [
            ("x", g.x),
            ("y", g.y),
            ("z", g.z),
            ("vx", g.vx),
            ("diameter", g.diameter),
        ] {
            assert_eq!(
                pt[name].as_f64().unwrap() as f32,
                v,
                "{reader} point {k} {name}"
            );
        }
        assert_eq!(pt["id"], g.id, "{reader} point {k} id");
    }
    assert_eq!(c["first_points"].as_array().unwrap().len(), 2, "{reader}");

    // Every float of the first VelocityProfile and ShearBand, bit for bit (NaN bins
    // included).
    let f32_bits = |v: &Value| -> Vec<u32> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|b| b.as_u64().unwrap() as u32)
            .collect()
    };
    let bits = |v: &[f32]| -> Vec<u32> { v.iter().map(|x| x.to_bits()).collect() };
    let vp = &r("/velocity_profile")["first"];
    let want = velocity_profile(1);
    assert_eq!(vp["n_bins"], want.n_bins, "{reader}");
    assert_eq!(vp["steps"], want.steps, "{reader}");
    assert_eq!(vp["interval_bits"], want.interval.to_bits(), "{reader}");
    assert_eq!(vp["bin_size_bits"], want.bin_size.to_bits(), "{reader}");
    assert_eq!(vp["half_width_bits"], want.half_width.to_bits(), "{reader}");
    for (name, v) in [
        ("r", &want.r),
        ("height", &want.height),
        ("depth", &want.depth),
        ("v_t", &want.v_t),
        ("occupancy", &want.occupancy),
    ] {
        assert_eq!(
            f32_bits(&vp[format!("{name}_bits")]),
            bits(v),
            "{reader} VelocityProfile.{name}"
        );
    }
    assert!(f32::from_bits(f32_bits(&vp["v_t_bits"])[6]).is_nan());
    let sb = &r("/shear_band")["first"];
    let want = shear_band(1);
    assert_eq!(sb["a_bits"], want.a.to_bits(), "{reader}");
    assert_eq!(sb["a_err_bits"], want.a_err.to_bits(), "{reader}");
    assert_eq!(sb["n_points"], want.n_points, "{reader}");
    assert_eq!(sb["valid"], serde_json::json!(want.valid), "{reader}");
    for (name, v) in [
        ("r", &want.r),
        ("slope", &want.slope),
        ("height", &want.height),
        ("v_t0", &want.v_t0),
        ("h_s", &want.h_s),
        ("h_s_over_h", &want.h_s_over_h),
    ] {
        assert_eq!(
            f32_bits(&sb[format!("{name}_bits")]),
            bits(v),
            "{reader} ShearBand.{name}"
        );
    }
}

#[test]
fn third_party_readers_decode_every_message_of_a_heapflow_bag() {
    let work = common::ScratchDir::new("bag_readers");
    let bag = work.path().join("peer_bag");
    let (n_vib, n_grains) = write_bag(&bag);

    // The bag folder (metadata.yaml + MCAP), as `ros2 bag play` would open it.
    let (ok, printed, v) = peer_summary(&bag, &work.path().join("folder.json"));
    assert!(
        ok && v["ok"] == true,
        "bag_readers.py rejected the bag:\n{printed}"
    );
    let topics = &v["topics"];
    assert_eq!(topics.as_object().unwrap().len(), 6, "{printed}");
    for (topic, ty, count) in [
        ("/profile", "heapflow_msgs/msg/ProfileScan", SCANS),
        ("/clock", "rosgraph_msgs/msg/Clock", SCANS),
        ("/vibration", "heapflow_msgs/msg/VibrationState", n_vib),
        ("/grains", "sensor_msgs/msg/PointCloud2", n_grains),
        (
            "/velocity_profile",
            "heapflow_msgs/msg/VelocityProfile",
            SCANS - 1,
        ),
        ("/shear_band", "heapflow_msgs/msg/ShearBand", SCANS - 1),
    ] {
        assert_eq!(topics[topic]["type"], ty, "{topic}");
        assert_eq!(topics[topic]["count_metadata"], count, "{topic}");
    }
    // rosbags' view of the QoS, parsed from metadata.yaml.
    assert_eq!(
        topics["/clock"]["qos"],
        serde_json::json!([{"reliability": "best_effort", "durability": "volatile", "depth": 1}])
    );
    assert_eq!(
        topics["/grains"]["qos"],
        serde_json::json!([{"reliability": "reliable", "durability": "transient_local", "depth": 1}])
    );
    for reader in ["rosbags", "mcap"] {
        check_reader(reader, topics, n_vib, n_grains);
    }

    // The lone MCAP file, as a user who copied only it would open it.
    let (ok, printed, v) =
        peer_summary(&bag.join("peer_bag_0.mcap"), &work.path().join("mcap.json"));
    assert!(
        ok && v["ok"] == true,
        "bag_readers.py rejected the .mcap file:\n{printed}"
    );
    for reader in ["rosbags", "mcap"] {
        check_reader(reader, &v["topics"], n_vib, n_grains);
    }
}

/// The check must be able to fail: a metadata.yaml whose QoS differs from the
/// channel's is the trap in which rosbags silently yields no messages for a topic.
#[test]
fn peer_check_catches_a_topic_rosbags_cannot_read() {
    let work = common::ScratchDir::new("bag_readers_trap");
    let bag = work.path().join("trap");
    write_bag(&bag);
    let meta = bag.join("metadata.yaml");
    let text = std::fs::read_to_string(&meta).unwrap();
    let at = text.find("name: /profile").unwrap();
    let rel = at + text[at..].find("reliability: reliable").unwrap();
    let edited = format!(
        "{}reliability: best_effort{}",
        &text[..rel],
        &text[rel + "reliability: reliable".len()..]
    );
    std::fs::write(&meta, edited).unwrap();

    let (ok, printed, v) = peer_summary(&bag, &work.path().join("trap.json"));
    assert!(
        !ok && v["ok"] == false,
        "the doctored bag passed:\n{printed}"
    );
    assert_eq!(v["topics"]["/profile"]["rosbags"]["count"], 0, "{printed}");
    assert_eq!(v["topics"]["/profile"]["mcap"]["count"], SCANS, "{printed}");
    assert!(
        v["errors"]
            .as_array()
            .unwrap()
            .iter()
            .any(|e| e.as_str().unwrap().contains("/profile")),
        "{printed}"
    );
}
