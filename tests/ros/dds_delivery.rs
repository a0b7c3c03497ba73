//! Regressions of heapflow's DDS delivery, in process, on heapflow's own publishers and
//! subscriptions (RustDDS through ros2-client, as patched in `vendor/`). Each test runs
//! itself again inside a loopback-only network namespace (tests/common/netns.rs): the
//! outer run only starts the inner one and reports its result.

use crate::common::describe;
use crate::common::netns::netns_script_with_env;
use heapflow::io::msgs::ProfileScan;
use heapflow::ros::{publisher, spawn_spinner, subscription};
use ros2_client::{Context, ContextOptions, Node, NodeName, NodeOptions};
use std::time::{Duration, Instant};

/// Set for the inner run, inside the namespace.
const INSIDE: &str = "HEAPFLOW_TEST_INSIDE_NETNS";

/// The path by which the test harness names this module's test `name`: `name` behind
/// the module path without the crate (test binary) name, e.g. `dds_delivery::NAME`.
fn test_path(name: &str) -> String {
    match module_path!().split_once("::") {
        Some((_, module)) => format!("{module}::{name}"),
        None => name.to_string(),
    }
}

/// Runs the test `name` of this module inside a fresh namespace (this test binary again,
/// filtered to that one test); returns whether this call is the inner run (which then
/// does the work).
fn inside_netns(name: &str) -> bool {
    if std::env::var_os(INSIDE).is_some() {
        return true;
    }
    let exe = std::env::current_exe().expect("the test binary's path");
    let name = test_path(name);
    let out = netns_script_with_env(
        "\"$SELF\" --exact \"$NAME\" --nocapture --test-threads 1",
        Duration::from_secs(180),
        &[
            ("SELF", exe.to_str().expect("a UTF-8 path")),
            ("NAME", &name),
            (INSIDE, "1"),
        ],
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("1 passed"),
        "the run inside the namespace failed\n{}",
        describe(&out)
    );
    false
}

fn node(ctx: &Context, name: &str) -> Node {
    ctx.new_node(
        NodeName::new("/", name).unwrap(),
        NodeOptions::new().enable_rosout(false),
    )
    .unwrap()
}

/// Polls `done` every 10 ms for up to 60 s (a bound for hangs, not a pause).
fn wait_until(what: &str, mut done: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !done() {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "waited 60 s for {what}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// What broke: `heapflow play` waited for every reader to acknowledge its last profiles,
/// then left; the analysis node, a few profiles behind, never got them (27-36 of 38 on
/// a loaded machine). RustDDS 0.15.1 forgot a departed writer's reliable marker, which
/// made its received but untaken samples untakeable. Here the reader takes nothing
/// until the writer has gone, so the test fails every time without the fix.
#[test]
fn samples_acknowledged_but_not_taken_survive_their_writer_leaving() {
    if !inside_netns("samples_acknowledged_but_not_taken_survive_their_writer_leaving") {
        return;
    }
    const N: usize = 40;
    let opts = || ContextOptions::new().domain_id(7);
    let reader_ctx = Context::with_options(opts()).unwrap();
    let mut reader_node = node(&reader_ctx, "taker");
    let sub = subscription::<ProfileScan>(&mut reader_node, "/profile").unwrap();
    let reader_spin = spawn_spinner(&mut reader_node).unwrap();
    {
        let writer_ctx = Context::with_options(opts()).unwrap();
        let mut writer_node = node(&writer_ctx, "leaver");
        let publ = publisher::<ProfileScan>(&mut writer_node, "/profile").unwrap();
        let writer_spin = spawn_spinner(&mut writer_node).unwrap();
        wait_until("the reader to match", || {
            publ.get_subscription_count(&writer_node) >= 1
        });
        for i in 0..N {
            let mut m = ProfileScan {
                heights: vec![i as f32; 800],
                ..ProfileScan::default()
            };
            m.header.frame_id = "profiler".into();
            publ.publish(m).unwrap();
        }
        assert!(
            publ.wait_for_acknowledgments(Duration::from_secs(60))
                .unwrap(),
            "the reader did not acknowledge"
        );
        writer_node.stop_spinner();
        writer_spin.join().unwrap();
    }
    wait_until("the reader to see the writer leave", || {
        sub.get_publisher_count(&reader_node) == 0
    });
    let mut got = Vec::new();
    while let Some((m, _)) = sub.take().unwrap() {
        got.push(m.heights[0] as usize);
    }
    reader_node.stop_spinner();
    reader_spin.join().unwrap();
    assert_eq!(
        got,
        (0..N).collect::<Vec<_>>(),
        "samples taken after the writer left"
    );
}
