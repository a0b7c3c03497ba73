//! Bags damaged after they were written (issue 16, item 3): single-bit flips inside a
//! zstd chunk of a bag that `heapflow sim` wrote. `analyze` and `play` must refuse each
//! one, naming the file and the chunk's byte offset, never read it as other data (rc 0)
//! nor abort on a flipped length (rc 134).

use crate::common::{self, ScratchDir, netns::netns_script_without_peer};
use std::fs;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// (offset, length) of each top-level chunk record of the MCAP file `data`.
fn chunks(data: &[u8]) -> Vec<(usize, usize)> {
    let (mut pos, mut out) = (8, Vec::new());
    while pos + 9 <= data.len() - 8 {
        let len = u64::from_le_bytes(data[pos + 1..pos + 9].try_into().unwrap()) as usize;
        if data[pos] == 0x06 {
            out.push((pos, len));
        }
        pos += 9 + len;
    }
    out
}

/// Copies the bag directory `bag` to `to`, with bit `bit` of byte `at` of its MCAP file
/// flipped.
fn flipped_copy(bag: &Path, to: &Path, at: usize, bit: u8) {
    fs::create_dir_all(to).unwrap();
    for e in fs::read_dir(bag).unwrap() {
        let p = e.unwrap().path();
        let mut bytes = fs::read(&p).unwrap();
        if p.extension().is_some_and(|x| x == "mcap") {
            bytes[at] ^= 1 << bit;
        }
        fs::write(to.join(p.file_name().unwrap()), bytes).unwrap();
    }
}

#[test]
fn bit_flips_in_a_zstd_chunk_are_refused_by_analyze_and_play() {
    let work = ScratchDir::new("damaged_bags");
    let scene = work.path().join("scene.yaml");
    fs::write(&scene, common::SMALL_PILE_SCENE).unwrap();
    let bag = work.path().join("bag");
    common::run(
        common::heapflow_command(&["sim".as_ref(), scene.as_os_str()])
            .args(["--duration", "0.5", "--quiet", "--out"])
            .arg(&bag),
    )
    .expect_ok();
    let mcap_name = fs::read_dir(&bag)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .find(|n| n.to_string_lossy().ends_with(".mcap"))
        .unwrap();
    let data = fs::read(bag.join(&mcap_name)).unwrap();
    let (chunk, len) = chunks(&data)[0];
    assert!(
        len > 1000,
        "a chunk of {len} bytes is too small to flip inside"
    );
    // The chunk's records length field (its high bytes: a length of 2^49 and more,
    // which once made analyze abort on allocation), then bits across its zstd data.
    // Body: 3 u64 and a u32, "zstd" with its u32 length, then the records' u64 length.
    let records_len_at = chunk + 9 + 36;
    let mut flips: Vec<(usize, u8)> = vec![(records_len_at + 2, 1), (records_len_at + 6, 1)];
    flips.extend((1..=6).map(|k| (chunk + 60 + k * (len - 80) / 7, (k % 8) as u8)));
    let mut damaged: Vec<PathBuf> = Vec::new();
    for (i, &(at, bit)) in flips.iter().enumerate() {
        let copy = work.path().join(format!("flip{i}"));
        flipped_copy(&bag, &copy, at, bit);
        let out = work.path().join(format!("out{i}"));
        let o = common::run(
            common::heapflow_command(&["analyze".as_ref(), copy.as_os_str()])
                .arg("--out")
                .arg(&out),
        );
        assert_eq!(o.code(), Some(1), "flip at byte {at}: {}", o.text());
        let err = o.stderr();
        assert!(
            err.contains(&mcap_name.to_string_lossy().into_owned())
                && err.contains(&format!("chunk at byte {chunk}")),
            "flip at byte {at}: the error names no file and chunk offset {chunk}: {err}"
        );
        damaged.push(copy);
    }
    // play speaks DDS: from a loopback-only namespace.
    let script: String = damaged
        .iter()
        .map(|d| format!("\"$HEAPFLOW\" play '{}'; echo \"rc=$?\"\n", d.display()))
        .collect();
    let out = netns_script_without_peer(&script, Duration::from_secs(120), &[]);
    let text = common::describe(&out);
    assert_eq!(text.matches("rc=1\n").count(), flips.len(), "{text}");
    assert_eq!(
        text.matches(&format!("chunk at byte {chunk}")).count(),
        flips.len(),
        "{text}"
    );
}
