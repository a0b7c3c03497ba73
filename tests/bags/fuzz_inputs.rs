//! Mutation fuzzing of every loader of outside bytes, on stable Rust: the scene and
//! launch YAML loaders, the profile CSV reader, the CDR decoders of every heapflow
//! message, the pile and checkpoint loaders (checksum recomputed after each mutation, so
//! the parser behind it is reached) and the MCAP bag reader. Seeds are real files: the
//! shipped launch configs, a small sim's bag, pile and checkpoint, encoded messages.
//!
//! Each case applies 1-4 mutations (bit flips, interesting bytes and integers, cuts,
//! copies, insertions) from a fixed xorshift stream, so a failure reruns the same way.
//! A loader may refuse an input; it must not panic, abort or run away with memory (the
//! process's peak RSS is checked at the end). `HEAPFLOW_FUZZ_CASES` sets the cases per
//! target (default 300; docs/reliability.md records a longer run).

use crate::common;
use heapflow::dem::codec::fnv1a;
use heapflow::dem::dim::Dim2;
use heapflow::io::bag::BagReader;
use heapflow::io::msgs::{
    Clock, FlowEstimate, NdtFit, PointCloud2, ProfileScan, ShearBand, VelocityProfile,
    VibrationState,
};
use heapflow::io::{cdr, checkpoint};
use heapflow::scene::Scene;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

/// Fixed pseudo-random stream (xorshift64).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const INTERESTING: [u64; 10] = [
    0,
    1,
    0x7F,
    0xFF,
    0x7FFF_FFFF,
    0xFFFF_FFFF,
    1 << 31,
    1 << 62,
    u64::MAX,
    0x7FF0_0000_0000_0000, // f64 +inf
];

/// `seed` with 1-4 random mutations.
fn mutate(rng: &mut Rng, seed: &[u8]) -> Vec<u8> {
    let mut v = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        let len = v.len();
        match rng.below(6) {
            0 if len > 0 => {
                let i = rng.below(len);
                v[i] ^= 1 << rng.below(8);
            }
            1 if len > 0 => {
                let i = rng.below(len);
                v[i] = INTERESTING[rng.below(4)] as u8;
            }
            2 if len >= 8 => {
                let i = rng.below(len - 7);
                let x = INTERESTING[rng.below(INTERESTING.len())];
                let w = if rng.below(2) == 0 { 4 } else { 8 };
                v[i..i + w].copy_from_slice(&x.to_le_bytes()[..w]);
            }
            3 => v.truncate(rng.below(len + 1)),
            4 if len > 0 => {
                let (a, n) = (rng.below(len), 1 + rng.below(64));
                let piece: Vec<u8> = v[a..(a + n).min(len)].to_vec();
                let at = rng.below(len + 1);
                v.splice(at..at, piece);
            }
            _ => {
                let at = rng.below(len + 1);
                let junk: Vec<u8> = (0..1 + rng.below(16)).map(|_| rng.next() as u8).collect();
                v.splice(at..at, junk);
            }
        }
    }
    v
}

/// The body mutated and the trailing checksum (FNV-1a, as pile and checkpoint files end
/// with) made right again.
fn mutate_summed(rng: &mut Rng, file: &[u8]) -> Vec<u8> {
    let mut body = mutate(rng, &file[..file.len() - 8]);
    let sum = fnv1a(&body);
    body.extend_from_slice(&sum.to_le_bytes());
    body
}

fn cases() -> usize {
    std::env::var("HEAPFLOW_FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(300)
}

/// Runs `target` on `cases()` mutants of the seeds; returns (cases, refused). A panic
/// fails the test with the input saved beside the work files.
fn fuzz(
    name: &str,
    work: &Path,
    seeds: &[Vec<u8>],
    rng: &mut Rng,
    mutator: fn(&mut Rng, &[u8]) -> Vec<u8>,
    mut target: impl FnMut(&[u8]) -> bool,
) -> (usize, usize) {
    let n = cases();
    let mut refused = 0;
    for case in 0..n {
        let input = mutator(rng, &seeds[case % seeds.len()]);
        match catch_unwind(AssertUnwindSafe(|| target(&input))) {
            Ok(ok) => refused += usize::from(!ok),
            Err(_) => {
                let saved = work.join(format!("crash-{name}-{case}.bin"));
                std::fs::write(&saved, &input).unwrap();
                panic!(
                    "{name}: case {case} panicked; input saved as {}",
                    saved.display()
                );
            }
        }
    }
    eprintln!("fuzz {name}: {n} cases, {refused} refused, no panic");
    (n, refused)
}

/// [kB] the peak resident set of this process (VmHWM).
fn peak_rss_kb() -> u64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap();
    s.lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap()
}

fn heapflow(args: &[&str], dir: &Path) {
    let r = common::heapflow_in(dir, args);
    assert!(r.ok(), "{}", r.text());
}

/// A CDR decoder under test: whether the bytes decode.
type Decoder = fn(&[u8]) -> bool;

fn cdr_seed<T: serde::Serialize>(m: &T) -> Vec<u8> {
    cdr::to_vec(m).unwrap()
}

fn decodes<T: serde::de::DeserializeOwned>(b: &[u8]) -> bool {
    cdr::from_slice::<T>(b).is_ok()
}

#[test]
fn every_loader_survives_mutated_inputs() {
    let work = common::ScratchDir::new("fuzz_inputs");
    let w = work.path();
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let root = common::repo_root();

    // Scene and launch YAML: the shipped configs.
    let yaml: Vec<Vec<u8>> = std::fs::read_dir(root.join("launch_configs"))
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "yaml"))
        .map(|p| std::fs::read(p).unwrap())
        .collect();
    assert!(yaml.len() >= 5);
    fuzz("scene_yaml", w, &yaml, &mut rng, mutate, |b| {
        Scene::from_yaml_str(&String::from_utf8_lossy(b), "fuzz.yaml").is_ok()
    });
    fuzz("launch_yaml", w, &yaml, &mut rng, mutate, |b| {
        heapflow::ros::launch_file::LaunchFile::parse(&String::from_utf8_lossy(b), "fuzz.yaml", w)
            .is_ok()
    });

    // Profile CSV.
    let mut csv = String::from("time_s");
    for i in 0..40 {
        csv.push_str(&format!(", {:.3}", i as f64 * 0.05));
    }
    csv.push('\n');
    for t in 0..6 {
        csv.push_str(&format!("{:.2}", t as f64 * 0.02));
        for i in 0..40 {
            if i % 7 == 3 {
                csv.push_str(", nan");
            } else {
                csv.push_str(&format!(", {:.3}", 5.0 - 0.1 * i as f64));
            }
        }
        csv.push('\n');
    }
    fuzz(
        "profile_csv",
        w,
        &[csv.into_bytes()],
        &mut rng,
        mutate,
        |b| heapflow::analysis::io::parse_profile_csv(b, Path::new("fuzz.csv"), 1).is_ok(),
    );

    // CDR of every heapflow message.
    let scan = ProfileScan {
        heights: vec![0.001, f32::NAN, 0.002],
        intensities: vec![1.0, 0.0, 1.0],
        ..Default::default()
    };
    let targets: [(&str, Vec<u8>, Decoder); 8] = [
        ("cdr_profile_scan", cdr_seed(&scan), decodes::<ProfileScan>),
        (
            "cdr_vibration",
            cdr_seed(&VibrationState::default()),
            decodes::<VibrationState>,
        ),
        ("cdr_clock", cdr_seed(&Clock::default()), decodes::<Clock>),
        (
            "cdr_flow",
            cdr_seed(&FlowEstimate::default()),
            decodes::<FlowEstimate>,
        ),
        (
            "cdr_ndt_fit",
            cdr_seed(&NdtFit::default()),
            decodes::<NdtFit>,
        ),
        (
            "cdr_velocity_profile",
            cdr_seed(&VelocityProfile::default()),
            decodes::<VelocityProfile>,
        ),
        (
            "cdr_shear_band",
            cdr_seed(&ShearBand::default()),
            decodes::<ShearBand>,
        ),
        (
            "cdr_point_cloud2",
            cdr_seed(&PointCloud2::default()),
            decodes::<PointCloud2>,
        ),
    ];
    for (name, seed, f) in targets {
        fuzz(name, w, &[seed], &mut rng, mutate, f);
    }

    // A small sim's pile, checkpoint and bag.
    std::fs::write(w.join("small.yaml"), common::SMALL_PILE_SCENE).unwrap();
    heapflow(
        &["pile", "small.yaml", "--quiet", "--out", "small.hfpile"],
        w,
    );
    heapflow(
        &[
            "sim",
            "small.yaml",
            "--quiet",
            "--duration",
            "0.3",
            "--pile",
            "small.hfpile",
            "--out",
            "bag",
        ],
        w,
    );
    heapflow(
        &[
            "sim",
            "small.yaml",
            "--quiet",
            "--duration",
            "0.3",
            "--pile",
            "small.hfpile",
            "--checkpoint-every",
            "0.1",
            "--stop-after-checkpoint",
            "1",
            "--out",
            "ck",
        ],
        w,
    );
    let scene = Scene::from_yaml_str(common::SMALL_PILE_SCENE, "small.yaml").unwrap();
    let fingerprint = heapflow::tier::dem::pile_fingerprint(&scene);
    let pile = std::fs::read(w.join("small.hfpile")).unwrap();
    let mutant = w.join("mutant.hfpile");
    fuzz("pile", w, &[pile], &mut rng, mutate_summed, |b| {
        std::fs::write(&mutant, b).unwrap();
        heapflow::dem::snapshot::load::<Dim2>(&mutant, &fingerprint).is_ok()
    });
    let ck = std::fs::read(w.join("ck/heapflow-checkpoint.bin")).unwrap();
    fuzz("checkpoint", w, &[ck], &mut rng, mutate_summed, |b| {
        checkpoint::decode(Path::new("fuzz.bin"), b).is_ok()
    });
    let mcap = std::fs::read(w.join("bag/bag_0.mcap")).unwrap();
    let lone = w.join("mutant.mcap");
    fuzz("mcap", w, &[mcap], &mut rng, mutate, |b| {
        std::fs::write(&lone, b).unwrap();
        match BagReader::open_quiet(&lone) {
            Ok(r) => r.messages().all(|m| m.is_ok()),
            Err(_) => false,
        }
    });

    // Bounded memory: no mutant made the process grow past this.
    let peak = peak_rss_kb();
    eprintln!("fuzz: peak RSS {peak} kB");
    assert!(peak < 2_000_000, "peak RSS {peak} kB");
}
