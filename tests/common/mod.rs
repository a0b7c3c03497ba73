//! Shared by the integration tests (declared once in each test binary,
//! tests/<theme>/main.rs): a Python interpreter with the third-party peer programs
//! (tests/peers/requirements.txt) installed, a way to run the peer scripts, scratch
//! directories, and the one way to start the heapflow binary ([`heapflow_command`]
//! and the runners built on it; DDS tests start it from a namespace script, as
//! `$HEAPFLOW`, see [`netns`]).
//!
//! Peers are never skipped: a test that needs one and cannot get it fails and says
//! what to install, because a peer check that silently does not run proves nothing.

#![allow(dead_code)] // each test crate uses its own subset

pub mod netns;
pub mod ros2;

use std::ffi::OsStr;
use std::fs;
use std::io::ErrorKind;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The Python modules the peers import, checked before a test relies on them.
const PEER_MODULES: &str = "rosbags, mcap, mcap_ros2, numpy, cyclonedds";

pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn requirements() -> PathBuf {
    repo_root().join("tests/peers/requirements.txt")
}

/// Cargo's target directory (honours CARGO_TARGET_DIR), where the venvs live.
pub(crate) fn target_dir() -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR"))
        .parent()
        .expect("CARGO_TARGET_TMPDIR lies inside the target directory")
        .to_path_buf()
}

/// A Python interpreter with tests/peers/requirements.txt installed: the one named by
/// `HEAPFLOW_PEER_PYTHON` if set, else a venv at `<target dir>/peer-venv`, created on
/// first use (once, under a lock, so parallel test processes do not race).
///
/// # Panics
/// When no such interpreter can be had, saying what to install.
pub fn peer_python() -> PathBuf {
    static CACHE: Mutex<Option<PathBuf>> = Mutex::new(None);
    let mut cache = CACHE.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(p) = cache.as_ref() {
        return p.clone();
    }
    let python = match std::env::var_os("HEAPFLOW_PEER_PYTHON") {
        Some(p) => {
            let p = PathBuf::from(p);
            check_modules(&p, "HEAPFLOW_PEER_PYTHON");
            p
        }
        None => {
            let p = ensure_venv(&target_dir().join("peer-venv"));
            check_modules(&p, "the peer venv");
            p
        }
    };
    *cache = Some(python.clone());
    python
}

fn check_modules(python: &Path, origin: &str) {
    let out = Command::new(python)
        .args(["-c", &format!("import {PEER_MODULES}")])
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "{origin} = {} cannot be run: {e}. Point HEAPFLOW_PEER_PYTHON at a Python 3 \
                 with `pip install -r tests/peers/requirements.txt`, or unset it to let the \
                 tests build a venv",
                python.display()
            )
        });
    assert!(
        out.status.success(),
        "{origin} = {} lacks the peer modules ({PEER_MODULES}): {}\n\
         install them with `{} -m pip install -r {}`",
        python.display(),
        String::from_utf8_lossy(&out.stderr).trim(),
        python.display(),
        requirements().display()
    );
}

/// Removes the lock directory when the holder is done, also when it panics.
pub(crate) struct LockGuard(PathBuf);
impl Drop for LockGuard {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

/// Takes the lock `dir` (an atomic mkdir), waiting for another holder, and taking over
/// a lock whose holder process no longer exists.
pub(crate) fn lock(dir: &Path) -> LockGuard {
    let deadline = Instant::now() + Duration::from_secs(30 * 60);
    loop {
        match fs::create_dir(dir) {
            Ok(()) => {
                fs::write(dir.join("pid"), std::process::id().to_string())
                    .expect("write the lock's pid file");
                return LockGuard(dir.to_path_buf());
            }
            Err(e) if e.kind() == ErrorKind::AlreadyExists => {
                let holder = fs::read_to_string(dir.join("pid")).ok();
                let alive = holder
                    .as_deref()
                    .and_then(|p| p.trim().parse::<u32>().ok())
                    .is_some_and(|pid| {
                        pid != std::process::id() && Path::new(&format!("/proc/{pid}")).exists()
                    });
                // No pid file yet: the holder is between mkdir and write; wait.
                if holder.is_some() && !alive {
                    let _ = fs::remove_dir_all(dir);
                    continue;
                }
                assert!(
                    Instant::now() < deadline,
                    "waited 30 min for the lock {}; remove it if no test is building \
                     what it guards",
                    dir.display()
                );
                std::thread::sleep(Duration::from_millis(500));
            }
            Err(e) => panic!("cannot create the lock {}: {e}", dir.display()),
        }
    }
}

fn ensure_venv(venv: &Path) -> PathBuf {
    let python = venv.join("bin/python");
    let marker = venv.join(".heapflow-requirements");
    let wanted = fs::read_to_string(requirements())
        .unwrap_or_else(|e| panic!("read {}: {e}", requirements().display()));
    let ready = || fs::read_to_string(&marker).is_ok_and(|have| have == wanted) && python.exists();
    if ready() {
        return python;
    }
    fs::create_dir_all(venv.parent().unwrap()).expect("create the target directory");
    let _guard = lock(&venv.with_extension("lock"));
    if ready() {
        return python; // another process built it while we waited
    }
    eprintln!(
        "creating the peer venv {} (once; set HEAPFLOW_PEER_PYTHON to use another)",
        venv.display()
    );
    run_or_explain(
        Command::new("python3").arg("-m").arg("venv").arg(venv),
        "python3 -m venv",
        "install Python 3 with venv support (Debian: apt-get install python3 python3-venv)",
    );
    run_or_explain(
        Command::new(&python)
            .args([
                "-m",
                "pip",
                "install",
                "--disable-pip-version-check",
                "-q",
                "-r",
            ])
            .arg(requirements()),
        "pip install -r tests/peers/requirements.txt",
        "pip needs to reach PyPI; or set HEAPFLOW_PEER_PYTHON to a Python with those \
         requirements installed",
    );
    fs::write(&marker, wanted).expect("write the peer venv's marker");
    python
}

fn run_or_explain(cmd: &mut Command, what: &str, remedy: &str) {
    match cmd.output() {
        Ok(out) if out.status.success() => {}
        Ok(out) => panic!(
            "{what} failed ({}): {}\n{}\n{remedy}",
            out.status,
            String::from_utf8_lossy(&out.stdout).trim(),
            String::from_utf8_lossy(&out.stderr).trim()
        ),
        Err(e) => panic!("{what} could not be started: {e}; {remedy}"),
    }
}

/// Runs the peer script `tests/peers/<script>` with `args` under [`peer_python`].
pub fn run_peer<S: AsRef<OsStr>>(script: &str, args: &[S]) -> Output {
    let path = repo_root().join("tests/peers").join(script);
    Command::new(peer_python())
        .arg(&path)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", path.display()))
}

/// A fresh directory under Cargo's per-test tmp dir, removed when the test passes and
/// kept (with its path printed) when it fails, for a look at what went wrong.
pub struct ScratchDir(PathBuf);

impl ScratchDir {
    pub fn new(name: &str) -> ScratchDir {
        let dir =
            Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("create {}: {e}", dir.display()));
        ScratchDir(dir)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("test files kept in {}", self.0.display());
        } else {
            let _ = fs::remove_dir_all(&self.0);
        }
    }
}

/// Runs tests/peers/bag_readers.py (rosbags + mcap) on `bag`, writing its JSON summary to
/// `json`; returns (exit success, printed output, summary).
pub fn bag_readers(bag: &Path, json: &Path) -> (bool, String, serde_json::Value) {
    let out = run_peer(
        "bag_readers.py",
        &[bag.as_os_str(), "--summary".as_ref(), json.as_os_str()],
    );
    let printed = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(json)
        .unwrap_or_else(|e| panic!("bag_readers.py wrote no summary ({e}):\n{printed}"));
    let v = serde_json::from_str(&text).unwrap();
    (out.status.success(), printed, v)
}

/// [`bag_readers`], insisting that both readers decode every message of `bag` and
/// agree with each other and with metadata.yaml on every topic's count; returns the
/// summary and the readers' printed output.
pub fn bag_readers_agree(bag: &Path, json: &Path) -> (serde_json::Value, String) {
    let (ok, printed, v) = bag_readers(bag, json);
    assert!(
        ok && v["ok"] == true,
        "third-party readers rejected {}:\n{printed}",
        bag.display()
    );
    for (topic, t) in v["topics"].as_object().unwrap() {
        let (r, m) = (&t["rosbags"]["count"], &t["mcap"]["count"]);
        assert_eq!(r, m, "{topic}: rosbags and mcap counts\n{printed}");
        assert_eq!(
            &t["count_metadata"], m,
            "{topic}: metadata.yaml count\n{printed}"
        );
    }
    (v, printed)
}

/// Profiles at 50 Hz (the scene default): stamps 0.02 s apart, exactly, in integer
/// nanoseconds.
pub const PROFILE_NS: u64 = 20_000_000;
/// The default scene's (launch_configs/default.yaml) ramp [ms].
pub const RAMP_MS: u64 = 250;

/// A small 2D pile (R = 8 mm, about 180 disks, 0.05 s ramp) for command tests that
/// settle and vibrate a real pile in seconds.
pub const SMALL_PILE_SCENE: &str = include_str!("small_pile.yaml");

/// The heapflow binary of this test build (`CARGO_BIN_EXE_heapflow`).
pub fn heapflow_exe() -> &'static Path {
    Path::new(env!("CARGO_BIN_EXE_heapflow"))
}

/// `heapflow ARGS...`, not yet started: the one way these tests start the binary
/// (add a working directory or environment, then [`run`] it). Errors are reported as a
/// user sees them, without anyhow's backtrace (`RUST_BACKTRACE=0`), whatever the
/// test's own environment asks for.
pub fn heapflow_command<S: AsRef<OsStr>>(args: &[S]) -> Command {
    let mut cmd = Command::new(heapflow_exe());
    cmd.args(args).env("RUST_BACKTRACE", "0");
    cmd
}

/// A finished `heapflow` process, with its command line for assertion messages.
pub struct Run {
    pub what: String,
    pub out: Output,
}

impl Run {
    pub fn ok(&self) -> bool {
        self.out.status.success()
    }
    pub fn code(&self) -> Option<i32> {
        self.out.status.code()
    }
    pub fn stdout(&self) -> String {
        String::from_utf8_lossy(&self.out.stdout).into_owned()
    }
    pub fn stderr(&self) -> String {
        String::from_utf8_lossy(&self.out.stderr).into_owned()
    }
    /// Its exit status, stdout and stderr ([`describe`]), for assertions on what it
    /// printed and for their messages.
    pub fn text(&self) -> String {
        describe(&self.out)
    }
    /// Panics with the command and its output unless it exited 0.
    pub fn expect_ok(self) -> Run {
        assert!(
            self.ok(),
            "`{}` failed ({}):\n{}",
            self.what,
            self.out.status,
            self.stderr()
        );
        self
    }
    /// Panics unless it exited non-zero; returns its stderr.
    pub fn expect_err(self) -> String {
        assert!(
            !self.ok(),
            "`{}` should have failed but exited 0:\n{}",
            self.what,
            self.stderr()
        );
        self.stderr()
    }
}

/// Runs `cmd` (from [`heapflow_command`]) to its end.
///
/// # Panics
/// When it cannot be started.
pub fn run(cmd: &mut Command) -> Run {
    let what = std::iter::once("heapflow".to_string())
        .chain(cmd.get_args().map(|a| a.to_string_lossy().into_owned()))
        .collect::<Vec<_>>()
        .join(" ");
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("cannot run `{what}`: {e}"));
    Run { what, out }
}

/// Runs `heapflow ARGS...` in the test's working directory (the repository root).
pub fn heapflow_run<S: AsRef<OsStr>>(args: &[S]) -> Run {
    run(&mut heapflow_command(args))
}

/// Runs `heapflow ARGS...` in `cwd`.
pub fn heapflow_in<S: AsRef<OsStr>>(cwd: &Path, args: &[S]) -> Run {
    run(heapflow_command(args).current_dir(cwd))
}

/// Runs `heapflow SUBCOMMAND ARGS...`: (success, stdout, stderr).
pub fn heapflow(subcommand: &str, args: &[&str]) -> (bool, String, String) {
    let r = run(heapflow_command(&[subcommand]).args(args));
    (r.ok(), r.stdout(), r.stderr())
}

/// A process's exit status, stdout and stderr as text, for assertion messages.
pub fn describe(out: &Output) -> String {
    format!(
        "status: {}\n--- stdout ---\n{}\n--- stderr ---\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// `launch_configs/NAME` in the repository.
pub fn launch_config(name: &str) -> PathBuf {
    repo_root().join("launch_configs").join(name)
}

/// A scene file's text: `body` (the parameters, already indented by 4) under the
/// `heapflow_sim` node's `ros__parameters`.
pub fn scene_yaml(body: &str) -> String {
    format!("heapflow_sim:\n  ros__parameters:\n{body}")
}

/// The bag folder a launch or recorder wrote: `dir` itself (rosbag2's layout,
/// metadata.yaml inside), or its single sub-folder holding a metadata.yaml.
pub fn bag_in(dir: &Path) -> PathBuf {
    if dir.join("metadata.yaml").is_file() {
        return dir.to_path_buf();
    }
    let subs: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("no bag directory {} ({e})", dir.display()))
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.join("metadata.yaml").is_file())
        .collect();
    assert_eq!(
        subs.len(),
        1,
        "{} holds no (single) bag: {subs:?}",
        dir.display()
    );
    subs[0].clone()
}
