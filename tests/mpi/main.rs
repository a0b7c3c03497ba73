//! The MPI domain decomposition (cargo feature `mpi`): `mpirun -np 2` runs of small
//! scenes against the same scene in one process, inside the loopback-only network
//! namespace (tests/common/netns.rs), on shared memory (`--mca btl self,vader`).
//!
//! Each scene puts grains on both sides of the cut the decomposition makes (the slabs
//! are cut at the median of the free grains' x, by 1 d columns), records `/grains`
//! densely, and compares the two bags grain by grain: positions within [`TOL_M`]. The
//! bad setups must fail with a message that says what is wrong.
//!
//! Needs OpenMPI (`apt-get install openmpi-bin libopenmpi-dev`); without `mpirun` the
//! tests fail and say so.

#[path = "../common/mod.rs"]
mod common;

use common::netns::netns_script_without_peer;
use common::{ScratchDir, heapflow_exe};
use heapflow::BagReader;
use heapflow::io::msgs::{PointCloud2, VibrationState};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

/// [m] largest position difference allowed between the one-process and the two-rank
/// run: the sums of the forces on a grain run in another order (its pairs are split
/// between the ranks), so the runs agree to rounding, amplified by the collisions.
const TOL_M: f64 = 1e-9;

/// The mpirun line of the tests: two ranks on this machine's two cores (or fewer),
/// over shared memory only.
const MPIRUN: &str = "mpirun --allow-run-as-root --oversubscribe --mca btl self,vader --mca btl_vader_single_copy_mechanism none";

/// Per grain id at each `/grains` stamp: (x, y, z) [m].
type Clouds = BTreeMap<u64, BTreeMap<u32, [f64; 3]>>;

fn clouds(bag: &Path) -> Clouds {
    let r = BagReader::open_quiet(bag).unwrap_or_else(|e| panic!("{}: {e}", bag.display()));
    let mut out = Clouds::new();
    for (t, c) in r.read::<PointCloud2>("/grains").expect("a /grains topic") {
        let mut m = BTreeMap::new();
        for p in c.data.chunks(c.point_step as usize) {
            let f = |k: usize| f32::from_le_bytes(p[4 * k..4 * k + 4].try_into().unwrap()) as f64;
            let id = u32::from_le_bytes(p[28..32].try_into().unwrap());
            m.insert(id, [f(0), f(1), f(2)]);
        }
        out.insert(t, m);
    }
    out
}

fn vibration(bag: &Path) -> Vec<(u64, u32, u32)> {
    let r = BagReader::open_quiet(bag).unwrap_or_else(|e| panic!("{}: {e}", bag.display()));
    r.read::<VibrationState>("/vibration")
        .expect("a /vibration topic")
        .into_iter()
        .map(|(t, v)| (t, v.grains_on_disk, v.grains_removed))
        .collect()
}

/// Runs `scene` (YAML text) in one process and on `ranks` ranks; returns both bag
/// directories. Panics with both outputs when a run fails.
fn both(dir: &ScratchDir, scene: &str, ranks: usize) -> (std::path::PathBuf, std::path::PathBuf) {
    let yaml = dir.path().join("scene.yaml");
    std::fs::write(&yaml, scene).unwrap();
    let (one, many) = (dir.path().join("one"), dir.path().join("many"));
    let exe = heapflow_exe().display().to_string();
    let script = format!(
        "set -e\ncommand -v mpirun >/dev/null || {{ echo 'no mpirun: apt-get install openmpi-bin libopenmpi-dev' >&2; exit 3; }}\n\
         '{exe}' sim '{y}' --out '{o}' --quiet --threads 1\n\
         {MPIRUN} -np {ranks} '{exe}' sim '{y}' --out '{m}' --quiet --threads 1\n",
        y = yaml.display(),
        o = one.display(),
        m = many.display(),
    );
    let out = netns_script_without_peer(&script, Duration::from_secs(300), &[]);
    assert!(
        out.status.success(),
        "runs failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (one, many)
}

/// Runs `args` under `mpirun -np ranks` (or the MPMD `line` as given) and returns
/// (success, stdout + stderr).
fn mpirun(line: &str) -> (bool, String) {
    let script = format!(
        "command -v mpirun >/dev/null || {{ echo 'no mpirun: apt-get install openmpi-bin libopenmpi-dev' >&2; exit 3; }}\n{MPIRUN} {line}\n"
    );
    let out = netns_script_without_peer(&script, Duration::from_secs(300), &[]);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert_ne!(out.status.code(), Some(3), "{text}");
    (out.status.success(), text)
}

/// The largest difference [m] between the two runs' grains over all stamps, after
/// checking that both have the same stamps and the same grains at each.
fn max_difference(a: &Clouds, b: &Clouds) -> f64 {
    assert_eq!(
        a.keys().collect::<Vec<_>>(),
        b.keys().collect::<Vec<_>>(),
        "the /grains stamps differ"
    );
    let mut worst = 0.0f64;
    for (t, ga) in a {
        let gb = &b[t];
        assert_eq!(
            ga.keys().collect::<Vec<_>>(),
            gb.keys().collect::<Vec<_>>(),
            "the grains at {t} ns differ"
        );
        for (id, pa) in ga {
            let pb = gb[id];
            for k in 0..3 {
                worst = worst.max((pa[k] - pb[k]).abs());
            }
        }
    }
    worst
}

/// A scene of explicit grains (2D unless `dim` says 3), on a base of radius `base_mm`
/// [mm] or none, each `grains` line one `{x_mm: .., ...}` map.
fn scene(dim: u8, base_mm: Option<f64>, duration_s: f64, grains: &[String]) -> String {
    let base = match base_mm {
        Some(r) => format!("base: {{enabled: true, radius_mm: {r}}}"),
        None => "base: {enabled: false}".to_string(),
    };
    let list: String = grains.iter().map(|g| format!("      - {g}\n")).collect();
    format!(
        "heapflow_sim:\n  ros__parameters:\n    dimension: {dim}\n    seed: 1\n    \
         duration_s: {duration_s}\n    grains_topic_rate_hz: 10000.0\n    \
         grain: {{diameter_mm: 0.5}}\n    \
         contact: {{k_n: 1.0e4, kt_over_kn: 0.2857, friction: 0.8, restitution: 0.8}}\n    \
         integrator: {{dt_over_tcol: 0.05}}\n    \
         vibration: {{amplitude_mm: 0.0, ramp_s: 0.0}}\n    \
         velocity_profile: {{enabled: false}}\n    {base}\n    grains:\n{list}"
    )
}

fn grain(x_d: f64, z_d: f64, vx_mm_s: f64) -> String {
    // d = 0.5 mm.
    format!(
        "{{x_mm: {}, y_mm: 0.0, z_mm: {}, vx_mm_s: {vx_mm_s}, diameter_mm: 0.5}}",
        0.5 * x_d,
        0.5 * z_d
    )
}

/// Grains far out on both sides (falling freely) so that the cut falls at x = 0.
fn ballast() -> Vec<String> {
    vec![grain(-4.5, 20.0, 0.0), grain(4.5, 20.0, 0.0)]
}

/// The `k`-th of the scene's free grains (ids follow the base's, in list order) in
/// `cloud`: its position [m].
fn nth(cloud: &BTreeMap<u32, [f64; 3]>, first: u32, k: u32) -> [f64; 3] {
    cloud[&(first + k)]
}

/// The id of the first free grain: the smallest at the first stamp.
fn first_id(c: &Clouds) -> u32 {
    *c.values().next().unwrap().keys().next().unwrap()
}

fn assert_same(one: &Path, many: &Path) -> f64 {
    let d = max_difference(&clouds(one), &clouds(many));
    assert!(
        d <= TOL_M,
        "positions differ by {d:e} m (allowed {TOL_M:e})"
    );
    assert_eq!(
        vibration(one),
        vibration(many),
        "/vibration (grain counts) differ"
    );
    d
}

#[test]
fn a_collision_across_the_domain_boundary_is_the_one_process_collision() {
    let dir = ScratchDir::new("mpi-collision");
    // Two grains 1.1 d apart on either side of the cut, closing at 0.4 m/s: they touch
    // after 0.13 ms and bounce back.
    let mut g = ballast();
    g.push(grain(-0.55, 10.0, 200.0));
    g.push(grain(0.55, 10.0, -200.0));
    let (one, many) = both(&dir, &scene(2, None, 0.0008, &g), 2);
    assert_same(&one, &many);
    let c = clouds(&many);
    let (f, last) = (first_id(&c), c.values().last().unwrap());
    let (a, b) = (nth(last, f, 2)[0], nth(last, f, 3)[0]);
    assert!(
        a < -0.3e-3 && b > 0.3e-3,
        "the grains did not bounce back: x = {a}, {b} m"
    );
}

/// Regression: only rank 0 makes profiles and clouds, and each rank stopped stepping
/// where its own outputs were due, so at a step with only /grains due rank 0 stopped and
/// waited in a reduction while rank 1 stepped on and waited in a neighbour exchange:
/// the runs hung before their first output (600 s, not one message). Now every rank
/// stops wherever any schedule is due. /grains at 10 kHz and /vibration at 1 kHz make
/// such steps from the first output on.
#[test]
fn ranks_stop_together_where_only_rank_0_has_an_output() {
    let dir = ScratchDir::new("mpi-lockstep");
    let mut g = ballast();
    g.push(grain(-2.0, 10.0, 0.0));
    g.push(grain(2.0, 10.0, 0.0));
    let yaml = scene(2, None, 0.0005, &g).replace(
        "    grains:\n",
        "    vibration_rate_hz: 1000.0\n    grains:\n",
    );
    let (one, many) = both(&dir, &yaml, 2);
    assert_same(&one, &many);
    assert!(
        clouds(&many).len() >= 5,
        "too few /grains clouds in {}",
        many.display()
    );
}

#[test]
fn a_grain_crossing_the_boundary_migrates_and_moves_on() {
    let dir = ScratchDir::new("mpi-crossing");
    // 3D: a grain at 1 m/s crosses x = 0 (a migration at some rebuild) and hits a
    // resting one on the other side.
    let mut g = vec![
        "{x_mm: -2.25, y_mm: 0.0, z_mm: 10.0, diameter_mm: 0.5}".to_string(),
        "{x_mm: 2.25, y_mm: 0.0, z_mm: 10.0, diameter_mm: 0.5}".to_string(),
    ];
    g.push("{x_mm: -0.1, y_mm: 0.1, z_mm: 10.0, vx_mm_s: 1000.0, diameter_mm: 0.5}".into());
    g.push("{x_mm: 0.6, y_mm: 0.0, z_mm: 10.0, diameter_mm: 0.5}".into());
    let (one, many) = both(&dir, &scene(3, None, 0.0008, &g), 2);
    assert_same(&one, &many);
    let c = clouds(&many);
    let f = first_id(&c);
    let (first, last) = (c.values().next().unwrap(), c.values().last().unwrap());
    assert!(
        nth(first, f, 2)[0] < 0.0 && nth(last, f, 2)[0] > 0.0,
        "grain 2 did not cross x = 0"
    );
    assert!(nth(last, f, 3)[0] > 0.61e-3, "grain 3 was not hit");
}

#[test]
fn contact_history_survives_migration() {
    let dir = ScratchDir::new("mpi-history");
    // A disk rolling on the base across x = 0: its frictional contacts with the base
    // grains carry tangential history from one rank to the other. Two more disks rest
    // on the base far out on both sides, so the cut falls at x = 0.
    let mut g = vec![grain(-6.0, 0.55, 0.0), grain(6.0, 0.55, 0.0)];
    g.push(grain(-0.15, 0.55, 100.0));
    let (one, many) = both(&dir, &scene(2, Some(5.0), 0.001, &g), 2);
    let d = assert_same(&one, &many);
    let c = clouds(&many);
    let f = first_id(&c);
    let (first, last) = (c.values().next().unwrap(), c.values().last().unwrap());
    let (x0, end) = (nth(first, f, 2)[0], nth(last, f, 2));
    assert!(
        x0 < 0.0 && end[0] > 0.0,
        "the rolling disk did not cross x = 0 ({x0} to {} m)",
        end[0]
    );
    assert!(
        end[2] < 0.6e-3,
        "the rolling disk left the base (z = {} m)",
        end[2]
    );
    eprintln!("largest difference {d:e} m");
}

#[test]
fn grains_leave_at_the_rim_from_either_rank() {
    let dir = ScratchDir::new("mpi-rim");
    // On a base of radius 3 mm (6 d): a disk on each side runs off the edge.
    let mut g = vec![grain(-5.5, 0.55, -300.0), grain(5.5, 0.55, 300.0)];
    g.push(grain(-0.8, 0.55, 0.0));
    g.push(grain(0.8, 0.55, 0.0));
    let (one, many) = both(&dir, &scene(2, Some(3.0), 0.0012, &g), 2);
    assert_same(&one, &many);
    let v = vibration(&many);
    let (_, on_disk, removed) = *v.last().unwrap();
    assert_eq!(
        (on_disk, removed),
        (2, 2),
        "both runaways should have left the disk"
    );
}

#[test]
fn the_default_pile_bag_matches_the_one_process_bag() {
    let dir = ScratchDir::new("mpi-default");
    // The default 2D scene (a settled cone of 270 disks), vibrated for 0.6 ms (110
    // steps: the ranks wait for each other several times a step, which an oversubscribed
    // machine makes slow).
    let default = std::fs::read_to_string(common::repo_root().join("launch_configs/default.yaml"))
        .unwrap()
        .replace("duration_s: 2.0 ", "duration_s: 0.0004 ")
        .replace("ramp_s: 0.25", "ramp_s: 0.0002")
        .replace(
            "grains_topic_rate_hz: 0.0 ",
            "grains_topic_rate_hz: 10000.0 ",
        );
    assert!(
        default.contains("duration_s: 0.0004 ") && default.contains("rate_hz: 10000.0 "),
        "default.yaml changed its duration or grains lines"
    );
    let (one, many) = both(&dir, &default, 2);
    let d = max_difference(&clouds(&one), &clouds(&many));
    assert!(d <= TOL_M, "positions differ by {d:e} m");
    assert_eq!(vibration(&one), vibration(&many));
}

#[test]
fn more_ranks_than_the_pile_can_be_cut_into_is_refused() {
    let dir = ScratchDir::new("mpi-narrow");
    let yaml = dir.path().join("scene.yaml");
    std::fs::write(&yaml, scene(2, None, 0.01, &ballast())).unwrap();
    let exe = heapflow_exe().display().to_string();
    let (ok, text) = mpirun(&format!(
        "-np 3 '{exe}' sim '{}' --out '{}' --quiet",
        yaml.display(),
        dir.path().join("bag").display()
    ));
    assert!(!ok, "three ranks on two grains ran:\n{text}");
    assert!(
        text.contains("cannot be cut into 3 slabs") && text.contains("run on fewer ranks"),
        "{text}"
    );
}

#[test]
fn ranks_that_disagree_on_the_scene_are_refused() {
    let dir = ScratchDir::new("mpi-disagree");
    let exe = heapflow_exe().display().to_string();
    let out = |k: usize| dir.path().join(format!("bag{k}")).display().to_string();
    let (ok, text) = mpirun(&format!(
        "-np 1 '{exe}' sim --duration 0.01 --seed 1 --out '{}' --quiet : -np 1 '{exe}' sim --duration 0.01 --seed 2 --out '{}' --quiet",
        out(0),
        out(1)
    ));
    assert!(!ok, "ranks with other seeds ran:\n{text}");
    assert!(text.contains("ranks disagree on the scene"), "{text}");
}

/// Positions [d] by id of the free grains in the checkpoint of the bag directory `dir`.
fn checkpoint_positions(dir: &Path) -> BTreeMap<u32, [f64; 3]> {
    use heapflow::dem::codec::Dec;
    let ck = heapflow::io::checkpoint::read(dir).unwrap_or_else(|e| panic!("{e}"));
    let mut d = Dec::new(&ck.tier);
    d.u32().expect("a DEM state version");
    let w = heapflow::dem::state::decode::<heapflow::Dim3>(&mut d).expect("a 3D world state");
    let g = &w.grains;
    (g.n_static..g.len())
        .map(|i| (g.id[i], [g.pos[i][0], g.pos[i][1], g.pos[i][2]]))
        .collect()
}

/// The measurement of docs/scaling.md ("same physics"): `HEAPFLOW_MPI_RMS_STEPS` steps
/// (default 10 000) of launch_configs/bench_3d.yaml from the settled pile
/// `HEAPFLOW_MPI_RMS_PILE` on one process and on two ranks; the gathered states (a
/// checkpoint each) must agree to 1e-9 d RMS, with the same grains. Long: run it by
/// hand (`-- --ignored rms`).
#[test]
#[ignore]
fn rms_bench_3d_one_against_two_ranks() {
    let pile = std::env::var("HEAPFLOW_MPI_RMS_PILE")
        .expect("set HEAPFLOW_MPI_RMS_PILE to a settled bench_3d pile (heapflow pile)");
    let steps: f64 = std::env::var("HEAPFLOW_MPI_RMS_STEPS").map_or(1e4, |s| s.parse().unwrap());
    // The scene's step [s] (bench_3d.yaml's header).
    let dt_s = 3.18e-6;
    let every = steps * dt_s;
    let dir = ScratchDir::new("mpi-rms");
    let exe = heapflow_exe().display().to_string();
    let scene = common::repo_root().join("launch_configs/bench_3d.yaml");
    let (one, many) = (dir.path().join("one"), dir.path().join("many"));
    let args = |out: &Path| {
        format!(
            "sim '{}' --pile '{pile}' --duration 1 --checkpoint-every {every} \
             --stop-after-checkpoint 1 --quiet --threads 1 --out '{}'",
            scene.display(),
            out.display()
        )
    };
    let script = format!(
        "set -e\n'{exe}' {}\n{MPIRUN} -np 2 '{exe}' {}\n",
        args(&one),
        args(&many)
    );
    let t0 = std::time::Instant::now();
    let out = netns_script_without_peer(&script, Duration::from_secs(3600), &[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (a, b) = (checkpoint_positions(&one), checkpoint_positions(&many));
    assert_eq!(
        a.keys().collect::<Vec<_>>(),
        b.keys().collect::<Vec<_>>(),
        "other grains on the disk"
    );
    let sum2: f64 = a
        .iter()
        .map(|(id, p)| (0..3).map(|k| (p[k] - b[id][k]).powi(2)).sum::<f64>())
        .sum();
    let rms = (sum2 / a.len() as f64).sqrt();
    eprintln!(
        "{steps} steps, {} grains: RMS position difference {rms:e} d ({:.0} s)",
        a.len(),
        t0.elapsed().as_secs_f64()
    );
    assert!(rms <= 1e-9, "RMS {rms:e} d");
}
