#!/usr/bin/env python3
"""heapflow judged by a real ROS 2 client: rclpy (ROS 2 Jazzy) on rmw_fastrtps_cpp, with the
heapflow_msgs package colcon built from msg/. Driven by tests/ros/real_ros2.rs, inside a
loopback-only network namespace, with the env file of setup.sh sourced.

  judge.py watch --out F --ready F --stop F --nodes N,N.. [--set NODE NAME VALUE]
                [--points SCANS=CLOUDS] TOPIC=TYPE ...
      Subscribes at once (reliable, volatile, deep history), writes READY, then counts what
      arrives and, every 0.2 s, records the graph (node names, topic types, services, every
      endpoint's type and type hash, those of the services' request and reply topics too)
      while all NODES are up; once they are, sets the
      parameter (SetParameters, then GetParameters). Once STOP appears, takes what is still
      queued (the publishers waited for our acknowledgements, not for our callbacks) and
      ends after 1 s without a message. With --points, compares each PointCloud2 on CLOUDS
      with the ProfileScan of the same stamp on SCANS (both among the TOPICs): it must hold
      that scan's pixels with a return, in order, as float32 x = x_min + p x_increment,
      y = 0, z = the height, fields x, y, z at 0, 4, 8, little-endian, dense; written as
      "points": {compared, equal, mismatches (the first 5), points, left_out,
      clouds_without_scan, scans_without_cloud (stamps both topics had reached)}.
  judge.py sim-time --out F
      Against `heapflow analysis-node`: sets use_sim_time, publishes rosgraph_msgs/Clock and
      ProfileScan (a heap profile with a known slope), and records /flow and the stamps of
      the node's /parameter_events.
  judge.py set-param --out F NODE NAME VALUE
      SetParameters then GetParameters (VALUE: a float).
  judge.py publish --out F --count N TOPIC
      Once a subscriber has matched, publishes N sensor_msgs/msg/Temperature (temperature
      20 + k) at 20 Hz, then writes how many it sent.
  judge.py hashes --out F TYPE ...
      The type hash rclpy's own endpoints announce for each TYPE (pkg/msg/Name), and the
      hash in the installed type description (share/<pkg>/msg/<Name>.json)."""
import argparse, importlib, json, math, os, struct, sys, time
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy, HistoryPolicy


def msg_class(type_name):
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def reliable(depth=10000):
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def spin_for(node, s):
    end = time.monotonic() + s
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.02)


def write(path, obj):
    with open(path + ".tmp", "w") as f:
        json.dump(obj, f, indent=1, default=str)
    os.replace(path + ".tmp", path)


def endpoint(e):
    return {"node": e.node_name, "type": e.topic_type, "hash": str(e.topic_type_hash)}


def service_endpoints(node, s):
    """The endpoints of service S's DDS topics (rq/S Request, rr/S Reply)."""
    rq, rr = f"rq{s}Request", f"rr{s}Reply"
    return {k: [endpoint(e) for e in f(t, no_mangle=True)] for k, f, t in (
        ("request_readers", node.get_subscriptions_info_by_topic, rq),
        ("request_writers", node.get_publishers_info_by_topic, rq),
        ("reply_writers", node.get_publishers_info_by_topic, rr),
        ("reply_readers", node.get_subscriptions_info_by_topic, rr))}


def graph(node):
    topics = node.get_topic_names_and_types()
    services = node.get_service_names_and_types()
    return {"nodes": sorted(n for n, _ in node.get_node_names_and_namespaces()),
            "topics": {t: types for t, types in topics},
            "services": {s: types for s, types in services},
            "service_endpoints": {s: service_endpoints(node, s) for s, _ in services},
            "publishers": {t: [endpoint(e) for e in node.get_publishers_info_by_topic(t)]
                           for t, _ in topics},
            "subscriptions": {t: [endpoint(e) for e in node.get_subscriptions_info_by_topic(t)]
                              for t, _ in topics}}


def attributed(g):
    """Whether every endpoint in graph snapshot g has its node's name."""
    return all(e["node"] != "_NODE_NAME_UNKNOWN_"
               for side in ("publishers", "subscriptions")
               for eps in g[side].values() for e in eps)


def stamp(m):
    s = getattr(getattr(m, "header", None), "stamp", None) or getattr(m, "clock", None)
    return s.sec + s.nanosec * 1e-9


def f32_bits(v):
    """The float32 bit pattern of v (rounded to nearest, as a C cast does)."""
    return struct.unpack("<I", struct.pack("<f", v))[0]


def scan_points(m):
    """What the cloud of ProfileScan m must hold: (x, y, z) float32 bits per pixel with a
    return (ProfileScan.msg: pixel p lies at x = x_min + p x_increment)."""
    return [(f32_bits(m.x_min + p * m.x_increment), f32_bits(0.0), f32_bits(h))
            for p, h in enumerate(m.heights) if not math.isnan(h)]


XYZ = [("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1)]   # 7: PointField.FLOAT32


def cloud_problem(m, want):
    """Why PointCloud2 m is not the cloud `want` (from scan_points), or None."""
    fields = [(f.name, f.offset, f.datatype, f.count) for f in m.fields]
    if fields != XYZ:
        return f"fields {fields}"
    if (m.height, m.point_step, m.is_bigendian, m.is_dense) != (1, 12, False, True):
        return f"height {m.height} point_step {m.point_step} big-endian {m.is_bigendian} " \
               f"dense {m.is_dense}"
    if m.header.frame_id != "profiler":
        return f"frame_id {m.header.frame_id!r}"
    data = bytes(m.data)
    if m.width != len(want) or m.row_step != 12 * m.width or len(data) != m.row_step:
        return f"width {m.width} row_step {m.row_step} {len(data)} bytes, " \
               f"the scan has {len(want)} pixels with a return"
    got = list(struct.iter_unpack("<III", data))
    if got != want:
        k = next(i for i, (g, w) in enumerate(zip(got, want)) if g != w)
        return f"point {k}: {got[k]} != {want[k]} (bits)"
    return None


def compare_points(scans, clouds, first):
    """--points: each cloud against the scan of its stamp."""
    start = max(first)
    out = {"compared": 0, "equal": 0, "mismatches": [], "points": 0, "left_out": 0,
           "clouds_without_scan": sum(1 for t in clouds if t >= start and t not in scans),
           "scans_without_cloud": sum(1 for t in scans if t >= start and t not in clouds)}
    for t, m in sorted(clouds.items()):
        if t not in scans:
            continue
        want, n_pixels = scans[t]
        out["compared"] += 1
        why = cloud_problem(m, want)
        if why is None:
            out["equal"] += 1
            out["points"] += len(want)
            out["left_out"] += n_pixels - len(want)
        elif len(out["mismatches"]) < 5:
            out["mismatches"].append(f"stamp {t[0]}.{t[1]:09d}: {why}")
    return out


def watch(node, a):
    want = set(a.nodes.split(","))
    got = {}
    for pair in a.pairs:
        topic, ty = pair.split("=")
        got[topic] = {"type": ty, "count": 0, "first": None, "last": None, "last_msg": {}}
        node.create_subscription(msg_class(ty), topic,
                                 lambda m, t=topic: on(got[t], m), reliable())
    last_msg = [time.monotonic()]
    scan_topic, cloud_topic = a.points.split("=") if a.points else (None, None)
    scans, clouds = {}, {}
    def on(g, m):
        last_msg[0] = time.monotonic()
        key = (m.header.stamp.sec, m.header.stamp.nanosec) if hasattr(m, "header") else None
        if g is got.get(scan_topic):
            scans[key] = (scan_points(m), len(m.heights))
        elif g is got.get(cloud_topic):
            clouds[key] = m
        g["count"] += 1
        s = stamp(m)
        g["first"] = s if g["first"] is None else g["first"]
        g["last"] = s
        g["last_msg"] = {k: getattr(m, k) for k in m.get_fields_and_field_types()
                         if isinstance(getattr(m, k), (int, float))}
    open(a.ready, "w").close()
    snap, stop_at, deadline, extra = None, None, time.monotonic() + a.timeout, {}
    next_snap = 0
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.02)
        now = time.monotonic()
        if now >= next_snap and stop_at is None:
            next_snap = now + 0.2
            g = graph(node)
            # The latest view with every node up, preferring one in which rclpy has
            # tied every endpoint to its node: under load an endpoint can show up
            # before its node's discovery info, as _NODE_NAME_UNKNOWN_.
            if want <= set(g["nodes"]) and (snap is None or attributed(g)
                                            or not attributed(snap)):
                snap = g
                if a.set and "set" not in extra:
                    extra["set"] = set_param(node, a.set[0], a.set[1], float(a.set[2]))
        if stop_at is None and os.path.exists(a.stop):
            stop_at = now
        if stop_at is not None and now - max(stop_at, last_msg[0]) > 1.0:
            break
    if a.points:
        firsts = [min(d) if d else (1 << 31, 0) for d in (scans, clouds)]
        extra["points"] = compare_points(scans, clouds, firsts)
    write(a.out, {"topics": got, "graph": snap, "stopped": stop_at is not None, **extra})


def call(node, srv, name, req):
    cli = node.create_client(srv, name)
    if not cli.wait_for_service(timeout_sec=20):
        raise SystemExit(f"no service {name}")
    f = cli.call_async(req)
    rclpy.spin_until_future_complete(node, f, timeout_sec=20)
    if f.result() is None:
        raise SystemExit(f"no answer from {name}")
    return f.result()


def set_param(node, target, name, value):
    from rcl_interfaces.srv import SetParameters, GetParameters
    from rcl_interfaces.msg import Parameter, ParameterValue, ParameterType
    if isinstance(value, bool):
        pv = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    else:
        pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))
    r = call(node, SetParameters, f"/{target}/set_parameters",
             SetParameters.Request(parameters=[Parameter(name=name, value=pv)]))
    g = call(node, GetParameters, f"/{target}/get_parameters", GetParameters.Request(names=[name]))
    v = g.values[0]
    return {"successful": r.results[0].successful, "reason": r.results[0].reason,
            "type": v.type, "double": v.double_value, "bool": v.bool_value}


def sim_time(node, a):
    from rosgraph_msgs.msg import Clock
    from rcl_interfaces.msg import ParameterEvent
    from heapflow_msgs.msg import ProfileScan, FlowEstimate
    events, flows = [], []
    node.create_subscription(ParameterEvent, "/parameter_events",
                             lambda m: events.append(m) if m.node == "/heapflow_analysis" else None,
                             reliable(100))
    node.create_subscription(FlowEstimate, "/flow", lambda m: flows.append(m), reliable())
    clock = node.create_publisher(Clock, "/clock", 10)
    prof = node.create_publisher(ProfileScan, "/profile", reliable(100))
    out = {"set_on": set_param(node, "heapflow_analysis", "use_sim_time", True)}
    # The node's /clock reader and our /profile reader match; then time moves.
    deadline = time.monotonic() + 20
    while (clock.get_subscription_count() < 1 or prof.get_subscription_count() < 1) \
            and time.monotonic() < deadline:
        spin_for(node, 0.05)
    out["clock_subscribers"] = clock.get_subscription_count()
    # The reader's node name comes with the node's next ros_discovery_info, which can
    # arrive after the reader's own discovery data: wait for it too.
    while time.monotonic() < deadline and not any(
            e.node_name == "heapflow_analysis"
            for e in node.get_subscriptions_info_by_topic("/clock")):
        spin_for(node, 0.05)
    out["clock_endpoints"] = [dict(endpoint(e), kind=k) for k, es in
                              (("sub", node.get_subscriptions_info_by_topic("/clock")),
                               ("pub", node.get_publishers_info_by_topic("/clock"))) for e in es]
    t0 = 1000.25                               # [s] sim time, far from any wall clock
    c = Clock()
    c.clock.sec, c.clock.nanosec = int(t0), int(round((t0 % 1) * 1e9))
    for _ in range(10):
        clock.publish(c)
        spin_for(node, 0.05)
    # A parameter event now carries the node's (simulated) time.
    out["set_again"] = set_param(node, "heapflow_analysis", "use_sim_time", True)
    # Profiles: a straight slope of -0.5 from 8 mm at the centre (0 from r = 16 mm, past
    # every analysis window), 800 px of 50 um, 50 Hz.
    n, dx = 800, 50e-6
    sent = 0
    for k in range(60):
        m = ProfileScan()
        ts = t0 + 0.02 * k
        m.header.stamp.sec, m.header.stamp.nanosec = int(ts), int(round((ts % 1) * 1e9)) % 1000000000
        m.header.frame_id = "profiler"
        m.x_min, m.x_increment, m.scan_time = 0.0, dx, 0.02
        m.z_min, m.z_max = -0.01, 0.05
        m.heights = [max(0.0, 0.008 - 0.5 * p * dx) for p in range(n)]
        m.intensities = [1.0] * n
        c.clock.sec, c.clock.nanosec = m.header.stamp.sec, m.header.stamp.nanosec
        clock.publish(c)
        prof.publish(m)
        sent += 1
        spin_for(node, 0.02)
    deadline = time.monotonic() + 20
    while not flows and time.monotonic() < deadline:
        spin_for(node, 0.05)
    spin_for(node, 1.0)
    out.update(profiles_sent=sent,
               events=[e.stamp.sec + e.stamp.nanosec * 1e-9 for e in events],
               flows=[{"stamp": stamp(f), "half_window": f.half_window,
                       "slope": [s for s, ok in zip(f.slope, f.valid) if ok]} for f in flows])
    write(a.out, out)


def publish(node, a):
    from sensor_msgs.msg import Temperature
    pub = node.create_publisher(Temperature, a.topic, reliable(100))
    deadline = time.monotonic() + 60
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        spin_for(node, 0.05)
    sent = 0
    for k in range(a.count if pub.get_subscription_count() else 0):
        m = Temperature()
        m.header.frame_id = "thermometer"
        m.header.stamp.sec, m.header.stamp.nanosec = 7, k
        m.temperature, m.variance = 20.0 + k, 0.25
        pub.publish(m)
        sent += 1
        spin_for(node, 0.05)
    spin_for(node, 1.0)                         # reliable: time for the last acknowledgements
    write(a.out, {"sent": sent, "hash": [str(e.topic_type_hash)
                                         for e in node.get_publishers_info_by_topic(a.topic)]})


def hashes(node, a):
    import ament_index_python as ai
    subs = [node.create_subscription(msg_class(t), f"/hash_probe_{i}", lambda m: None, 10)
            for i, t in enumerate(a.types)]
    spin_for(node, 0.5)
    out = {}
    for i, t in enumerate(a.types):
        pkg, _, name = t.split("/")
        eps = node.get_subscriptions_info_by_topic(f"/hash_probe_{i}")
        desc = json.load(open(os.path.join(ai.get_package_share_directory(pkg), "msg", name + ".json")))
        out[t] = {"endpoint": [str(e.topic_type_hash) for e in eps],
                  "installed": desc["type_hashes"][0]["hash_string"]}
    del subs
    write(a.out, out)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("watch")
    w.add_argument("pairs", nargs="+")
    for k in ("out", "ready", "stop", "nodes"):
        w.add_argument("--" + k, required=True)
    w.add_argument("--timeout", type=float, default=180)
    w.add_argument("--set", nargs=3, metavar=("NODE", "NAME", "VALUE"))
    w.add_argument("--points", metavar="SCANS=CLOUDS")
    s = sub.add_parser("sim-time")
    s.add_argument("--out", required=True)
    sp = sub.add_parser("set-param")
    sp.add_argument("--out", required=True)
    sp.add_argument("node"); sp.add_argument("name"); sp.add_argument("value", type=float)
    pb = sub.add_parser("publish")
    pb.add_argument("topic")
    pb.add_argument("--out", required=True)
    pb.add_argument("--count", type=int, required=True)
    h = sub.add_parser("hashes")
    h.add_argument("types", nargs="+")
    h.add_argument("--out", required=True)
    a = p.parse_args()
    rclpy.init()
    node = Node(f"judge_{os.getpid()}")
    try:
        if a.cmd == "watch":
            watch(node, a)
        elif a.cmd == "sim-time":
            sim_time(node, a)
        elif a.cmd == "set-param":
            write(a.out, set_param(node, a.node, a.name, a.value))
        elif a.cmd == "publish":
            publish(node, a)
        else:
            hashes(node, a)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
