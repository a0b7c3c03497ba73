//! The Foxglove live view (`--foxglove`, `heapflow view`) judged by a third-party
//! WebSocket client (tests/peers/foxglove_client.py: the `websockets` library, and
//! mcap-ros2-support decoding with the schema the server advertised), each run inside a
//! loopback-only namespace; and the shipped layout checked against heapflow's schemas.

use crate::common::netns::netns_script_with_env;
use crate::common::{ScratchDir, describe};
use heapflow::BagReader;
use heapflow::io::msgs::{MsgDef, NdtFit, defs};
use heapflow::ros::foxglove::{PROFILE_XY, PROFILE_XY_SCHEMA, live_topics};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Output;
use std::time::Duration;

/// Runs `script` in a namespace with `$DIR` and `$CLIENT` (the client's path) set.
fn run(dir: &Path, script: &str, timeout_s: u64) -> Output {
    netns_script_with_env(
        script,
        Duration::from_secs(timeout_s),
        &[
            ("DIR", dir.to_str().unwrap()),
            (
                "CLIENT",
                crate::common::repo_root()
                    .join("tests/peers/foxglove_client.py")
                    .to_str()
                    .unwrap(),
            ),
        ],
    )
}

fn read(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(name)).unwrap_or_default()
}

fn json(dir: &Path, name: &str, out: &Output) -> Value {
    let text = read(dir, name);
    serde_json::from_str(&text).unwrap_or_else(|e| {
        panic!(
            "{name}: {e}\n{}\nlogs:\n{}",
            describe(out),
            read(dir, "node.log")
        )
    })
}

fn says(out: &Output, what: &str) -> bool {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .any(|l| l.trim() == what)
}

/// Every live topic is advertised once, CDR, with its type and full `ros2msg` schema.
fn check_channels(v: &Value) {
    let ch = v["channels"].as_object().expect("channels");
    for (topic, def) in live_topics() {
        let c = &ch
            .get(topic)
            .unwrap_or_else(|| panic!("{topic} not advertised: {ch:?}"));
        assert_eq!(c["encoding"], "cdr", "{topic}");
        assert_eq!(c["schemaEncoding"], "ros2msg", "{topic}");
        assert_eq!(c["schemaName"], def.type_name, "{topic}");
        assert_eq!(
            c["schema_len"].as_u64(),
            Some(def.full_text().len() as u64),
            "{topic}: the schema is not the bag's"
        );
    }
    // And the view's own channel: each profile as x and h in mm, JSON.
    let xy = &ch[PROFILE_XY];
    assert_eq!(xy["encoding"], "json", "{xy}");
    assert_eq!(xy["schemaEncoding"], "jsonschema", "{xy}");
    assert_eq!(
        xy["schema_len"].as_u64(),
        Some(PROFILE_XY_SCHEMA.len() as u64)
    );
    assert_eq!(ch.len(), live_topics().len() + 1, "{ch:?}");
    let caps = v["serverInfo"]["capabilities"].as_array().unwrap();
    assert!(caps.iter().any(|c| c == "time"), "{caps:?}");
}

#[test]
fn a_client_gets_every_topic_advertised_and_100_profiles_in_2_s() {
    let dir = ScratchDir::new("foxglove_live");
    let d = dir.path();
    let out = run(
        d,
        r#""$HEAPFLOW" sim-node "$REPO/launch_configs/ndt_2d.yaml" --realtime --duration 6 \
              --foxglove > "$DIR/node.log" 2>&1 & S=$!
           "$PEER_PY" "$CLIENT" listen --topics /profile,/vibration,/profile/xy --count 100 \
              --decode-max 100 --out "$DIR/client.json"; echo client=$?
           wait $S; echo node=$?"#,
        180,
    );
    assert!(
        says(&out, "client=0") && says(&out, "node=0"),
        "{}\n{}",
        describe(&out),
        read(d, "node.log")
    );
    let v = json(d, "client.json", &out);
    check_channels(&v);
    let profiles = v["messages"]["/profile"].as_array().unwrap();
    assert_eq!(profiles.len(), 100, "{}", read(d, "node.log"));
    // 100 profiles, 0.02 s apart, over 2 s of the wall clock: paced, so never faster.
    // Slower when the simulation falls behind (it says so) or the client does (a Python
    // decoder on a loaded machine: 12.8 s once in 23 runs); the bound is for liveness.
    let wall = profiles[99]["recv"].as_f64().unwrap() - profiles[0]["recv"].as_f64().unwrap();
    assert!(
        (1.8..30.0).contains(&wall),
        "100 profiles over {wall:.2} s of wall time\n{}",
        read(d, "node.log")
    );
    let stamps: Vec<i64> = profiles
        .iter()
        .map(|p| p["stamp"].as_i64().unwrap())
        .collect();
    for (k, w) in stamps.windows(2).enumerate() {
        assert!(
            (w[1] - w[0] - 20_000_000).abs() <= 1_000,
            "profiles {k}, {}: stamps {} and {} ns are not 0.02 s apart",
            k + 1,
            w[0],
            w[1]
        );
    }
    for p in profiles {
        assert_eq!(p["log_time"], p["stamp"], "logged at simulated time");
        assert_eq!(p["pixels"], 800);
        assert_eq!(p["frame_id"], "profiler");
    }
    // /profile/xy: the same scans, the pixels with a return, in mm.
    let xy = v["messages"][PROFILE_XY].as_array().unwrap();
    assert!(xy.len() >= 90, "{} /profile/xy messages", xy.len());
    let mut matched = 0;
    for m in xy {
        let Some(p) = profiles.iter().find(|p| p["stamp"] == m["stamp"]) else {
            continue;
        };
        let j = &m["json"];
        let (x, h) = (j["x_mm"].as_array().unwrap(), j["h_mm"].as_array().unwrap());
        assert_eq!(x.len(), h.len());
        assert_eq!(Some(h.len() as u64), p["returns"].as_u64(), "{p}");
        assert!(!h.is_empty(), "a scan with no return: {p}");
        let first_h = p["first_h"].as_f64().unwrap() * 1e3;
        assert!((h[0].as_f64().unwrap() - first_h).abs() < 1e-6, "{m} {p}");
        // Positions in mm along the line, increasing by whole pixels of 0.05 mm.
        let x_min = p["x_min"].as_f64().unwrap() * 1e3;
        for w in x.windows(2) {
            let step = (w[1].as_f64().unwrap() - w[0].as_f64().unwrap()) / 0.05;
            assert!(
                step > 0.5 && (step - step.round()).abs() < 1e-3,
                "step {step}"
            );
        }
        assert!(x[0].as_f64().unwrap() >= x_min - 1e-6);
        assert_eq!(m["log_time"], p["log_time"]);
        matched += 1;
    }
    assert!(
        matched >= 90,
        "{matched} /profile/xy matched a /profile scan"
    );
    let vib = v["messages"]["/vibration"].as_array().unwrap();
    assert!(vib.len() >= 100, "{} vibration states", vib.len());
    assert!(vib[..100].iter().all(|m| m["frequency"] == 200.0));
    for w in vib.windows(2) {
        assert!(
            w[1]["stamp"].as_i64() > w[0]["stamp"].as_i64(),
            "/vibration in order"
        );
    }
    assert!(
        v["time_messages"].as_u64().unwrap() > 0,
        "no time from /clock"
    );
}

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
fn a_client_that_never_reads_changes_nothing_in_the_bag() {
    let dir = ScratchDir::new("foxglove_stall");
    let d = dir.path();
    let out = run(
        d,
        r#"L="$REPO/launch_configs/ndt_2d.yaml"
           "$HEAPFLOW" launch "$L" --duration 20 --quiet --bag-dir "$DIR/plain" \
              > "$DIR/plain.log" 2>&1; echo plain=$?
           "$HEAPFLOW" launch "$L" --duration 20 --bag-dir "$DIR/viewed" --foxglove \
              > "$DIR/node.log" 2>&1 & S=$!
           "$PEER_PY" "$CLIENT" stall --seconds 600 > "$DIR/stall.log" 2>&1 & C=$!
           wait $S; echo viewed=$?
           kill $C"#,
        600,
    );
    let log = read(d, "node.log");
    assert!(
        says(&out, "plain=0") && says(&out, "viewed=0"),
        "{}\n{log}\n{}",
        describe(&out),
        read(d, "plain.log")
    );
    let plain = messages(&crate::common::bag_in(&d.join("plain")));
    let viewed = messages(&crate::common::bag_in(&d.join("viewed")));
    assert_eq!(
        plain.keys().collect::<Vec<_>>(),
        viewed.keys().collect::<Vec<_>>()
    );
    for (topic, want) in &plain {
        let got = &viewed[topic];
        assert_eq!(got.len(), want.len(), "{topic}: message count");
        for (k, (g, w)) in got.iter().zip(want).enumerate() {
            if topic == "/ndt_fit" {
                // Not byte for byte even between two plain launches: the analysis node
                // takes paper time from the latest /vibration it has received, so
                // t_start and t_end round differently with the order of arrival.
                assert_eq!(g.0, w.0, "{topic}: message {k}'s log time");
                let fit = |b: &[u8]| -> NdtFit { heapflow::io::cdr::from_slice(b).unwrap() };
                let (mut g, mut w) = (fit(&g.1), fit(&w.1));
                for (a, b) in [
                    (&mut g.t_start, &mut w.t_start),
                    (&mut g.t_end, &mut w.t_end),
                ] {
                    assert!(
                        (*a - *b).abs() < 1e-9 || (a.is_nan() && b.is_nan()),
                        "{topic}: message {k}: {a} / {b}"
                    );
                    (*a, *b) = (0.0, 0.0);
                }
                assert!(
                    format!("{g:?}") == format!("{w:?}"),
                    "{topic}: message {k} differs"
                );
                continue;
            }
            assert!(g == w, "{topic}: message {k} differs");
        }
    }
    // The client's queue overflowed, and the server said so.
    assert!(
        log.contains("a Foxglove client reads too slowly: dropped"),
        "no drop was logged:\n{log}"
    );
}

#[test]
fn a_taken_port_is_refused_and_a_garbage_client_is_dropped() {
    let dir = ScratchDir::new("foxglove_errors");
    let d = dir.path();
    let out = run(
        d,
        r#""$HEAPFLOW" sim-node "$REPO/launch_configs/ndt_2d.yaml" --realtime --duration 8 \
              --foxglove > "$DIR/node.log" 2>&1 & S=$!
           "$PEER_PY" "$CLIENT" garbage --out "$DIR/garbage.json"; echo garbage=$?
           "$HEAPFLOW" sim-node "$REPO/launch_configs/ndt_2d.yaml" --duration 1 --quiet \
              --foxglove > "$DIR/second.log" 2>&1; echo second=$?
           "$PEER_PY" "$CLIENT" listen --topics /profile --seconds 1 \
              --out "$DIR/after.json"; echo after=$?
           wait $S; echo node=$?"#,
        180,
    );
    let log = read(d, "node.log");
    assert!(
        says(&out, "garbage=0") && says(&out, "after=0") && says(&out, "node=0"),
        "{}\n{log}",
        describe(&out)
    );
    assert!(says(&out, "second=1"), "{}", describe(&out));
    let second = read(d, "second.log");
    assert!(
        second.contains("--foxglove 127.0.0.1:8765: cannot listen there")
            && second.contains("in use"),
        "{second}"
    );
    let g = json(d, "garbage.json", &out);
    assert_eq!(g["closed"], true, "{g}");
    assert!(
        log.contains("disconnected a Foxglove client that sent an invalid message"),
        "{log}"
    );
    // The node went on serving.
    let after = json(d, "after.json", &out);
    let n = after["messages"]["/profile"].as_array().unwrap().len();
    assert!(n >= 40, "{n} profiles after the garbage client");
}

#[test]
fn view_plays_a_bag_with_its_own_bytes_and_timing() {
    let dir = ScratchDir::new("foxglove_view");
    let d = dir.path();
    let out = run(
        d,
        r#""$HEAPFLOW" sim "$REPO/launch_configs/ndt_2d.yaml" --duration 1.75 --quiet \
              --out "$DIR/bag" > "$DIR/sim.log" 2>&1; echo sim=$?
           "$HEAPFLOW" view "$DIR/bag" --foxglove 127.0.0.1:9876 --rate 2 \
              > "$DIR/node.log" 2>&1 & S=$!
           "$PEER_PY" "$CLIENT" listen --url ws://127.0.0.1:9876 --topics /profile,/clock \
              --hex --idle-timeout 20 --out "$DIR/client.json"; echo client=$?
           wait $S; echo view=$?"#,
        180,
    );
    assert!(
        says(&out, "sim=0") && says(&out, "client=0") && says(&out, "view=0"),
        "{}\n{}\n{}",
        describe(&out),
        read(d, "sim.log"),
        read(d, "node.log")
    );
    let v = json(d, "client.json", &out);
    let bag = messages(&d.join("bag"));
    let want = &bag["/profile"];
    let got = v["messages"]["/profile"].as_array().unwrap();
    assert_eq!(got.len(), want.len(), "every profile of the bag");
    for (k, (g, (t, bytes))) in got.iter().zip(want).enumerate() {
        assert_eq!(g["log_time"].as_u64(), Some(*t), "profile {k}");
        let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        assert!(g["hex"] == hex.as_str(), "profile {k}: not the bag's bytes");
    }
    assert_eq!(
        v["messages"]["/clock"].as_array().unwrap().len(),
        bag["/clock"].len()
    );
    assert!(v["time_messages"].as_u64().unwrap() > 0);
    assert!(
        v["closed"].is_string(),
        "the server closes when the bag ends"
    );
}

/// The fields of a message type: (name, type as written, array?).
fn fields(def: &MsgDef) -> Vec<(String, String, bool)> {
    def.text
        .lines()
        .map(|l| l.split('#').next().unwrap().trim())
        .filter(|l| !l.is_empty() && !l.contains('='))
        .map(|l| {
            let mut it = l.split_whitespace();
            let ty = it.next().unwrap();
            let name = it.next().unwrap_or_else(|| panic!("{l}"));
            let array = ty.contains('[');
            let base = ty.split('[').next().unwrap().to_string();
            (name.to_string(), base, array)
        })
        .collect()
}

/// The definition a field type names (`std_msgs/Header`, or a bare name in `pkg`).
fn nested(ty: &str, pkg: &str) -> Option<&'static MsgDef> {
    let full = if ty.contains('/') {
        ty.to_string()
    } else {
        format!("{pkg}/{ty}")
    };
    defs::ALL.iter().copied().find(|d| d.short_name() == full)
}

/// Resolves `a.b[0].c` in `def`; returns the leaf's type, or why not.
fn resolve(def: &'static MsgDef, path: &str) -> Result<String, String> {
    let mut cur = def;
    let mut leaf = String::new();
    let segments: Vec<&str> = path.split('.').collect();
    for (i, seg) in segments.iter().enumerate() {
        let (name, indexed) = match seg.split_once('[') {
            Some((n, rest)) => {
                let idx = rest.trim_end_matches(']');
                if idx.parse::<usize>().is_err() {
                    return Err(format!("{seg}: index {idx:?} is not a number"));
                }
                (n, true)
            }
            None => (*seg, false),
        };
        let f = fields(cur)
            .into_iter()
            .find(|f| f.0 == name)
            .ok_or_else(|| format!("{} has no field {name}", cur.type_name))?;
        if indexed && !f.2 {
            return Err(format!("{}.{name} is not an array", cur.type_name));
        }
        leaf = f.1.clone();
        if i + 1 < segments.len() {
            let pkg = cur.type_name.split('/').next().unwrap();
            cur = nested(&f.1, pkg).ok_or_else(|| format!("{name} ({}) has no fields", f.1))?;
        }
    }
    Ok(leaf)
}

const NUMERIC: [&str; 12] = [
    "float32", "float64", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64",
    "bool", "byte",
];

/// Checks that `field` (`name[:]`) of [`PROFILE_XY`]'s JSON Schema is an array of numbers.
fn json_array_of_numbers(field: &str) -> Result<(), String> {
    let name = field
        .strip_suffix("[:]")
        .ok_or_else(|| format!("{field}: not a whole-array path (name[:])"))?;
    let schema: Value = serde_json::from_str(PROFILE_XY_SCHEMA).unwrap();
    let prop = &schema["properties"][name];
    if prop["type"] == "array" && prop["items"]["type"] == "number" {
        Ok(())
    } else {
        Err(format!(
            "{name} is not an array of numbers in the schema: {prop}"
        ))
    }
}

#[test]
fn the_shipped_layout_plots_only_what_heapflow_publishes() {
    let path = crate::common::repo_root().join("assets/foxglove/heapflow.json");
    let layout: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let topics = live_topics();
    let topic_of = |p: &str| -> (&'static str, &'static MsgDef, String) {
        topics
            .iter()
            .filter(|(t, _)| p == *t || p.starts_with(&format!("{t}.")))
            .max_by_key(|(t, _)| t.len())
            .map(|(t, d)| (*t, *d, p[t.len()..].trim_start_matches('.').to_string()))
            .unwrap_or_else(|| panic!("{p}: no heapflow topic"))
    };
    let configs = layout["configById"].as_object().unwrap();
    let mut checked = Vec::new();
    for (id, cfg) in configs {
        let kind = id.split('!').next().unwrap();
        match kind {
            "Plot" => {
                let paths = cfg["paths"].as_array().unwrap();
                assert!(!paths.is_empty(), "{id}");
                let x_path = cfg["xAxisPath"]["value"].as_str();
                for p in paths
                    .iter()
                    .filter_map(|p| p["value"].as_str())
                    .chain(x_path)
                {
                    if let Some(field) = p.strip_prefix(&format!("{PROFILE_XY}.")) {
                        json_array_of_numbers(field).unwrap_or_else(|e| panic!("{id}: {p}: {e}"));
                        checked.push(p.to_string());
                        continue;
                    }
                    let (_, def, field) = topic_of(p);
                    let leaf = resolve(def, &field).unwrap_or_else(|e| panic!("{id}: {p}: {e}"));
                    assert!(NUMERIC.contains(&leaf.as_str()), "{id}: {p} is {leaf}");
                    checked.push(p.to_string());
                }
            }
            "RawMessages" => {
                let p = cfg["topicPath"].as_str().unwrap();
                let (_, def, field) = topic_of(p);
                if !field.is_empty() {
                    resolve(def, &field).unwrap_or_else(|e| panic!("{id}: {p}: {e}"));
                }
                checked.push(p.to_string());
            }
            "3D" => {
                for (t, _) in cfg["topics"].as_object().unwrap() {
                    let (topic, def, _) = topic_of(t);
                    assert_eq!(topic, t, "{id}");
                    assert_eq!(def.type_name, "sensor_msgs/msg/PointCloud2", "{id}: {t}");
                    checked.push(t.clone());
                }
            }
            other => panic!("{id}: a {other} panel, which this test does not check"),
        }
    }
    // What the issue asks the layout to show.
    for want in [
        "/profile/xy.h_mm[:]",
        "/profile/xy.x_mm[:]",
        "/flow.slope[0]",
        "/flow.v_mean[0]",
        "/ndt_fit.c",
        "/ndt_fit.mu",
        "/vibration.displacement",
        "/vibration.grains_on_disk",
        "/grains",
        "/profile/points",
    ] {
        assert!(checked.iter().any(|c| c == want), "{want} is not shown");
    }
    // Every panel is placed in the layout tree.
    let tree = layout["layout"].to_string();
    for id in configs.keys() {
        assert!(tree.contains(&format!("\"{id}\"")), "{id} is not placed");
    }
    // And the resolver refuses what is not there.
    assert!(resolve(&defs::FLOW_ESTIMATE, "slopes[0]").is_err());
    assert!(resolve(&defs::NDT_FIT, "c[0]").is_err());
    assert!(resolve(&defs::PROFILE_SCAN, "header.stamp.sec").is_ok());
    assert!(json_array_of_numbers("x_mm[:]").is_ok());
    assert!(json_array_of_numbers("stamp_ns[:]").is_err());
    assert!(json_array_of_numbers("x_mm").is_err());
}
