//! The input side of `heapflow analyze` (`heapflow::analysis::io`) as a user meets it:
//! profile CSV files with every kind of mistake a hand-edited or foreign export has
//! (each error must name line and column), CSV round trips, a bag that `heapflow sim`
//! wrote read back, bag -> CSV, and bags that are not what analysis needs.

use crate::common;
use crate::common::ScratchDir;
use heapflow::analysis::io::{
    Geometry, Input, InputError, InputPath, read_bag, read_profile_csv, write_profile_csv,
};
use heapflow::io::bag::{BagReader, BagWriter, Qos};
use heapflow::io::msgs::{Header, ProfileScan, Time, VibrationState};
use std::path::{Path, PathBuf};

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// The error of reading `text` as a CSV, as text.
fn csv_error(dir: &Path, text: &str, min_scans: usize) -> String {
    let p = write(dir, "bad.csv", text);
    match read_profile_csv(&p, min_scans) {
        Ok(s) => panic!("{text:?} was accepted ({} scans)", s.len()),
        Err(e) => {
            let msg = e.to_string();
            assert!(msg.contains("bad.csv"), "no file name in: {msg}");
            msg
        }
    }
}

fn assert_has(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "{p:?} missing from: {msg}");
    }
}

#[test]
fn every_bad_csv_is_refused_saying_line_and_column() {
    let work = ScratchDir::new("aio_bad_csv");
    let d = work.path();
    assert_has(&csv_error(d, "", 1), &["empty"]);
    assert_has(&csv_error(d, "\n \r\n", 1), &["empty"]);
    assert_has(
        &csv_error(d, "t,0,0.05\n0,1,1\n", 1),
        &["line 1, column 1", "time_s", "\"t\""],
    );
    assert_has(
        &csv_error(d, "x_mm,time_s,0\n", 1),
        &["line 1, column 1", "\"x_mm\""],
    );
    // Ragged rows, too short and too long.
    assert_has(
        &csv_error(d, "time_s,0,0.05,0.1\n0,1,1,1\n0.02,1,1\n", 1),
        &["line 3", "3 fields", "header has 4"],
    );
    assert_has(
        &csv_error(d, "time_s,0,0.05,0.1\n0,1,1,1\n0.02,1,1,1,1\n", 1),
        &["line 3", "5 fields", "header has 4"],
    );
    // Non-numeric fields: a height, a time, an x position; inf is not a height.
    assert_has(
        &csv_error(d, "time_s,0,0.05,0.1\n0,1,1,1\n0.02,1,abc,1\n", 1),
        &["line 3, column 3", "\"abc\"", "height"],
    );
    assert_has(
        &csv_error(d, "time_s,0,0.05,0.1\n0,1,1,1\n0.02,1,1,inf\n", 1),
        &["line 3, column 4", "\"inf\""],
    );
    // Finite in f64 but not in f32, where the heights are kept (it would read as inf,
    // i.e. no return).
    for big in ["1e308", "-3.5e41"] {
        assert_has(
            &csv_error(
                d,
                &format!("time_s,0,0.05,0.1\n0,1,1,1\n0.02,1,{big},1\n"),
                1,
            ),
            &["line 3, column 3", big, "f32"],
        );
    }
    assert_has(
        &csv_error(d, "time_s,0,0.05,0.1\n0,1,1,1\nnan,1,1,1\n", 1),
        &["line 3, column 1", "\"nan\"", "time"],
    );
    assert_has(
        &csv_error(d, "time_s,0,0.05,0.1\n0,1,1,1\n ,1,1,1\n", 1),
        &["line 3, column 1", "\"\"", "time"],
    );
    assert_has(
        &csv_error(d, "time_s,0,0.05,x\n0,1,1,1\n", 1),
        &["line 1, column 4", "\"x\"", "x position"],
    );
    // Times must increase strictly and be valid stamps.
    assert_has(
        &csv_error(d, "time_s,0,0.05\n0,1,1\n0.02,1,1\n0.02,1,1\n", 1),
        &["line 4, column 1", "0.02 s", "line 3"],
    );
    assert_has(
        &csv_error(d, "time_s,0,0.05\n0.04,1,1\n0.02,1,1\n", 1),
        &["line 3, column 1", "not after 0.04 s on line 2"],
    );
    assert_has(
        &csv_error(d, "time_s,0,0.05\n-0.02,1,1\n", 1),
        &["line 2, column 1", "negative"],
    );
    // The pixel grid.
    assert_has(
        &csv_error(d, "time_s,0,0.05,0.1,0.17,0.2,0.25\n0,1,1,1,1,1,1\n", 1),
        &["line 1, column 5", "0.17 mm", "evenly spaced"],
    );
    assert_has(
        &csv_error(d, "time_s,0.2,0.1,0\n0,1,1,1\n", 1),
        &["line 1", "increase", "column 4"],
    );
    assert_has(&csv_error(d, "time_s,0\n0,1\n", 1), &["line 1", "1 pixel"]);
    // Too few scans for the caller, none at all, no returns at all, a blank line.
    assert_has(
        &csv_error(d, "time_s,0,0.05\n0,1,1\n0.02,1,1\n", 3),
        &["2 scan(s)", "at least 3"],
    );
    assert_has(&csv_error(d, "time_s,0,0.05\n", 1), &["0 scan(s)"]);
    assert_has(
        &csv_error(d, "time_s,0,0.05\n0,,nan\n0.02,NAN,\n", 1),
        &["no pixel", "2 scans"],
    );
    assert_has(
        &csv_error(d, "time_s,0,0.05\n0,1,1\n\n0.04,1,1\n", 1),
        &["line 3 is blank", "line 4"],
    );
    assert_has(
        &csv_error(d, "time_s,0,0.05\n0,1,\u{ff}1\n", 1),
        &["line 2, column 3"],
    );
}

#[test]
fn not_utf8_names_the_line() {
    let work = ScratchDir::new("aio_utf8");
    let p = work.path().join("latin1.csv");
    std::fs::write(&p, b"time_s,0,0.05\n0,1,1\n0.02,1\xb51,1\n").unwrap();
    let e = read_profile_csv(&p, 1).unwrap_err().to_string();
    assert_has(&e, &["latin1.csv", "line 3", "UTF-8"]);
}

#[test]
fn spaces_crlf_any_case_nan_and_no_final_newline_are_accepted() {
    let work = ScratchDir::new("aio_lenient");
    let p = write(
        work.path(),
        "lab.csv",
        "  time_s , 5.0 , 5.1 , 5.2 \r\n 10.0 , 2.0 , NaN ,  \r\n10.02,2.5,nAn,1.5\r\n10.04, 3 ,2,1",
    );
    let s = read_profile_csv(&p, 3).unwrap();
    assert_eq!(s.len(), 3);
    assert_eq!(s[0].x_min, 5e-3_f32);
    assert!((s[0].x_increment - 1e-4).abs() < 1e-10);
    assert_eq!(
        s[0].header.stamp,
        Time {
            sec: 10,
            nanosec: 0
        }
    );
    assert_eq!(
        s[1].header.stamp,
        Time {
            sec: 10,
            nanosec: 20_000_000
        }
    );
    assert!(s[0].heights[1].is_nan() && s[0].heights[2].is_nan());
    assert_eq!(s[2].heights, [3e-3_f32, 2e-3, 1e-3]);
    assert!((s[0].scan_time - 0.02).abs() < 1e-6);
    assert_eq!((s[0].z_min, s[0].z_max), (1e-3_f32, 3e-3_f32));
}

/// Scans as the simulated profiler makes them: 800 pixels at 50 um, dropouts.
fn synthetic_scans(n: usize, pixels: usize) -> Vec<ProfileScan> {
    (0..n)
        .map(|i| {
            let heights: Vec<f32> = (0..pixels)
                .map(|p| {
                    if (p * 7 + i) % 13 == 0 {
                        f32::NAN
                    } else {
                        let x = p as f64 * 50e-6;
                        (0.012 - 0.3 * x + 1e-5 * ((i * 31 + p) % 17) as f64) as f32
                    }
                })
                .collect();
            ProfileScan {
                header: Header {
                    stamp: Time::from_nanos(250_000_000 + i as u64 * 20_000_000).unwrap(),
                    frame_id: "profiler".into(),
                },
                x_min: 0.0,
                x_increment: 50e-6,
                scan_time: 0.02,
                z_min: -0.01,
                z_max: 0.05,
                intensities: ProfileScan::return_intensities(&heights),
                heights,
                ..Default::default()
            }
        })
        .collect()
}

/// The same stamps, pixel geometry and heights, bit for bit (NaN for NaN), and
/// intensities that mark the returns.
fn assert_same_scans(a: &[ProfileScan], b: &[ProfileScan]) {
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert_eq!(x.header.stamp, y.header.stamp, "scan {i}");
        assert_eq!(x.x_min, y.x_min, "scan {i}");
        assert_eq!(x.x_increment, y.x_increment, "scan {i}");
        assert_eq!(x.heights.len(), y.heights.len(), "scan {i}");
        for (p, (&h, &g)) in x.heights.iter().zip(&y.heights).enumerate() {
            if h.is_nan() {
                assert!(g.is_nan(), "scan {i} pixel {p}: {g} for a NaN");
            } else {
                assert_eq!(
                    h.to_bits(),
                    g.to_bits(),
                    "scan {i} pixel {p}: {h} became {g}"
                );
            }
        }
        for (p, (&h, &q)) in y.heights.iter().zip(&y.intensities).enumerate() {
            assert_eq!(q, if h.is_nan() { 0.0 } else { 1.0 }, "scan {i} pixel {p}");
        }
    }
}

#[test]
fn csv_round_trip_keeps_stamps_geometry_heights_and_dropouts() {
    let work = ScratchDir::new("aio_round_trip");
    let scans = synthetic_scans(40, 800);
    let p = work.path().join("out.csv");
    write_profile_csv(&p, &scans).unwrap();
    let text = std::fs::read_to_string(&p).unwrap();
    let header = text.lines().next().unwrap();
    assert!(
        header.starts_with("time_s,0,0.05,0.1,0.15,"),
        "{header:.60}"
    );
    assert!(
        header.ends_with(",39.95"),
        "{}",
        &header[header.len() - 20..]
    );
    assert!(text.lines().nth(1).unwrap().starts_with("0.25,"));
    let back = read_profile_csv(&p, 40).unwrap();
    assert_same_scans(&scans, &back);
    assert!((back[0].scan_time - 0.02).abs() < 1e-9);
    let finite = scans
        .iter()
        .flat_map(|s| s.heights.iter().copied())
        .filter(|h| !h.is_nan());
    let lo = finite.clone().fold(f32::INFINITY, f32::min);
    let hi = finite.fold(f32::NEG_INFINITY, f32::max);
    assert_eq!((back[0].z_min, back[0].z_max), (lo, hi));
    // And once more: what was read back writes the same text.
    let p2 = work.path().join("again.csv");
    write_profile_csv(&p2, &back).unwrap();
    assert_eq!(std::fs::read_to_string(&p2).unwrap(), text);
}

#[test]
fn write_refuses_nothing_and_mixed_geometry() {
    let work = ScratchDir::new("aio_write_err");
    let p = work.path().join("x.csv");
    let e = write_profile_csv(&p, &[]).unwrap_err().to_string();
    assert_has(&e, &["x.csv", "no scans"]);
    let mut scans = synthetic_scans(3, 10);
    scans[2].x_increment = 25e-6;
    let e = write_profile_csv(&p, &scans).unwrap_err().to_string();
    assert_has(&e, &["scan 2", "x_increment"]);
    let mut scans = synthetic_scans(3, 10);
    scans[1].heights.pop();
    let e = write_profile_csv(&p, &scans).unwrap_err().to_string();
    assert_has(&e, &["scan 1", "pixel count", "9", "10"]);
}

#[test]
fn inputs_are_told_apart_by_path() {
    let work = ScratchDir::new("aio_detect");
    let d = work.path();
    let csv = write(d, "Scan.CSV", "time_s,0,0.05\n0,1,1\n");
    assert_eq!(
        InputPath::detect(&csv).unwrap(),
        InputPath::Csv(csv.clone())
    );
    let txt = write(d, "scan.txt", "time_s,0,0.05\n0,1,1\n");
    let e = InputPath::detect(&txt).unwrap_err();
    assert!(matches!(e, InputError::UnknownInput(_)), "{e}");
    assert_has(&e.to_string(), &["scan.txt", ".csv", "metadata.yaml"]);
    let e = InputPath::detect(&d.join("missing")).unwrap_err();
    assert_has(&e.to_string(), &["missing", "does not exist"]);
    let bag = d.join("bag");
    std::fs::create_dir(&bag).unwrap();
    assert_eq!(
        InputPath::detect(&bag).unwrap(),
        InputPath::Bag(bag.clone())
    );
    let meta = write(&bag, "metadata.yaml", "x: 1\n");
    assert_eq!(
        InputPath::detect(&meta).unwrap(),
        InputPath::Bag(bag.clone())
    );
    let mcap = write(d, "run_0.mcap", "");
    assert_eq!(
        InputPath::detect(&mcap).unwrap(),
        InputPath::Bag(mcap.clone())
    );
    // A directory that is no bag is refused when read, saying why.
    let plain = d.join("plain");
    std::fs::create_dir(&plain).unwrap();
    let e = Input::read(&plain, 1).unwrap_err().to_string();
    assert_has(&e, &["plain", "metadata.yaml"]);
    // Input::read of a CSV.
    match Input::read(&csv, 1).unwrap() {
        Input::Csv { scans, .. } => assert_eq!(scans.len(), 1),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_bag_without_profile_lists_its_topics() {
    let work = ScratchDir::new("aio_no_profile");
    let dir = work.path().join("vib_only");
    let mut w = BagWriter::create(&dir).unwrap();
    let vib = w
        .add_topic::<VibrationState>("/vibration", Qos::reliable_volatile(10))
        .unwrap();
    w.write(&vib, 0, &VibrationState::default()).unwrap();
    w.finish().unwrap();
    let e = read_bag(&dir, 1).unwrap_err();
    assert!(matches!(e, InputError::NoProfileTopic { .. }), "{e}");
    assert_has(
        &e.to_string(),
        &[
            "vib_only",
            "no /profile",
            "/vibration (heapflow_msgs/msg/VibrationState)",
        ],
    );
}

#[test]
fn an_undecodable_scan_names_topic_and_index() {
    let work = ScratchDir::new("aio_undecodable");
    let dir = work.path().join("broken");
    let mut w = BagWriter::create(&dir).unwrap();
    let profile = w
        .add_topic::<ProfileScan>("/profile", Qos::reliable_volatile(10))
        .unwrap();
    let good = synthetic_scans(2, 8);
    w.write(&profile, 0, &good[0]).unwrap();
    w.write(&profile, 10, &good[1]).unwrap();
    // A CDR header and then too few bytes for a ProfileScan.
    w.write_raw(&profile, 20, &[0, 1, 0, 0, 5, 0]).unwrap();
    w.finish().unwrap();
    let e = read_bag(&dir, 1).unwrap_err().to_string();
    assert_has(&e, &["/profile", "message 2", "ProfileScan"]);
}

#[test]
fn too_few_scans_or_duplicate_stamps_in_a_bag_are_refused() {
    let work = ScratchDir::new("aio_bag_scans");
    let dir = work.path().join("dup");
    let mut w = BagWriter::create(&dir).unwrap();
    let profile = w
        .add_topic::<ProfileScan>("/profile", Qos::reliable_volatile(10))
        .unwrap();
    let mut s = synthetic_scans(3, 8);
    s[2].header.stamp = s[0].header.stamp;
    for (i, m) in s.iter().enumerate() {
        w.write(&profile, i as u64, m).unwrap();
    }
    w.finish().unwrap();
    let e = read_bag(&dir, 1).unwrap_err().to_string();
    assert_has(&e, &["/profile", "messages 0 and 2", "same stamp"]);

    let dir = work.path().join("few");
    let mut w = BagWriter::create(&dir).unwrap();
    let profile = w
        .add_topic::<ProfileScan>("/profile", Qos::reliable_volatile(10))
        .unwrap();
    w.write(&profile, 0, &synthetic_scans(1, 8)[0]).unwrap();
    w.finish().unwrap();
    let e = read_bag(&dir, 5).unwrap_err().to_string();
    assert_has(&e, &["few", "1 scan(s)", "at least 5"]);
    // Without /vibration or a scene, those parts are None.
    let b = read_bag(&dir, 1).unwrap();
    assert!(b.vibration.is_none() && b.scene.is_none() && b.geometry.is_none());
    assert!(b.velocity_profiles.is_none());
}

/// `heapflow sim` on the default scene (2D, R = 10 mm), 0.3 s after the 0.25 s ramp:
/// read back for analysis, and exported to CSV and read again.
#[test]
fn a_bag_written_by_heapflow_sim_reads_back_with_clock_drive_and_geometry() {
    let work = ScratchDir::new("aio_sim_bag");
    let bag = work.path().join("default_bag");
    let scene = common::launch_config("default.yaml");
    common::run(
        common::heapflow_command(&["sim".as_ref(), scene.as_os_str()])
            .args(["--duration", "0.3", "--quiet", "--out"])
            .arg(&bag),
    )
    .expect_ok();
    let input = Input::read(&bag, 10).unwrap();
    assert_eq!(input.geometry(), Some(Geometry::Planar));
    assert!((input.t0_s().unwrap() - 0.25).abs() < 1e-9);
    let Input::Bag(b) = &input else {
        panic!("not read as a bag")
    };
    // 1 + (ramp + duration) * 50 Hz scans, 20 ms apart from 0.
    assert_eq!(b.scans.len(), 28);
    for (i, s) in b.scans.iter().enumerate() {
        assert_eq!(s.header.stamp.to_nanos(), i as i64 * 20_000_000);
        assert_eq!(s.heights.len(), 800);
    }
    assert_eq!(b.scans[0].x_increment, 50e-6_f32);
    // The pile on the R = 10 mm disk is seen, beyond the reach of its grains nothing.
    for s in &b.scans {
        assert!(s.heights[..200].iter().all(|h| h.is_finite()));
        assert!(s.heights[206..].iter().all(|h| h.is_nan()));
    }

    let v = b.vibration.as_ref().unwrap();
    assert_eq!(v.messages, 551);
    let drive = v.constant().expect("a fixed drive");
    // A = 0.04 mm, f = 200 Hz.
    assert!((drive.v_vib - 0.04e-3 * 2.0 * std::f64::consts::PI * 200.0).abs() < 1e-12);
    assert!((drive.frequency - 200.0).abs() < 1e-12 && (drive.amplitude - 0.04e-3).abs() < 1e-15);
    assert!((drive.gamma - 6.44).abs() < 0.01, "{}", drive.gamma);
    assert!((drive.t_start + 0.25).abs() < 1e-9);
    let scene = b.scene.as_ref().unwrap();
    assert_eq!(scene.dimension, 2);
    assert_eq!(scene.base.radius_mm, 10.0);
    assert_eq!(scene.duration_s, 0.3);
    // /velocity_profile is read exactly when the bag has it.
    let reader = BagReader::open(&bag).unwrap();
    assert_eq!(
        b.velocity_profiles.is_some(),
        reader.topic("/velocity_profile").is_ok()
    );

    // Bag -> CSV -> scans: the same profiles.
    let csv = work.path().join("default.csv");
    write_profile_csv(&csv, &b.scans).unwrap();
    let back = read_profile_csv(&csv, 28).unwrap();
    assert_same_scans(&b.scans, &back);
    // The lone .mcap file reads the same.
    let mcap = bag.join("default_bag_0.mcap");
    let m = read_bag(&mcap, 1).unwrap();
    assert_same_scans(&m.scans, &b.scans);
    assert_eq!(m.geometry, Some(Geometry::Planar));
}

/// Parsing a 30-minute 50 Hz recording: 90 000 scans of 800 pixels (about 570 MB of
/// CSV). Takes about a minute with writing; run with
/// `cargo test --release --test bags -- --ignored --nocapture analysis_io::`.
#[test]
#[ignore]
fn parse_a_thirty_minute_recording() {
    let work = ScratchDir::new("aio_big");
    let p = work.path().join("big.csv");
    {
        use std::io::Write;
        let mut w = std::io::BufWriter::new(std::fs::File::create(&p).unwrap());
        write!(w, "time_s").unwrap();
        for px in 0..800 {
            write!(w, ",{:.3}", px as f64 * 0.05).unwrap();
        }
        writeln!(w).unwrap();
        for i in 0..90_000u32 {
            write!(w, "{:.2}", f64::from(i) * 0.02).unwrap();
            for px in 0..800u32 {
                if (px + i) % 50 == 0 {
                    write!(w, ",").unwrap();
                } else {
                    let h = 12.0 - 0.3 * f64::from(px) * 0.05 + 1e-3 * f64::from((i + px) % 97);
                    write!(w, ",{h:.4}").unwrap();
                }
            }
            writeln!(w).unwrap();
        }
    }
    let bytes = std::fs::metadata(&p).unwrap().len();
    let t = std::time::Instant::now();
    let scans = read_profile_csv(&p, 1).unwrap();
    let s = t.elapsed().as_secs_f64();
    println!(
        "parsed {} scans x 800 pixels ({:.0} MB) in {s:.2} s ({:.0} MB/s)",
        scans.len(),
        bytes as f64 / 1e6,
        bytes as f64 / 1e6 / s
    );
    assert_eq!(scans.len(), 90_000);
    assert!((scans[0].scan_time - 0.02).abs() < 1e-6);
    assert!(scans[5].heights[45].is_nan() && !scans[5].heights[46].is_nan());
}

fn vib(stamp_ns: u64, t: f64, v_vib: f64) -> VibrationState {
    VibrationState {
        header: Header {
            stamp: Time::from_nanos(stamp_ns).unwrap(),
            frame_id: String::new(),
        },
        t,
        amplitude: v_vib / (2.0 * std::f64::consts::PI * 200.0),
        frequency: 200.0,
        v_vib,
        ..Default::default()
    }
}

#[test]
fn a_live_drive_change_gives_two_segments_and_a_broken_clock_is_refused() {
    let work = ScratchDir::new("aio_vibration");
    let write_bag = |name: &str, vibs: &[VibrationState]| -> PathBuf {
        let dir = work.path().join(name);
        let mut w = BagWriter::create(&dir).unwrap();
        let p = w
            .add_topic::<ProfileScan>("/profile", Qos::reliable_volatile(10))
            .unwrap();
        let v = w
            .add_topic::<VibrationState>("/vibration", Qos::reliable_volatile(10))
            .unwrap();
        for (i, s) in synthetic_scans(3, 8).iter().enumerate() {
            w.write(&p, i as u64, s).unwrap();
        }
        for m in vibs {
            w.write(&v, m.header.stamp.to_nanos() as u64, m).unwrap();
        }
        w.finish().unwrap();
        dir
    };
    let ms = 1_000_000;
    let dir = write_bag(
        "change",
        &[
            vib(0, -0.25, 0.05),
            vib(250 * ms, 0.0, 0.05),
            vib(500 * ms, 0.25, 0.08),
            vib(750 * ms, 0.5, 0.08),
        ],
    );
    let v = read_bag(&dir, 1).unwrap().vibration.unwrap();
    assert_eq!(v.messages, 4);
    assert!((v.t0_s - 0.25).abs() < 1e-12);
    assert!(v.constant().is_none());
    assert_eq!(v.segments.len(), 2);
    assert_eq!((v.segments[1].t_start, v.segments[1].v_vib), (0.25, 0.08));
    assert_eq!(v.at(0.1).v_vib, 0.05);
    assert_eq!(v.at(0.3).v_vib, 0.08);

    let dir = write_bag(
        "broken_clock",
        &[
            vib(0, -0.25, 0.05),
            vib(ms, -0.249, 0.05),
            vib(2 * ms, -0.1, 0.05),
        ],
    );
    let e = read_bag(&dir, 1).unwrap_err().to_string();
    assert_has(
        &e,
        &["broken_clock", "/vibration message 2", "inconsistent"],
    );
}

#[test]
fn a_profile_topic_of_another_type_is_refused() {
    let work = ScratchDir::new("aio_wrong_type");
    let dir = work.path().join("wrong");
    let mut w = BagWriter::create(&dir).unwrap();
    let p = w
        .add_topic::<VibrationState>("/profile", Qos::reliable_volatile(10))
        .unwrap();
    w.write(&p, 0, &VibrationState::default()).unwrap();
    w.finish().unwrap();
    let e = read_bag(&dir, 1).unwrap_err().to_string();
    assert_has(&e, &["/profile", "VibrationState", "ProfileScan"]);
}
