//! A bag whose writer was killed with SIGKILL: `heapflow sim` of the default scene is
//! killed mid-run; its closed chunks each span at most about 1 s of bag time
//! (`CHUNK_INTERVAL_NS`), [`BagReader`] recovers their messages, and `heapflow bag
//! repair` finalizes the bag so that the third-party readers (rosbags, mcap) open it.

use crate::common;
use heapflow::io::bag::{BagReader, CHUNK_INTERVAL_NS, repair};
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

/// (start, end) log times [ns] of each complete chunk record of an MCAP file.
fn chunk_spans(data: &[u8]) -> Vec<(u64, u64)> {
    chunks(data).into_iter().map(|c| (c.1, c.2)).collect()
}

/// (offset [bytes], start and end log times [ns], record length [bytes]) of each
/// complete chunk record of an MCAP file.
fn chunks(data: &[u8]) -> Vec<(usize, u64, u64, usize)> {
    let mut spans = Vec::new();
    let mut pos = 8;
    while let Some(head) = data.get(pos..pos + 9) {
        let len = u64::from_le_bytes(head[1..9].try_into().unwrap());
        let Some(end) = (pos as u64 + 9)
            .checked_add(len)
            .filter(|&e| e <= data.len() as u64)
        else {
            break;
        };
        if head[0] == 0x06 {
            let t = |o: usize| u64::from_le_bytes(data[pos + o..pos + o + 8].try_into().unwrap());
            spans.push((pos, t(9), t(17), len as usize));
        }
        pos = end as usize;
    }
    spans
}

/// Runs `heapflow sim` of the default scene on `threads` threads (from the settled
/// `pile`, if given) until its MCAP file holds `bytes`, then kills it with SIGKILL.
fn killed_sim(bag: &Path, bytes: u64, threads: u32, pile: Option<&Path>) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_heapflow"));
    cmd.args(["sim", "--quiet", "--threads"])
        .arg(threads.to_string())
        .args(["--duration", "600", "--out"])
        .arg(bag);
    if let Some(p) = pile {
        cmd.arg("--pile").arg(p);
    }
    let mut child = cmd.spawn().expect("heapflow sim starts");
    let mcap = bag.join(format!(
        "{}_0.mcap",
        bag.file_name().unwrap().to_string_lossy()
    ));
    let t0 = Instant::now();
    while std::fs::metadata(&mcap).map(|m| m.len()).unwrap_or(0) < bytes {
        assert!(
            child.try_wait().unwrap().is_none(),
            "heapflow sim ended before it was killed"
        );
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "sim wrote too little"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
}

/// The messages rosbags reads from `bag` over all topics, once rosbags, mcap and
/// metadata.yaml agree ([`common::bag_readers_agree`]), and what the readers printed.
fn third_party_count(bag: &Path, json: &Path) -> (u64, String) {
    let (v, printed) = common::bag_readers_agree(bag, json);
    let total = v["topics"]
        .as_object()
        .unwrap()
        .values()
        .map(|t| t["rosbags"]["count"].as_u64().unwrap())
        .sum();
    (total, printed)
}

#[test]
fn a_killed_sim_bag_is_read_and_repaired() {
    let work = common::ScratchDir::new("killed_bag");
    let bag = work.path().join("killed");
    killed_sim(&bag, 600_000, 1, None);
    assert!(
        !bag.join("metadata.yaml").exists(),
        "the kill left a finished bag"
    );
    let mcap = bag.join("killed_0.mcap");
    let data = std::fs::read(&mcap).unwrap();
    let spans = chunk_spans(&data);
    assert!(spans.len() >= 3, "only {} chunks closed", spans.len());
    for (lo, hi) in &spans {
        // One message interval (at most 50 ms in the default scene) past the limit.
        assert!(
            hi - lo <= CHUNK_INTERVAL_NS + 50_000_000,
            "a chunk spans {} ns",
            hi - lo
        );
    }

    let reader = BagReader::open(&bag).expect("heapflow reads a killed bag");
    // The scene was written into the MCAP file before the first message.
    let scene = reader.custom_data().get("heapflow_scene").cloned();
    assert!(
        scene
            .as_deref()
            .is_some_and(|s| s.contains("ros__parameters")),
        "{:?}",
        reader.custom_data()
    );
    let rec: Vec<_> = reader.recovery().cloned().collect();
    assert_eq!(rec.len(), 1);
    let rec = &rec[0];
    let counted: u64 = reader.topics().iter().map(|t| t.message_count).sum();
    assert_eq!(reader.messages().count() as u64, rec.messages);
    assert_eq!(counted, rec.messages);
    // Every closed chunk is recovered: the last message is the last chunk's end.
    assert_eq!(
        rec.span_ns.unwrap().1,
        spans.iter().map(|s| s.1).max().unwrap()
    );
    assert!(rec.complete_bytes <= rec.file_bytes);

    // The open chunk (or a message index) cut by the kill, cut shorter still.
    let cut = bag.parent().unwrap().join("cut");
    std::fs::create_dir(&cut).unwrap();
    std::fs::write(cut.join("cut_0.mcap"), &data[..data.len() - 7]).unwrap();
    let r = BagReader::open_quiet(&cut).expect("a truncated bag is read");
    assert!(r.recovery().next().unwrap().messages <= rec.messages);

    let out = Command::new(env!("CARGO_BIN_EXE_heapflow"))
        .args(["bag", "repair"])
        .arg(&bag)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains(&format!(
        "repaired {}: {} messages",
        bag.display(),
        rec.messages
    )));
    assert!(bag.join("killed_0.mcap.unfinished").is_file());
    let repaired = BagReader::open_quiet(&bag).unwrap();
    assert_eq!(repaired.recovery().count(), 0);
    assert_eq!(repaired.messages().count() as u64, rec.messages);
    // The scene, which `analyze` takes its geometry from, survives the repair.
    assert_eq!(repaired.custom_data().get("heapflow_scene"), scene.as_ref());

    let (total, printed) = third_party_count(&bag, &work.path().join("repaired.json"));
    assert_eq!(total, rec.messages, "{printed}");
    // A second repair has nothing to do.
    assert!(matches!(
        repair(&bag),
        Ok(heapflow::io::bag::Repaired::AlreadyFinished)
    ));
    damaged_chunks_are_dropped_by_repair(work.path(), &data, &bag);
}

/// (topic, log time) of every message of the bag at `dir`.
fn message_keys(dir: &Path) -> Vec<(String, u64)> {
    BagReader::open_quiet(dir)
        .unwrap()
        .messages()
        .map(|m| {
            let m = m.unwrap();
            (m.topic, m.log_time_ns)
        })
        .collect()
}

/// Flips a byte inside the second chunk of the killed MCAP file `killed` (a copy in
/// `work`), runs `heapflow bag repair` on it and checks that exactly that chunk's
/// messages are gone, that the line saying so names the chunk's offset and its message
/// count, and that rosbags and mcap read the rest; then the same for a chunk of the
/// finished bag `finished`.
fn damaged_chunks_are_dropped_by_repair(work: &Path, killed: &[u8], finished: &Path) {
    let whole = work.join("whole");
    std::fs::create_dir(&whole).unwrap();
    std::fs::write(whole.join("whole_0.mcap"), killed).unwrap();
    let all = message_keys(&whole);
    let mut cases = vec![("damaged", killed.to_vec())];
    let repaired = std::fs::read(finished.join("killed_0.mcap")).unwrap();
    cases.push(("damaged_finished", repaired));
    for (name, bytes) in cases {
        let found = chunks(&bytes);
        assert!(found.len() >= 3, "{name}: {} chunks", found.len());
        let (offset, lo, hi, len) = found[1];
        let mut bytes = bytes;
        bytes[offset + len / 2] ^= 0x10;
        let dir = work.join(name);
        std::fs::create_dir(&dir).unwrap();
        if name == "damaged_finished" {
            // As its metadata.yaml names it.
            std::fs::write(dir.join("killed_0.mcap"), &bytes).unwrap();
            std::fs::copy(finished.join("metadata.yaml"), dir.join("metadata.yaml")).unwrap();
        } else {
            std::fs::write(dir.join(format!("{name}_0.mcap")), &bytes).unwrap();
        }
        let refused = BagReader::open_quiet(&dir).unwrap_err().to_string();
        assert!(
            refused.contains(&format!("the chunk at byte {offset}")),
            "{name}: {refused}"
        );
        let out = Command::new(env!("CARGO_BIN_EXE_heapflow"))
            .args(["bag", "repair"])
            .arg(&dir)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        eprintln!("{name}: {text}");
        assert!(
            out.status.success(),
            "{name}: {text}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        // What is left is every message but one run: the damaged chunk's, in its span.
        let kept = message_keys(&dir);
        let first = all.iter().zip(&kept).take_while(|(a, b)| a == b).count();
        let lost = all.len() - kept.len();
        assert!(lost > 0, "{name}: nothing dropped\n{text}");
        assert_eq!(
            kept[first..],
            all[first + lost..],
            "{name}: more than one run lost"
        );
        assert_eq!(
            (all[first].1, all[first + lost - 1].1),
            (lo, hi),
            "{name}: the run lost is not the chunk's"
        );
        assert!(
            text.contains(&format!(
                "dropped the damaged chunk at byte {offset} ({lost} messages, log time {:.3} s \
                 to {:.3} s): ",
                lo as f64 * 1e-9,
                hi as f64 * 1e-9
            )),
            "{name}: {text}"
        );
        let (total, printed) = third_party_count(&dir, &work.join(format!("{name}.json")));
        assert_eq!(total, kept.len() as u64, "{name}: {printed}");
    }
}

#[test]
fn bag_repair_refuses_a_file_that_is_not_mcap() {
    let work = common::ScratchDir::new("repair_refuses");
    let dir = work.path().join("junk");
    std::fs::create_dir(&dir).unwrap();
    std::fs::write(dir.join("junk_0.mcap"), b"this is not an MCAP file at all").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_heapflow"))
        .args(["bag", "repair"])
        .arg(&dir)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("is not an MCAP file"), "{err}");
    assert!(dir.join("junk_0.mcap").is_file(), "the input was moved");
}

/// SIGKILL at 20 moments, on 1 and 2 threads by turns: the MCAP file's size at the kill
/// drawn from a fixed sequence (printed, so a failure can be rerun) between 20 kB and
/// 400 kB. Each time every closed chunk is recovered (the recovered messages end where
/// the last complete chunk ends), and the repaired bag opens in rosbags and mcap with
/// every recovered message.
#[test]
fn twenty_kills_at_random_moments_lose_only_the_open_chunk() {
    let work = common::ScratchDir::new("killed_bags");
    // Settled once: each trial then spends its time writing the bag.
    let pile = work.path().join("default.hfpile");
    let out = Command::new(env!("CARGO_BIN_EXE_heapflow"))
        .args(["pile", "--quiet", "--out"])
        .arg(&pile)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut state: u64 = 0x2545_f491_4f6c_dd1d;
    for trial in 0..20u32 {
        // xorshift64: a fixed sequence of kill sizes.
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        let bytes = 20_000 + state % 380_000;
        let threads = 1 + trial % 2;
        let bag = work.path().join(format!("k{trial}"));
        eprintln!("trial {trial}: kill at {bytes} bytes, {threads} threads");
        killed_sim(&bag, bytes, threads, Some(&pile));
        let data = std::fs::read(bag.join(format!("k{trial}_0.mcap"))).unwrap();
        let spans = chunk_spans(&data);
        let reader = BagReader::open_quiet(&bag).expect("heapflow reads a killed bag");
        let rec = reader.recovery().next().expect("recovered").clone();
        match spans.iter().map(|s| s.1).max() {
            Some(end) => assert_eq!(
                rec.span_ns.map(|s| s.1),
                Some(end),
                "trial {trial}: the recovered messages stop before the last closed chunk"
            ),
            None => assert_eq!(rec.messages, 0, "trial {trial}: no chunk closed"),
        }
        assert!(
            reader.custom_data().contains_key("heapflow_scene"),
            "trial {trial}"
        );
        drop(reader);
        if rec.messages == 0 {
            continue;
        }
        match repair(&bag) {
            Ok(heapflow::io::bag::Repaired::Rewritten { summary, .. }) => {
                assert_eq!(summary.message_count, rec.messages, "trial {trial}")
            }
            other => panic!("trial {trial}: {other:?}"),
        }
        let (total, printed) = third_party_count(&bag, &work.path().join(format!("k{trial}.json")));
        assert_eq!(total, rec.messages, "trial {trial}: {printed}");
        std::fs::remove_dir_all(&bag).unwrap();
    }
}
