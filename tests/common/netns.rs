//! Loopback-only network namespaces for the tests that speak DDS.
//!
//! DDS discovery multicasts on every interface it finds, so a test that runs a heapflow
//! node or a Cyclone DDS peer on a machine with a real network would announce itself
//! to that network (and see whatever ROS graph runs there). Every such test runs its
//! programs through [`netns_script`]: a bash script inside a fresh network namespace
//! that has nothing but `lo` (with multicast, and 224.0.0.0/4 routed to it). There is
//! no fallback: when no namespace can be made, the test fails and says why.
//!
//! As root the namespace comes from `unshare -n`; otherwise from `unshare -rn` (a user
//! namespace mapping the caller to root, so `ip` may configure `lo`), which needs
//! unprivileged user namespaces (`sysctl kernel.unprivileged_userns_clone=1` on older
//! Debian kernels).

use std::io::Read;
use std::path::PathBuf;
use std::process::{Command, ExitStatus, Output, Stdio};
use std::sync::{OnceLock, mpsc};
use std::time::{Duration, Instant};

/// Printed (on stderr) by the prelude when the namespace is not as it must be; the
/// script is then not run.
const ABORT_MARK: &str = "heapflow-netns-abort:";

/// Runs before the caller's script, inside the namespace: brings `lo` up with
/// multicast, routes multicast to it, and checks that `lo` is the only interface and
/// that multicast goes out through it. Any failure ends the shell before the script.
const PRELUDE: &str = r#"
__netns_abort() { echo "heapflow-netns-abort: $*" >&2; exit 125; }
command -v ip >/dev/null 2>&1 || __netns_abort "no ip command (Debian: apt-get install iproute2)"
ip link set lo up || __netns_abort "ip link set lo up failed"
ip link set lo multicast on || __netns_abort "ip link set lo multicast on failed"
ip route add 224.0.0.0/4 dev lo || __netns_abort "ip route add 224.0.0.0/4 dev lo failed"
__netns_links=$(ip -o link show | awk -F': ' '{print $2}' | tr '\n' ' ')
[ "$__netns_links" = "lo " ] || __netns_abort "the namespace has interfaces other than lo: $__netns_links"
ip route get 224.0.0.1 | grep -q ' dev lo ' || __netns_abort "multicast is not routed to lo: $(ip route get 224.0.0.1)"
unset __netns_links
"#;

/// Environment variables that would point DDS somewhere else than the namespace's
/// loopback, or pick a domain the script did not ask for; removed for every script.
const SCRUBBED_ENV: &[&str] = &[
    "ROS_DOMAIN_ID",
    "ROS_LOCALHOST_ONLY",
    "ROS_AUTOMATIC_DISCOVERY_RANGE",
    "ROS_STATIC_PEERS",
    "CYCLONEDDS_URI",
    "FASTRTPS_DEFAULT_PROFILES_FILE",
];

/// The effective user id, from /proc/self/status (no libc needed).
fn euid() -> u32 {
    let status = std::fs::read_to_string("/proc/self/status")
        .expect("read /proc/self/status (the DDS tests need Linux)");
    status
        .lines()
        .find_map(|l| l.strip_prefix("Uid:"))
        .and_then(|rest| rest.split_whitespace().nth(1))
        .and_then(|e| e.parse().ok())
        .expect("an effective uid in /proc/self/status")
}

/// `["unshare", "-n"]` as root, `["unshare", "-rn"]` otherwise, after checking that
/// unshare exists and can make a namespace here.
fn unshare_command() -> &'static [&'static str] {
    static CHECKED: OnceLock<Result<&'static [&'static str], String>> = OnceLock::new();
    let checked = CHECKED.get_or_init(|| {
        let cmd: &'static [&'static str] = if euid() == 0 {
            &["unshare", "-n"]
        } else {
            &["unshare", "-rn"]
        };
        match Command::new(cmd[0]).args(&cmd[1..]).arg("true").output() {
            Ok(out) if out.status.success() => Ok(cmd),
            Ok(out) => Err(format!(
                "`{} true` failed ({}): {}. The DDS tests run only inside a loopback-only \
                 network namespace and are not run without one. As non-root this needs \
                 unprivileged user namespaces (sysctl kernel.unprivileged_userns_clone=1, \
                 or user.max_user_namespaces > 0); or run the tests as root",
                cmd.join(" "),
                out.status,
                String::from_utf8_lossy(&out.stderr).trim()
            )),
            Err(e) => Err(format!(
                "cannot run `{}` ({e}). The DDS tests run only inside a loopback-only \
                 network namespace made with unshare (util-linux; Debian: apt-get install \
                 util-linux iproute2) and are not run without one",
                cmd[0]
            )),
        }
    });
    match checked {
        Ok(cmd) => cmd,
        Err(why) => panic!("{why}"),
    }
}

/// The peer Python ([`super::peer_python`]), checked once for the Cyclone DDS binding.
fn peer_python_with_cyclone() -> PathBuf {
    static CHECKED: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    let checked = CHECKED.get_or_init(|| {
        let python = super::peer_python();
        let out = Command::new(&python)
            .args(["-c", "import cyclonedds.domain, cyclonedds.idl"])
            .output()
            .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
        if out.status.success() {
            Ok(python)
        } else {
            Err(format!(
                "{} lacks the Cyclone DDS binding: {}\ninstall it with `{} -m pip install -r \
                 tests/peers/requirements.txt` (PyPI cyclonedds; the wheel bundles the C \
                 library)",
                python.display(),
                String::from_utf8_lossy(&out.stderr).trim(),
                python.display()
            ))
        }
    });
    match checked {
        Ok(p) => p.clone(),
        Err(why) => panic!("{why}"),
    }
}

/// Kills process group `pgid` (the script's shell and everything it started).
fn kill_group(pgid: u32) {
    let _ = Command::new("kill")
        .args(["-KILL", "--", &format!("-{pgid}")])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
}

/// Reads `pipe` to its end on a thread; the bytes come through the returned channel.
fn reader<R: Read + Send + 'static>(mut pipe: R) -> mpsc::Receiver<Vec<u8>> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut buf = Vec::new();
        let _ = pipe.read_to_end(&mut buf);
        let _ = tx.send(buf);
    });
    rx
}

/// What a pipe reader collected; empty with a note if the pipe is still held open
/// (by a process that left the script's process group) after `wait`.
fn collected(rx: &mpsc::Receiver<Vec<u8>>, wait: Duration) -> Vec<u8> {
    rx.recv_timeout(wait).unwrap_or_else(|_| {
        b"\nnetns_script: output lost: a process outside the script's group holds the pipe\n"
            .to_vec()
    })
}

/// Runs the bash `script` inside a fresh loopback-only network namespace and returns
/// its output once it has ended, or once `timeout` has passed: then the whole process
/// group (the shell and everything it started, background jobs included) is killed
/// and stderr ends with a line saying so. Processes the script leaves running when it
/// exits are killed too.
///
/// The script sees `PEER_PY` (the peer Python, with Cyclone DDS), `HEAPFLOW` (the
/// heapflow binary of this test build, `CARGO_BIN_EXE_heapflow`), `REPO` (the
/// repository root), `PYTHONUNBUFFERED=1`, and no `ROS_DOMAIN_ID`, `ROS_LOCALHOST_ONLY`,
/// `ROS_AUTOMATIC_DISCOVERY_RANGE`, `ROS_STATIC_PEERS` or `CYCLONEDDS_URI` (the script
/// sets what it needs). It runs in the repository root.
///
/// # Panics
/// When no loopback-only namespace can be made (no unshare, no permission, no `ip`,
/// an interface other than `lo` inside): the script is then never run, because a DDS
/// program outside such a namespace would talk to the machine's network.
pub fn netns_script(script: &str, timeout: Duration) -> Output {
    netns_script_with_env(script, timeout, &[])
}

/// [`netns_script`] with extra environment variables for the script.
pub fn netns_script_with_env(script: &str, timeout: Duration, env: &[(&str, &str)]) -> Output {
    let python = peer_python_with_cyclone();
    let python = python.to_str().expect("a UTF-8 peer Python path");
    let mut all = vec![("PEER_PY", python)];
    all.extend_from_slice(env);
    netns_bash(script, timeout, &all)
}

/// [`netns_script_with_env`] for scripts that bring their own peer (the real ROS 2 stack
/// of [`super::ros2::ros2_env`]): no `PEER_PY`, so the Cyclone venv is not needed.
pub fn netns_script_without_peer(script: &str, timeout: Duration, env: &[(&str, &str)]) -> Output {
    netns_bash(script, timeout, env)
}

fn netns_bash(script: &str, timeout: Duration, env: &[(&str, &str)]) -> Output {
    let unshare = unshare_command();
    let mut cmd = Command::new(unshare[0]);
    cmd.args(&unshare[1..])
        .arg("bash")
        .arg("-c")
        .arg(format!("{PRELUDE}\n{script}"))
        .current_dir(super::repo_root())
        .env("HEAPFLOW", super::heapflow_exe())
        .env("REPO", super::repo_root())
        .env("PYTHONUNBUFFERED", "1")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    for var in SCRUBBED_ENV {
        cmd.env_remove(var);
    }
    for (k, v) in env {
        cmd.env(k, v);
    }
    // Its own process group, so that a timeout can kill everything it started.
    std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
    let mut child = cmd
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start `{}`: {e}", unshare.join(" ")));
    let pgid = child.id();
    let out_reader = reader(child.stdout.take().unwrap());
    let err_reader = reader(child.stderr.take().unwrap());
    let deadline = Instant::now() + timeout;
    let (status, timed_out): (ExitStatus, bool) = loop {
        if let Some(status) = child.try_wait().expect("wait for the namespace script") {
            break (status, false);
        }
        if Instant::now() >= deadline {
            kill_group(pgid);
            break (child.wait().expect("wait for the killed script"), true);
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    // Leftover background jobs keep the pipes open: end them, then collect the output.
    kill_group(pgid);
    let stdout = collected(&out_reader, Duration::from_secs(10));
    let mut stderr = collected(&err_reader, Duration::from_secs(10));
    if timed_out {
        stderr.extend_from_slice(
            format!(
                "\nnetns_script: timed out after {:.1} s; its process group was killed\n",
                timeout.as_secs_f64()
            )
            .as_bytes(),
        );
    }
    let err_text = String::from_utf8_lossy(&stderr);
    if let Some(line) = err_text.lines().find(|l| l.starts_with(ABORT_MARK)) {
        panic!(
            "no loopback-only network namespace, so the DDS script was not run: {}",
            line.trim_start_matches(ABORT_MARK).trim()
        );
    }
    Output {
        status,
        stdout,
        stderr,
    }
}
