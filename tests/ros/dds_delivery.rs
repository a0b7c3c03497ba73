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

/// What broke: `heapflow param set` under load sometimes waited its whole `--timeout`
/// (10 s) for a service that had matched at once, then sent its request as it gave
/// up (a capture showed the request leave 10.0 s after the matches). ros2-client's
/// spinner records a match and then sends an event to each waiter's stream, dropping
/// it when that stream already holds 8 unread events, and the wait looked at the
/// matches only on an event of its own kind. Here the client's wait has its stream
/// filled by 9 other publishers before its service appears, so without the fix it
/// never sees the service.
#[test]
fn a_service_wait_sees_a_match_whose_event_was_dropped() {
    use futures::FutureExt;
    use ros2_client::rcl_interfaces::{GetParametersRequest, GetParametersResponse};
    use ros2_client::{Name, QosProfile, ServiceMapping, ServiceTypeName};
    if !inside_netns("a_service_wait_sees_a_match_whose_event_was_dropped") {
        return;
    }
    const OTHERS: usize = 9;
    let opts = || ContextOptions::new().domain_id(8);
    let name = Name::new("/", "svc").unwrap();
    let ty = ServiceTypeName::new("rcl_interfaces", "GetParameters");
    let qos = QosProfile::publisher_default;
    let ctx_a = Context::with_options(opts()).unwrap();
    let mut a = node(&ctx_a, "waiter");
    let subs: Vec<_> = (0..=OTHERS)
        .map(|i| subscription::<ProfileScan>(&mut a, &format!("/t{i}")).unwrap())
        .collect();
    let client = a
        .create_client::<GetParametersRequest, GetParametersResponse>(
            ServiceMapping::Enhanced,
            &name,
            &ty,
            qos(),
            qos(),
        )
        .unwrap();
    let a_spin = spawn_spinner(&mut a).unwrap();
    let ctx_b = Context::with_options(opts()).unwrap();
    let mut b = node(&ctx_b, "other");
    let b_spin = spawn_spinner(&mut b).unwrap();
    // The participants know each other before the wait starts.
    let first = publisher::<ProfileScan>(&mut b, "/t0").unwrap();
    wait_until("/t0 to match", || subs[0].get_publisher_count(&a) >= 1);

    let mut wait = Box::pin(client.wait_for_service(&a));
    assert!((&mut wait).now_or_never().is_none(), "no service yet");
    let others: Vec<_> = (1..=OTHERS)
        .map(|i| publisher::<ProfileScan>(&mut b, &format!("/t{i}")).unwrap())
        .collect();
    wait_until("the other publishers to match", || {
        subs.iter().all(|s| s.get_publisher_count(&a) >= 1)
    });
    let _server = b
        .create_server::<GetParametersRequest, GetParametersResponse>(
            ServiceMapping::Enhanced,
            &name,
            &ty,
            qos(),
            qos(),
        )
        .unwrap();
    // A second wait, started now, has room for the events: when it ends, both
    // matches are recorded.
    let t0 = Instant::now();
    futures::executor::block_on(async {
        futures::select! {
            _ = client.wait_for_service(&a).fuse() => {},
            _ = futures::FutureExt::fuse(sleep_for(Duration::from_secs(60))) => {
                panic!("the service did not match in 60 s")
            },
        }
    });
    eprintln!("the service matched after {:?}", t0.elapsed());
    assert!(
        (&mut wait).now_or_never().is_some(),
        "the first wait did not see the matched service"
    );
    drop((first, others));
    a.stop_spinner();
    b.stop_spinner();
    a_spin.join().unwrap();
    b_spin.join().unwrap();
}

/// A future that ends after `d` (a bound for hangs), on a thread of its own.
async fn sleep_for(d: Duration) {
    let (tx, rx) = futures::channel::oneshot::channel::<()>();
    std::thread::spawn(move || {
        std::thread::sleep(d);
        let _ = tx.send(());
    });
    let _ = rx.await;
}
