//! `heapflow campaign` as a user runs it: a tiny campaign (two conditions, two seeds,
//! short runs of the default scene) end to end; Ctrl-C and `kill -9` in the middle,
//! then `--resume`; `--shard 1/2` + `2/2` + `--aggregate` giving the tables of one
//! unsharded run; and bad campaign files refused with the file and the key named.

use crate::common::{ScratchDir, heapflow_command, heapflow_run, launch_config};
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

/// Two conditions (e = 0.7, 0.8) x two seeds of the default scene, 1 s of vibration.
fn tiny_campaign(dir: &Path) -> PathBuf {
    let p = dir.join("tiny.yaml");
    std::fs::write(
        &p,
        format!(
            "campaign:\n  scene: {}\n  set: {{duration_s: 1.0}}\n  grid:\n    \
             contact.restitution: [0.7, 0.8]\n  seeds: 2\n",
            launch_config("default.yaml").display()
        ),
    )
    .unwrap();
    p
}

fn campaign_args<'a>(file: &'a Path, out: &'a Path, cache: &'a Path) -> Vec<&'a std::ffi::OsStr> {
    vec![
        "campaign".as_ref(),
        file.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        "--cache-dir".as_ref(),
        cache.as_os_str(),
        "--quiet".as_ref(),
    ]
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// runs.csv without the cost columns (times differ from run to run, and which run
/// settled a pile depends on which ran first).
fn physics_columns(runs_csv: &str) -> Vec<Vec<String>> {
    let mut lines = runs_csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let keep: Vec<usize> = (0..header.len())
        .filter(|&i| {
            let h = header[i];
            !(h.ends_with("_cpu_s")
                || h.ends_with("_wall_s")
                || h == "threads"
                || h == "settled_pile")
        })
        .collect();
    let mut rows: Vec<Vec<String>> =
        std::iter::once(header.iter().map(|s| s.to_string()).collect())
            .chain(lines.map(|l| l.split(',').map(str::to_string).collect()))
            .map(|r: Vec<String>| keep.iter().map(|&i| r[i].clone()).collect())
            .collect();
    rows[1..].sort();
    rows
}

fn finished_runs(store: &Path) -> usize {
    std::fs::read_dir(store).map_or(0, |d| {
        d.flatten()
            .filter(|e| !e.file_name().to_string_lossy().starts_with('.'))
            .filter(|e| e.path().join("status.json").is_file())
            .count()
    })
}

fn partial_runs(store: &Path) -> usize {
    std::fs::read_dir(store).map_or(0, |d| {
        d.flatten()
            .filter(|e| e.file_name().to_string_lossy().ends_with(".partial"))
            .count()
    })
}

/// Starts the campaign in its own process group (so that `kill -9` reaches its
/// workers too, as a scheduler's kill does).
fn spawn_campaign(file: &Path, out: &Path, cache: &Path, extra: &[&str]) -> Child {
    use std::os::unix::process::CommandExt;
    let mut args = campaign_args(file, out, cache);
    args.extend([OsStr::new("--jobs"), OsStr::new("1")]);
    args.extend(extra.iter().map(OsStr::new));
    heapflow_command(&args)
        .process_group(0)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("starting heapflow campaign")
}

fn wait_for_runs(store: &Path, n: usize, child: &mut Child) {
    let t0 = Instant::now();
    while finished_runs(store) < n {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the campaign ended before {n} runs were finished"
        );
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "no run finished in 300 s"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn signal_group(child: &Child, sig: nix::sys::signal::Signal) {
    let pid = nix::unistd::Pid::from_raw(child.id() as i32);
    nix::sys::signal::killpg(pid, sig).expect("signalling the campaign");
}

#[test]
fn a_tiny_campaign_resumes_after_ctrl_c_and_kill_and_shards_aggregate_to_the_same_table() {
    let dir = ScratchDir::new("campaign-tiny");
    let file = tiny_campaign(dir.path());
    let cache = dir.path().join("cache");

    // One unsharded run of the whole campaign: the reference tables.
    let whole = dir.path().join("whole");
    let r = heapflow_run(&campaign_args(&file, &whole, &cache));
    assert!(r.ok(), "{}", r.text());
    let runs_csv = read(&whole.join("runs.csv"));
    assert_eq!(runs_csv.lines().count(), 5, "{runs_csv}");
    assert_eq!(
        runs_csv.matches(",done,").count(),
        4,
        "every run is done:\n{runs_csv}"
    );
    let summary = read(&whole.join("summary.csv"));
    let rows: Vec<&str> = summary.lines().collect();
    assert_eq!(rows.len(), 3, "{summary}");
    assert!(
        rows[1].starts_with("0.7,") && rows[2].starts_with("0.8,"),
        "{summary}"
    );
    for run in std::fs::read_dir(whole.join("runs")).unwrap().flatten() {
        let p = run.path();
        if run.file_name().to_string_lossy().starts_with('.') {
            continue;
        }
        for f in [
            "status.json",
            "scene.yaml",
            "bag/metadata.yaml",
            "analysis/fit.json",
            "analysis/flow.csv",
        ] {
            assert!(p.join(f).is_file(), "{} has no {f}", p.display());
        }
    }
    assert!(whole.join("figures/c_vs_contact_restitution.png").is_file());
    // The pooled velocity-slope figure of each of the two conditions.
    for k in 1..=2 {
        let f = whole.join(format!("figures/pooled_velocity_slope_{k}.svg"));
        let svg = std::fs::read_to_string(&f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        assert!(svg.contains("(2 seeds)"), "{}", f.display());
    }
    // The figures pooled from the bags (Figs. 2a, 4e, 4h) per condition, and the two
    // conditions overlaid (Fig. 5), each a non-empty PNG and SVG.
    let mut pooled: Vec<String> = (1..=2)
        .flat_map(|k| {
            ["height_profiles", "velocity_profiles", "shear_band"]
                .map(|f| format!("pooled_{f}_{k}"))
        })
        .collect();
    pooled.extend([
        "conditions_velocity_slope".into(),
        "conditions_shear_band".into(),
    ]);
    for stem in &pooled {
        for ext in ["png", "svg"] {
            let f = whole.join(format!("figures/{stem}.{ext}"));
            let len = std::fs::metadata(&f).map_or(0, |m| m.len());
            assert!(len > 0, "{} is missing or empty", f.display());
        }
    }
    let svg = read(&whole.join("figures/pooled_height_profiles_1.svg"));
    assert!(
        svg.contains("mean ± σ of 2 seeds"),
        "no title in Fig. 2a's SVG"
    );
    // pooled.csv: a row per condition, every run's own a found again from its bag.
    let pooled_csv = read(&whole.join("pooled.csv"));
    let rows: Vec<Vec<&str>> = pooled_csv.lines().map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 3, "{pooled_csv}");
    let col = |name: &str| rows[0].iter().position(|h| *h == name).unwrap();
    for r in &rows[1..] {
        assert_eq!(r[col("seeds_bag")], "2", "{pooled_csv}");
        assert_eq!(
            r[col("runs_a_reproduced")],
            r[col("runs_with_a")],
            "{pooled_csv}"
        );
    }
    // pooled_shear_band.csv: one row per profile that entered a condition's pooled a.
    let profiles_csv = read(&whole.join("pooled_shear_band.csv"));
    let in_pooled: usize = rows[1..]
        .iter()
        .map(|r| r[col("profiles")].parse::<usize>().unwrap())
        .sum();
    assert!(in_pooled > 0, "{pooled_csv}");
    assert_eq!(
        profiles_csv.lines().count(),
        in_pooled + 1,
        "{profiles_csv}"
    );
    for l in profiles_csv.lines().skip(1) {
        let h_s_over_h: f64 = l.rsplit(',').nth(1).unwrap().parse().unwrap();
        assert!(h_s_over_h.is_finite() && h_s_over_h > 0.0, "{l}");
    }

    // A second start without --resume is refused; with it, nothing is run again.
    let again = heapflow_run(&campaign_args(&file, &whole, &cache));
    assert!(
        !again.ok() && again.stderr().contains("--resume"),
        "{}",
        again.text()
    );
    let mut args = campaign_args(&file, &whole, &cache);
    args.push("--resume".as_ref());
    let resumed = heapflow_run(&args);
    assert!(resumed.ok(), "{}", resumed.text());
    assert!(
        resumed
            .stdout()
            .contains("4 finished before, 0 analysed again, 0 done"),
        "{}",
        resumed.text()
    );

    // Ctrl-C after the first finished run: exit 130, the finished run kept, no
    // half-made run left, tables of what is finished.
    let broken = dir.path().join("broken");
    let store = broken.join("runs");
    let mut child = spawn_campaign(&file, &broken, &cache, &[]);
    wait_for_runs(&store, 1, &mut child);
    signal_group(&child, nix::sys::signal::Signal::SIGINT);
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{status}");
    let kept = finished_runs(&store);
    assert!((1..4).contains(&kept), "{kept} runs finished");
    assert_eq!(partial_runs(&store), 0, "Ctrl-C left a half-made run");
    assert_eq!(read(&broken.join("runs.csv")).lines().count(), 1 + kept);

    // kill -9 of the campaign and its worker while a run is half made.
    let mut child = spawn_campaign(&file, &broken, &cache, &["--resume"]);
    let t0 = Instant::now();
    while partial_runs(&store) == 0 && t0.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(20));
    }
    signal_group(&child, nix::sys::signal::Signal::SIGKILL);
    child.wait().unwrap();

    // --resume finishes the rest; the table is the unsharded one.
    let mut args = campaign_args(&file, &broken, &cache);
    args.push("--resume".as_ref());
    let r = heapflow_run(&args);
    assert!(r.ok(), "{}", r.text());
    assert_eq!(partial_runs(&store), 0);
    assert_eq!(read(&broken.join("summary.csv")), summary);
    assert_eq!(
        physics_columns(&read(&broken.join("runs.csv"))),
        physics_columns(&runs_csv)
    );

    // Two shards and --aggregate: the same tables as the unsharded run.
    let mut shards = Vec::new();
    for k in ["1/2", "2/2"] {
        let out = dir.path().join(format!("shard{}", &k[..1]));
        let mut args = campaign_args(&file, &out, &cache);
        args.extend([OsStr::new("--shard"), OsStr::new(k)]);
        let r = heapflow_run(&args);
        assert!(r.ok(), "{}", r.text());
        assert_eq!(finished_runs(&out.join("runs")), 2, "shard {k}");
        shards.push(out);
    }
    let merged = dir.path().join("merged");
    let mut args: Vec<&std::ffi::OsStr> = vec!["campaign".as_ref(), "--aggregate".as_ref()];
    args.extend(shards.iter().map(|s| s.as_os_str()));
    args.extend(["--out".as_ref(), merged.as_os_str()]);
    let r = heapflow_run(&args);
    assert!(r.ok(), "{}", r.text());
    assert_eq!(read(&merged.join("summary.csv")), summary);
    assert_eq!(read(&merged.join("pooled.csv")), pooled_csv);
    assert_eq!(read(&merged.join("pooled_shear_band.csv")), profiles_csv);
    assert_eq!(
        physics_columns(&read(&merged.join("runs.csv"))),
        physics_columns(&runs_csv)
    );

    // Another analysis in the campaign file: --resume analyses the finished runs again
    // from their bags (no new simulation) and the status says which analysis it holds.
    let text = read(&file).replace("  seeds: 2\n", "  seeds: 2\n  analysis: {times: every}\n");
    std::fs::write(&file, text).unwrap();
    let mut args = campaign_args(&file, &whole, &cache);
    args.push("--resume".as_ref());
    let r = heapflow_run(&args);
    assert!(r.ok(), "{}", r.text());
    assert!(
        r.stdout()
            .contains("0 finished before, 4 analysed again, 0 done"),
        "{}",
        r.text()
    );
    assert_ne!(read(&whole.join("summary.csv")), summary);
    for run in std::fs::read_dir(whole.join("runs")).unwrap().flatten() {
        let status = run.path().join("status.json");
        if status.is_file() {
            let s: serde_json::Value = serde_json::from_str(&read(&status)).unwrap();
            assert_eq!(s["analysis"]["times"], "every", "{}", status.display());
            let fit: serde_json::Value =
                serde_json::from_str(&read(&run.path().join("analysis/fit.json"))).unwrap();
            assert_eq!(fit["times"], "every", "{}", run.path().display());
        }
    }
}

#[test]
fn bad_campaign_files_and_shards_are_refused_naming_the_file_and_key() {
    let dir = ScratchDir::new("campaign-bad");
    let scene = launch_config("default.yaml");
    let cases = [
        (
            "unknown top key",
            format!(
                "campaign:\n  scene: {}\n  seeds: 2\n  gird: {{}}\n",
                scene.display()
            ),
            "gird",
        ),
        (
            "unknown scene key",
            format!(
                "campaign:\n  scene: {}\n  seeds: 2\n  grid:\n    contact.restitutio: [0.7]\n",
                scene.display()
            ),
            "contact.restitutio",
        ),
        (
            "out of range",
            format!(
                "campaign:\n  scene: {}\n  seeds: 2\n  grid:\n    contact.restitution: [1.7]\n",
                scene.display()
            ),
            "contact.restitution",
        ),
        (
            "empty list",
            format!(
                "campaign:\n  scene: {}\n  seeds: 2\n  grid:\n    contact.restitution: []\n",
                scene.display()
            ),
            "campaign.grid.contact.restitution",
        ),
        (
            "empty grid",
            format!(
                "campaign:\n  scene: {}\n  seeds: 2\n  grid: {{}}\n",
                scene.display()
            ),
            "campaign.grid",
        ),
        (
            "ragged zip",
            format!(
                "campaign:\n  scene: {}\n  seeds: 1\n  grid:\n    zip:\n      \
                 vibration.amplitude_mm: [0.02, 0.04]\n      vibration.frequency_hz: [200]\n",
                scene.display()
            ),
            "vibration.frequency_hz",
        ),
        (
            "no seeds",
            format!("campaign:\n  scene: {}\n  seeds: 0\n", scene.display()),
            "campaign.seeds",
        ),
        (
            "seed in the grid",
            format!(
                "campaign:\n  scene: {}\n  seeds: 1\n  grid:\n    seed: [1, 2]\n",
                scene.display()
            ),
            "campaign.grid.seed",
        ),
        (
            "a fit depth of zero",
            format!(
                "campaign:\n  scene: {}\n  seeds: 1\n  analysis: {{shear_band_depth_d: 0}}\n",
                scene.display()
            ),
            "campaign.analysis.shear_band_depth_d",
        ),
        (
            "missing scene",
            "campaign:\n  scene: no-such-scene.yaml\n  seeds: 1\n".to_string(),
            "campaign.scene",
        ),
    ];
    for (what, text, key) in cases {
        let file = dir.path().join("bad.yaml");
        std::fs::write(&file, &text).unwrap();
        let out = dir.path().join("out");
        let r = heapflow_run(&[
            "campaign".as_ref(),
            file.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
            "--dry-run".as_ref(),
        ]);
        assert!(!r.ok(), "{what}: accepted\n{}", r.text());
        let err = r.stderr();
        assert!(
            err.contains("bad.yaml") && err.contains(key),
            "{what}: the error should name the file and {key}:\n{err}"
        );
        assert!(
            !out.exists(),
            "{what}: a refused campaign made {}",
            out.display()
        );
    }
    let file = tiny_campaign(dir.path());
    for shard in ["0/2", "3/2", "1/0", "a/b"] {
        let r = heapflow_run(&[
            "campaign",
            file.to_str().unwrap(),
            "--out",
            dir.path().join("s").to_str().unwrap(),
            "--shard",
            shard,
        ]);
        assert!(
            !r.ok() && r.stderr().contains("--shard"),
            "--shard {shard}: {}",
            r.text()
        );
    }
}

/// Regression: a start refused because another campaign held the `--store` left a bare
/// `.lock` in the new `--out`, and every later start was refused with "exists, is not
/// empty and holds no campaign".
#[test]
fn a_start_refused_for_a_busy_store_leaves_an_out_that_a_retry_accepts() {
    let dir = ScratchDir::new("campaign_busy_store");
    let file = dir.path().join("one.yaml");
    std::fs::write(
        &file,
        format!(
            "campaign:\n  scene: {}\n  set: {{duration_s: 0.1}}\n  seeds: 1\n",
            launch_config("default.yaml").display()
        ),
    )
    .unwrap();
    let (out, store, cache) = (
        dir.path().join("out"),
        dir.path().join("store"),
        dir.path().join("cache"),
    );
    std::fs::create_dir_all(&store).unwrap();
    let lock = std::fs::File::create(store.join(".lock")).unwrap();
    let held = nix::fcntl::Flock::lock(lock, nix::fcntl::FlockArg::LockExclusiveNonblock)
        .expect("locking the store as another campaign would");
    let mut args = campaign_args(&file, &out, &cache);
    args.extend(["--store".as_ref(), store.as_os_str()]);
    let e = heapflow_run(&args).expect_err();
    assert!(e.contains("is in use by another heapflow campaign"), "{e}");
    drop(held);
    let done = heapflow_run(&args).expect_ok();
    assert!(out.join("runs.csv").is_file(), "{}", done.text());
    assert_eq!(finished_runs(&store), 1);
}

/// Every campaign file shipped in `launch_configs/campaigns/` is one `heapflow campaign`
/// accepts: its scene, keys and analysis resolve (`--dry-run`, nothing simulated).
#[test]
fn every_shipped_campaign_file_resolves() {
    let dir = ScratchDir::new("campaign-shipped");
    let mut files: Vec<PathBuf> = std::fs::read_dir(launch_config("campaigns"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "yaml"))
        .collect();
    files.sort();
    assert!(files.len() >= 4, "{files:?}");
    for (i, f) in files.iter().enumerate() {
        let out = dir.path().join(format!("out{i}"));
        let cache = dir.path().join("cache");
        let mut args = campaign_args(f, &out, &cache);
        args.push("--dry-run".as_ref());
        let o = heapflow_run(&args);
        assert!(o.ok(), "{}: {}", f.display(), o.text());
        assert!(
            o.stdout().contains("seed 1"),
            "{}: {}",
            f.display(),
            o.text()
        );
    }
}
