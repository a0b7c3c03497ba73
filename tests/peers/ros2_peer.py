#!/usr/bin/env python3
"""A ROS 2 peer built on Eclipse Cyclone DDS (PyPI `cyclonedds`): an independent DDS
implementation that speaks to heapflow's nodes the way a ROS 2 machine running
rmw_cyclonedds_cpp (Jazzy) would.  Not heapflow code: a yardstick for the tests.

  ros2_peer.py echo /profile heapflow_msgs/msg/ProfileScan --count 20 --summary s.json
  ros2_peer.py nodes --timeout 5 --summary n.json [--until heapflow_sim ...]
  ros2_peer.py publish-profile --count 100 --rate 50 [--start-file F]
  ros2_peer.py publish-bad /profile heapflow_msgs/msg/ProfileScan --count 3
  ros2_peer.py param-set heapflow_sim vibration.amplitude_mm 0.05
  ros2_peer.py param-get heapflow_sim vibration.amplitude_mm
  ros2_peer.py param-list heapflow_sim

For tests that must not race the machine's speed: `echo --matched-file F` is written
once the reader has matched a writer (a Cyclone DDS volatile reader that matches late
skips what was sent before), `--first-file F` once a first message came, `--until
FIELD=VALUE` (repeatable, met in order) keeps collecting until those values showed;
the publishers wait for every acknowledgement and exit 1 without them.

Types are built at run time from the project's msg/ folder (--msg-dir, default the
repository's msg/) and the standard interfaces in rosidl.py.  ROS_DOMAIN_ID (or
--domain) picks the DDS domain.  Run it only inside a loopback-only network
namespace (tests/common/netns.rs makes one): DDS discovery multicasts on every
interface it finds.

Wire conventions followed (ROS 2 Jazzy):
* topic /x -> DDS topic rt/x; type pkg/msg/T -> pkg::msg::dds_::T_ (final, XCDR1);
* ros_discovery_info: rmw_dds_common/ParticipantEntitiesInfo, 16-byte Gid, published
  reliable + transient-local, so it is read reliable + transient-local;
* services: rmw_cyclonedds framing (rosidl.request_header_type), topics
  rq/<service>Request and rr/<service>Reply, QoS rmw_qos_profile_services_default
  (reliable, volatile, keep-last 10)."""
import argparse
import json
import math
import os
import re
import signal
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
DEFAULT_MSG_DIR = os.path.normpath(os.path.join(HERE, "..", "..", "msg"))

import rosidl  # noqa: E402
from cyclonedds.core import Policy, Qos, ReadCondition, SampleState, ViewState, InstanceState, WaitSet  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402

NS = 1_000_000_000

# SIGTERM/SIGINT end a collecting loop early; the summary of what came is still written.
STOP = []


def _stop(signum, frame):
    STOP.append(signum)


signal.signal(signal.SIGTERM, _stop)
signal.signal(signal.SIGINT, _stop)


def log(*a):
    print("ros2_peer:", *a, file=sys.stderr, flush=True)


def qos(reliability="reliable", durability="volatile", depth=10):
    """A ROS-style QoS: KEEP_LAST(depth), reliable/best-effort, volatile/transient-local
    (max blocking time 100 ms for reliable writers, as rmw's default)."""
    rel = (Policy.Reliability.Reliable(duration(milliseconds=100)) if reliability == "reliable"
           else Policy.Reliability.BestEffort)
    dur = (Policy.Durability.TransientLocal if durability == "transient_local"
           else Policy.Durability.Volatile)
    return Qos(rel, dur, Policy.History.KeepLast(depth))


def valid(samples):
    return [s for s in samples if type(s).__name__ != "InvalidSample"]


def finite(v):
    """JSON-safe: NaN and infinities as strings (serde_json and strict JSON reject them)."""
    if isinstance(v, float) and not math.isfinite(v):
        return "NaN" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, dict):
        return {k: finite(x) for k, x in v.items()}
    if isinstance(v, list):
        return [finite(x) for x in v]
    return v


def shortened(v, keep=4, limit=8):
    """Arrays longer than `limit` cut to their first `keep` items plus a '...(n)' marker."""
    if isinstance(v, dict):
        return {k: shortened(x, keep, limit) for k, x in v.items()}
    if isinstance(v, list):
        if len(v) > limit:
            return [shortened(x, keep, limit) for x in v[:keep]] + [f"...({len(v)})"]
        return [shortened(x, keep, limit) for x in v]
    return v


def stamp_ns(plain):
    """header.stamp, else clock (rosgraph_msgs/Clock), else stamp, as integer ns."""
    s = (plain.get("header") or {}).get("stamp") or plain.get("clock") or plain.get("stamp")
    if isinstance(s, dict) and "sec" in s and "nanosec" in s:
        return s["sec"] * NS + s["nanosec"]
    return None


def dotted(plain, path):
    v = plain
    for part in path.split("."):
        if isinstance(v, list):
            v = v[int(part)]
        else:
            v = v[part]
    return v


def write_json(path, obj):
    text = json.dumps(finite(obj), indent=1, allow_nan=False)
    if path:
        with open(path, "w") as f:
            f.write(text + "\n")
    return text


class Graph:
    """Watches ros_discovery_info: the ROS nodes each participant announces."""

    def __init__(self, dp, reg):
        info_t = reg.msg("rmw_dds_common/ParticipantEntitiesInfo")
        self.reader = DataReader(dp, Topic(dp, "ros_discovery_info", info_t),
                                 qos=qos("reliable", "transient_local", 64))
        self.nodes = {}  # "/ns/name" -> {"namespace", "name"}
        self.participants = set()

    def poll(self):
        for s in valid(self.reader.take(N=64)):
            self.participants.add(bytes(s.gid.data).hex())
            for e in s.node_entities_info_seq:
                ns = e.node_namespace
                full = ns.rstrip("/") + "/" + e.node_name
                self.nodes[full] = {"namespace": ns, "name": e.node_name}

    def names(self):
        return sorted({v["name"] for v in self.nodes.values()})

    def summary(self):
        return {"nodes": sorted(self.nodes), "node_names": self.names(),
                "participants_with_nodes": len(self.participants)}


def offered_qos(reader, seen):
    """Records the QoS offered by each writer matched to `reader` (by instance handle)
    into `seen`: reliability and durability as Cyclone names them."""
    for h in reader.get_matched_publications():
        if h in seen:
            continue
        try:
            d = reader.get_matched_publication_data(h)
        except Exception:  # the writer went away meanwhile
            continue
        if d is None:
            continue
        pol = {}
        for p in d.qos:
            text = str(p).replace("Policy.", "")
            # (History is not part of SEDP discovery data: Cyclone would show its
            # own default for a remote writer, so it is not reported.)
            for key in ("Reliability", "Durability"):
                if text.startswith(key + ".") or text.startswith(key + "("):
                    pol[key.lower()] = text[len(key) + 1:] if text.startswith(key + ".") else text
        pol["type_name"] = d.type_name
        seen[h] = pol


def participant(a):
    return DomainParticipant(a.domain)


def touch(path):
    if path:
        with open(path, "w") as f:
            f.write(f"{os.getpid()}\n")


# ---------------------------------------------------------------------------- echo

def cmd_echo(a, reg):
    cls = reg.msg(a.type)
    dp = participant(a)
    # ros2 topic echo (Jazzy, ros2topic/verb/echo.py choose_qos) starts from the
    # sensor_data profile (best effort, volatile, KEEP_LAST 5) and switches reliability
    # and durability to what all current publishers offer; against heapflow's reliable,
    # volatile writers that is reliable + volatile + KEEP_LAST 5, the default here.
    reader = DataReader(dp, Topic(dp, rosidl.dds_topic(a.topic), cls),
                        qos=qos(a.qos, a.durability, a.depth))
    graph = Graph(dp, reg)
    ws = WaitSet(dp)
    ws.attach(ReadCondition(reader, SampleState.Any | ViewState.Any | InstanceState.Any))
    ws.attach(ReadCondition(graph.reader, SampleState.Any | ViewState.Any | InstanceState.Any))
    touch(a.ready_file)
    log(f"echo {a.topic} ({a.type}) domain {a.domain} qos {a.qos}/{a.durability}/depth {a.depth}: ready")

    n, stamps, lengths, series = 0, [], {}, {f: [] for f in a.series}
    first = last = None
    t0 = time.time()
    deadline = t0 + a.timeout
    first_at = None
    writers = {}
    # Conditions met in the order given; `reached` once the last one is.
    until = []
    for u in a.until:
        field, _, want = u.partition("=")
        until.append((field, float(want)))
    met = 0
    reached = not until
    matched_written = False
    while time.time() < deadline and not STOP:
        if a.matched_file and not matched_written and reader.get_matched_publications():
            touch(a.matched_file)
            matched_written = True
        if n >= a.count and reached:
            break
        ws.wait(duration(milliseconds=50))
        for s in valid(reader.take(N=256)):
            n += 1
            plain = rosidl.to_plain(s)
            if first is None:
                first, first_at = plain, time.time() - t0
                touch(a.first_file)
            last = plain
            st = stamp_ns(plain)
            if st is not None:
                stamps.append(st)
            for k, v in plain.items():
                if isinstance(v, list):
                    lengths.setdefault(k, set()).add(len(v))
            for f in a.series:
                try:
                    series[f].append(dotted(plain, f))
                except (KeyError, IndexError, ValueError):
                    series[f].append(None)
            if a.print:
                print(json.dumps(finite(shortened(plain))), flush=True)
            if not reached:
                field, want = until[met]
                try:
                    v = float(dotted(plain, field))
                    if abs(v - want) <= 1e-9 * max(abs(want), 1e-300):
                        met += 1
                        reached = met == len(until)
                except (KeyError, IndexError, ValueError, TypeError):
                    pass
            if n >= a.count and reached:
                break
        graph.poll()
        offered_qos(reader, writers)
    # A last look at the graph: the publisher's node may have announced itself late.
    graph.poll()
    gaps = [b - x for x, b in zip(stamps, stamps[1:])]
    show = (lambda v: v) if a.full else shortened
    summary = {
        "topic": a.topic, "type": a.type, "domain": a.domain,
        "qos": {"reliability": a.qos, "durability": a.durability, "depth": a.depth},
        "count": n, "wanted": a.count, "timed_out": n < a.count or not reached,
        "until": a.until, "until_reached": reached,
        "stopped_by_signal": bool(STOP),
        "stamps": [s / NS for s in stamps], "stamps_ns": stamps, "gaps_ns": gaps,
        "gap_min": min(gaps) / NS if gaps else None, "gap_max": max(gaps) / NS if gaps else None,
        "array_lengths": {k: sorted(v) for k, v in lengths.items()},
        "first": show(first) if first is not None else None,
        "last": show(last) if last is not None else None,
        "series": series,
        "writers": list(writers.values()),
        "first_after_s": round(first_at, 3) if first_at is not None else None,
        "seconds": round(time.time() - t0, 3),
    }
    summary.update(graph.summary())
    text = write_json(a.summary, summary)
    if not a.summary:
        print(text)
    if n < a.count or not reached:
        why = "stopped by a signal" if STOP else f"timed out after {a.timeout} s"
        log(f"{why} with {n} of {a.count} messages on {a.topic}"
            + ("" if reached else f", {a.until[met]} never seen"))
        return 1
    return 0


# --------------------------------------------------------------------------- nodes

def cmd_nodes(a, reg):
    dp = participant(a)
    graph = Graph(dp, reg)
    ws = WaitSet(dp)
    ws.attach(ReadCondition(graph.reader, SampleState.Any | ViewState.Any | InstanceState.Any))
    touch(a.ready_file)
    t0 = time.time()
    wanted = set(a.until)
    while time.time() - t0 < a.timeout and not STOP:
        ws.wait(duration(milliseconds=100))
        graph.poll()
        if wanted and wanted <= set(graph.names()):
            break
    summary = graph.summary()
    summary.update({"domain": a.domain, "until": sorted(wanted),
                    "missing": sorted(wanted - set(graph.names())),
                    "seconds": round(time.time() - t0, 3)})
    text = write_json(a.summary, summary)
    if not a.summary:
        print(text)
    if wanted:
        return 0 if not summary["missing"] else 1
    return 0 if graph.nodes else 1


# ----------------------------------------------------------------- publish-profile

def load_heights(path):
    """Scans from a file: a JSON list (one scan) or list of lists (scans, cycled), or
    numbers separated by white space/commas, one scan per non-empty line."""
    text = open(path).read()
    if text.lstrip().startswith("["):
        data = json.loads(text)  # NaN is accepted, as Python writes it
        rows = data if data and isinstance(data[0], list) else [data]
    else:
        rows = [[float(x) for x in re.split(r"[\s,]+", line.strip()) if x]
                for line in text.splitlines() if line.strip()]
    rows = [[float("nan") if x is None else float(x) for x in r] for r in rows]
    if not rows or not rows[0]:
        raise SystemExit(f"{path}: no heights")
    return rows


def matched_readers(writer, topic, wanted, wait):
    """Waits up to `wait` s for `wanted` readers of `writer`; the number matched, logged
    when short."""
    t0 = time.time()
    while len(writer.get_matched_subscriptions()) < wanted and time.time() - t0 < wait:
        time.sleep(0.02)
    matched = len(writer.get_matched_subscriptions())
    if matched < wanted:
        log(f"{matched} of {wanted} readers of {topic} matched within {wait} s")
    return matched


def acknowledged(writer, topic, linger):
    """Waits up to `linger` s for every reader's acknowledgement; whether they came,
    logged when not."""
    acked = bool(writer.wait_for_acks(duration(seconds=linger)))
    if not acked:
        log(f"the readers of {topic} did not acknowledge within {linger} s")
    return acked


def cmd_publish_profile(a, reg):
    scan_t = reg.msg("heapflow_msgs/msg/ProfileScan")
    header_t = reg.msg("std_msgs/Header")
    time_t = reg.msg("builtin_interfaces/Time")
    if a.heights_file:
        rows = load_heights(a.heights_file)
    else:
        # The synthetic pile flank: h(x) = h0 + slope * x over the whole line, so a
        # least-squares slope anywhere on it is exactly `slope`.
        rows = [[a.h0 + a.slope * (a.x_min + p * a.pitch) for p in range(a.pixels)]]
    dp = participant(a)
    writer = DataWriter(dp, Topic(dp, rosidl.dds_topic(a.topic), scan_t),
                        qos=qos("reliable", "volatile", a.depth))
    clock_w = None
    if a.clock:
        clock_t = reg.msg("rosgraph_msgs/msg/Clock")
        clock_w = DataWriter(dp, Topic(dp, "rt/clock", clock_t), qos=qos("best_effort", "volatile", 1))
    t0 = time.time()
    matched = matched_readers(writer, a.topic, a.min_readers, a.wait)
    if matched < a.min_readers and not a.publish_anyway:
        return 1
    if a.start_file:
        # The reader's side of discovery: a Cyclone DDS volatile reader that matches a
        # writer late skips what the writer sent before, so the reader says when.
        while not os.path.exists(a.start_file) and time.time() - t0 < a.wait:
            time.sleep(0.02)
        if not os.path.exists(a.start_file):
            log(f"no start file {a.start_file} within {a.wait} s")
            return 1
    step_ns = round(a.stamp_step * NS)
    t0_ns = round(a.t0 * NS)
    period = 1.0 / a.rate if a.rate > 0 else 0.0
    start = time.time()
    sent = []
    for i in range(a.count):
        if period:
            delay = start + i * period - time.time()
            if delay > 0:
                time.sleep(delay)
        heights = rows[i % len(rows)]
        st = t0_ns + i * step_ns
        stamp = time_t(sec=st // NS, nanosec=st % NS)
        msg = scan_t(header=header_t(stamp=stamp, frame_id=a.frame_id),
                     x_min=a.x_min, x_increment=a.pitch, scan_time=a.stamp_step,
                     time_increment=0.0, z_min=a.z_min, z_max=a.z_max,
                     heights=list(heights),
                     intensities=[0.0 if math.isnan(h) else 1.0 for h in heights])
        if clock_w is not None:
            clock_w.write(clock_t(clock=stamp))
        writer.write(msg)
        sent.append(st)
    acked = acknowledged(writer, a.topic, a.linger) if matched else False
    summary = {"topic": a.topic, "published": len(sent), "matched_readers": matched,
               "first_stamp": sent[0] / NS if sent else None,
               "last_stamp": sent[-1] / NS if sent else None,
               "pixels": len(rows[0]), "acked": bool(acked),
               "seconds": round(time.time() - start, 3)}
    text = write_json(a.summary, summary)
    if not a.summary:
        print(text)
    return 1 if matched and not acked else 0


def cmd_publish_bad(a, reg):
    """Publishes samples that carry a topic's type name but not its layout. `--shape
    byte`: a single int8, far too short for any heapflow message; `--shape truncated`:
    a valid std_msgs/Header and one float32, a message cut after its second field (for
    ProfileScan, after x_min). A reader must drop them and go on."""
    import cyclonedds.idl.types as it
    typename = rosidl.dds_type_name(a.type)
    if a.shape == "truncated":
        header_t = reg.msg("std_msgs/Header")
        time_t = reg.msg("builtin_interfaces/Time")
        cut = rosidl._new_struct("Cut", typename, {"header": header_t, "x_min": it.float32})
        bad = lambda junk: cut(header=header_t(stamp=time_t(sec=junk, nanosec=0),  # noqa: E731
                                               frame_id="cut"), x_min=0.0)
    else:
        bad = rosidl._new_struct("Bad", typename, {"junk": it.int8})
    dp = participant(a)
    writer = DataWriter(dp, Topic(dp, rosidl.dds_topic(a.topic),
                                  cut if a.shape == "truncated" else bad),
                        qos=qos("reliable", "volatile", 10))
    if matched_readers(writer, a.topic, a.min_readers, a.wait) < a.min_readers:
        return 1
    for i in range(a.count):
        writer.write(bad(junk=i))
    acked = acknowledged(writer, a.topic, a.linger)
    print(write_json(a.summary, {"topic": a.topic, "type": typename, "published": a.count,
                                 "acked": acked}))
    return 0 if acked else 1


def cmd_publish_reading(a, reg):
    """Publishes lab_msgs/msg/Reading (a type heapflow does not know): reading i has
    index i, temperature 290 + 0.5 i K, two channels and a note, stamped i * 0.1 s."""
    reading_t = reg.msg("lab_msgs/msg/Reading")
    channel_t = reg.msg("lab_msgs/msg/Channel")
    header_t = reg.msg("std_msgs/Header")
    time_t = reg.msg("builtin_interfaces/Time")
    dp = participant(a)
    writer = DataWriter(dp, Topic(dp, rosidl.dds_topic(a.topic), reading_t),
                        qos=qos(a.reliability, "volatile", 10))
    matched = matched_readers(writer, a.topic, 1, a.wait)
    if matched < 1:
        return 1
    for i in range(a.count):
        st = i * NS // 10
        writer.write(reading_t(
            header=header_t(stamp=time_t(sec=st // NS, nanosec=st % NS), frame_id="lab"),
            temperature_k=290.0 + 0.5 * i, index=i,
            channels=[channel_t(name="a", value=float(i)), channel_t(name="b", value=-1.0)],
            note=f"reading {i}"))
        time.sleep(1.0 / a.rate)
    acked = acknowledged(writer, a.topic, a.linger)
    print(write_json(a.summary, {"topic": a.topic, "published": a.count, "matched": matched,
                                 "acked": acked}))
    return 1 if a.reliability == "reliable" and not acked else 0


# ------------------------------------------------------------------ param services

PTYPE = {"not_set": 0, "bool": 1, "integer": 2, "double": 3, "string": 4, "byte_array": 5,
         "bool_array": 6, "integer_array": 7, "double_array": 8, "string_array": 9}
PTYPE_NAME = {v: k for k, v in PTYPE.items()}
VALUE_FIELD = {1: "bool_value", 2: "integer_value", 3: "double_value", 4: "string_value",
               5: "byte_array_value", 6: "bool_array_value", 7: "integer_array_value",
               8: "double_array_value", 9: "string_array_value"}


def parse_value(text, ptype="auto"):
    """A command-line value -> (ParameterType, python value), typed the way
    `ros2 param set` types it (a YAML scalar or list): true/false -> bool,
    integers -> integer, other numbers -> double, [..] -> arrays, else string."""
    def scalar(s):
        s = s.strip()
        low = s.lower()
        if low in ("true", "false"):
            return 1, low == "true"
        if re.fullmatch(r"[-+]?\d+", s):
            return 2, int(s)
        try:
            if re.fullmatch(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?|[-+]?\.?(inf|nan)", low):
                return 3, float(s)
        except ValueError:
            pass
        return 4, s.strip("'\"")
    if ptype != "auto":
        code = PTYPE[ptype]
        conv = {1: lambda s: s.strip().lower() == "true", 2: int, 3: float, 4: str}
        if code in conv:
            return code, conv[code](text)
        items = [x for x in text.strip().strip("[]").split(",") if x.strip()]
        return code, [conv[code - 5 if code > 5 else 2](x) for x in items]
    t = text.strip()
    if t.startswith("[") and t.endswith("]"):
        items = [scalar(x) for x in t[1:-1].split(",") if x.strip()]
        kinds = {k for k, _ in items}
        if not items:
            return 9, []
        if kinds == {2, 3}:
            return 8, [float(v) for _, v in items]
        if len(kinds) == 1:
            k = kinds.pop()
            return {1: 6, 2: 7, 3: 8, 4: 9}[k], [v for _, v in items]
        return 9, [str(v) for _, v in items]
    return scalar(t)


def parameter_value(reg, code, value):
    pv_t = reg.msg("rcl_interfaces/ParameterValue")
    fields = dict(type=code, bool_value=False, integer_value=0, double_value=0.0,
                  string_value="", byte_array_value=[], bool_array_value=[],
                  integer_array_value=[], double_array_value=[], string_array_value=[])
    if code in VALUE_FIELD:
        fields[VALUE_FIELD[code]] = value
    return pv_t(**fields)


def plain_value(pv):
    code = pv.type
    return {"type": PTYPE_NAME.get(code, code),
            "value": rosidl.to_plain(getattr(pv, VALUE_FIELD[code])) if code in VALUE_FIELD else None}


def call_service(a, reg, node, service, srv_type, make_request):
    """One request to `<node>/<service>`; returns (reply or None, facts).

    --framing cyclone (default): framed as rmw_cyclonedds frames it, the request
    header (guid, seq) first in the payload; the request is resent with a new
    sequence number every `a.retry` seconds until a reply carrying our guid and one
    of our sequence numbers arrives, or `a.timeout` passes.

    --framing basic: bare request and response structs, as rmw_fastrtps sends them
    (the request id travels in the RTPS sample identity / related-sample-identity
    inline QoS, which the Python binding does not expose): the first reply after a
    request is taken as its answer, so this mode needs a namespace where the peer is
    the only client of that service.  make_request gets header=None then."""
    cyclone = a.framing == "cyclone"
    req_t, resp_t = reg.srv(srv_type, header=cyclone)
    header_t = rosidl.request_header_type()
    name = "/" + node.strip("/") + "/" + service
    rq, rr = rosidl.service_topics(name)
    dp = participant(a)
    service_qos = qos("reliable", "volatile", 10)  # rmw_qos_profile_services_default
    if cyclone:
        # rmw_cyclonedds tags a client's request writer and reply reader with USER_DATA
        # "clientid=<id>;" (rmw_node.cpp create_cs_client_service; it appends
        # "typehash=RIHS01_...;", omitted here): 12 bytes of the participant's GUID
        # prefix and a big-endian counter, printed as csid_to_string does (hex bytes
        # joined by '.', only the first zero-padded).  A service uses it to wait until
        # the client's reply reader is matched (check_for_response_reader).
        prefix = dp.get_guid().bytes[:12]
        csid = prefix + (1).to_bytes(4, "big")
        text = f"{csid[0]:02x}" + "".join(f".{b:x}" for b in csid[1:])
        service_qos = Qos(*service_qos, Policy.Userdata(data=f"clientid={text};".encode()))
    writer = DataWriter(dp, Topic(dp, rq, req_t), qos=service_qos)
    # --late-reader S: the reply reader is made S s after the first request, so that
    # the request reaches the service before the service can have matched the reader.
    late = a.late_reader

    def make_reader():
        r = DataReader(dp, Topic(dp, rr, resp_t), qos=service_qos)
        ws.attach(ReadCondition(r, SampleState.Any | ViewState.Any | InstanceState.Any))
        return r

    ws = WaitSet(dp)
    reader = None if late else make_reader()
    facts = {"service": name, "request_topic": rq, "reply_topic": rr,
             "request_type": req_t.__idl_typename__, "framing": a.framing,
             "domain": a.domain}
    t0 = time.time()
    deadline = t0 + a.timeout
    def matched():
        return bool(writer.get_matched_subscriptions()
                    and (reader is None or reader.get_matched_publications()))

    while time.time() < deadline and not matched():
        time.sleep(0.02)
    facts["matched"] = matched()
    facts["matched_after_s"] = round(time.time() - t0, 3)
    if not facts["matched"]:
        log(f"no service {name} found within {a.timeout} s "
            f"(request readers {len(writer.get_matched_subscriptions())}, "
            f"reply writers {len(reader.get_matched_publications()) if reader else '-'})")
        return None, facts
    if not late:
        time.sleep(0.2)  # the service's side of discovery (its reply writer matching us)
    # rmw_cyclonedds: header.guid = the client's request-writer instance handle (a
    # uint64; the Python binding may hand it back as a negative int64).
    guid = writer.get_instance_handle() & 0xFFFF_FFFF_FFFF_FFFF
    sent, seq, next_send = set(), 0, 0.0
    while time.time() < deadline:
        if time.time() >= next_send:
            seq += 1
            sent.add(seq)
            writer.write(make_request(header_t(guid=guid, seq=seq) if cyclone else None))
            next_send = time.time() + a.retry
            if reader is None:
                time.sleep(late)
                reader = make_reader()
        ws.wait(duration(milliseconds=50))
        for r in valid(reader.take(N=16)):
            if not cyclone or (r.header.guid == guid and r.header.seq in sent):
                facts.update({"requests_sent": seq,
                              "reply_seq": r.header.seq if cyclone else None,
                              "seconds": round(time.time() - t0, 3)})
                return r, facts
    facts.update({"requests_sent": seq, "seconds": round(time.time() - t0, 3)})
    log(f"service {name}: no reply within {a.timeout} s ({seq} request(s) sent)")
    return None, facts


def with_header(h, **fields):
    """Request fields, with the rmw_cyclonedds header first when there is one."""
    return ({"header": h} if h is not None else {}) | fields


def cmd_param_set(a, reg):
    code, value = parse_value(a.value, a.type)
    param_t = reg.msg("rcl_interfaces/Parameter")
    req_t, _ = reg.srv("rcl_interfaces/srv/SetParameters", header=a.framing == "cyclone")
    param = param_t(name=a.name, value=parameter_value(reg, code, value))
    reply, facts = call_service(a, reg, a.node, "set_parameters", "rcl_interfaces/srv/SetParameters",
                                lambda h: req_t(**with_header(h, parameters=[param])))
    out = {"node": a.node, "name": a.name, "value": value, "value_type": PTYPE_NAME[code],
           "replied": reply is not None}
    out.update(facts)
    if reply is not None:
        results = [{"successful": bool(r.successful), "reason": r.reason} for r in reply.results]
        out["results"] = results
        out["successful"] = bool(results) and all(r["successful"] for r in results)
        out["reason"] = "; ".join(r["reason"] for r in results if r["reason"])
    print(write_json(a.summary, out))
    return 0 if reply is not None else 1


def cmd_param_get(a, reg):
    req_t, _ = reg.srv("rcl_interfaces/srv/GetParameters", header=a.framing == "cyclone")
    reply, facts = call_service(a, reg, a.node, "get_parameters", "rcl_interfaces/srv/GetParameters",
                                lambda h: req_t(**with_header(h, names=list(a.names))))
    out = {"node": a.node, "names": list(a.names), "replied": reply is not None}
    out.update(facts)
    if reply is not None:
        out["values"] = [plain_value(v) for v in reply.values]
        if len(out["values"]) == 1:
            out.update(out["values"][0])
    print(write_json(a.summary, out))
    return 0 if reply is not None else 1


def cmd_param_list(a, reg):
    req_t, _ = reg.srv("rcl_interfaces/srv/ListParameters", header=a.framing == "cyclone")
    reply, facts = call_service(a, reg, a.node, "list_parameters", "rcl_interfaces/srv/ListParameters",
                                lambda h: req_t(**with_header(h, prefixes=list(a.prefix), depth=0)))
    out = {"node": a.node, "replied": reply is not None}
    out.update(facts)
    if reply is not None:
        out["names"] = sorted(reply.result.names)
    print(write_json(a.summary, out))
    return 0 if reply is not None else 1


def cmd_param_describe(a, reg):
    req_t, _ = reg.srv("rcl_interfaces/srv/DescribeParameters", header=a.framing == "cyclone")
    reply, facts = call_service(a, reg, a.node, "describe_parameters",
                                "rcl_interfaces/srv/DescribeParameters",
                                lambda h: req_t(**with_header(h, names=list(a.names))))
    out = {"node": a.node, "names": list(a.names), "replied": reply is not None}
    out.update(facts)
    if reply is not None:
        out["descriptors"] = [{
            "name": d.name, "type": PTYPE_NAME.get(d.type, d.type),
            "description": d.description, "additional_constraints": d.additional_constraints,
            "read_only": bool(d.read_only),
            "floating_point_range": [[r.from_value, r.to_value] for r in d.floating_point_range],
            "integer_range": [[r.from_value, r.to_value] for r in d.integer_range],
        } for d in reply.descriptors]
    print(write_json(a.summary, out))
    return 0 if reply is not None else 1


def cmd_param_types(a, reg):
    req_t, _ = reg.srv("rcl_interfaces/srv/GetParameterTypes", header=a.framing == "cyclone")
    reply, facts = call_service(a, reg, a.node, "get_parameter_types",
                                "rcl_interfaces/srv/GetParameterTypes",
                                lambda h: req_t(**with_header(h, names=list(a.names))))
    out = {"node": a.node, "names": list(a.names), "replied": reply is not None}
    out.update(facts)
    if reply is not None:
        out["types"] = [PTYPE_NAME.get(t, t) for t in reply.types]
    print(write_json(a.summary, out))
    return 0 if reply is not None else 1


# ------------------------------------------------------------------------------ main

def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--msg-dir", action="append",
                   help=f"an interface package folder (repeatable; default {DEFAULT_MSG_DIR})")
    p.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID") or 0),
                   help="DDS domain (default $ROS_DOMAIN_ID or 0)")
    sub = p.add_subparsers(dest="cmd", required=True)

    def common(sp, timeout):
        sp.add_argument("--timeout", type=float, default=timeout, help="seconds")
        sp.add_argument("--summary", help="write the JSON result here")
        # also accepted after the subcommand
        sp.add_argument("--domain", type=int, default=argparse.SUPPRESS)
        sp.add_argument("--msg-dir", action="append", default=argparse.SUPPRESS)

    e = sub.add_parser("echo", help="subscribe like `ros2 topic echo`, summarise as JSON")
    e.add_argument("topic")
    e.add_argument("type", help="e.g. heapflow_msgs/msg/ProfileScan")
    e.add_argument("--count", type=int, default=1, help="messages to collect")
    common(e, 30.0)
    e.add_argument("--qos", choices=["reliable", "best_effort"], default="reliable")
    e.add_argument("--durability", choices=["volatile", "transient_local"], default="volatile")
    e.add_argument("--depth", type=int, default=5, help="KEEP_LAST depth (ros2 topic echo: 5)")
    e.add_argument("--series", action="append", default=[],
                   help="record this (dotted) field of every message, e.g. amplitude")
    e.add_argument("--full", action="store_true", help="first/last messages with whole arrays")
    e.add_argument("--print", action="store_true", help="print every message as a JSON line")
    e.add_argument("--ready-file", help="written once the readers exist")
    e.add_argument("--matched-file",
                   help="written once the reader has matched a writer (from then on it "
                        "gets everything that writer publishes)")
    e.add_argument("--first-file", help="written once the first message has arrived")
    e.add_argument("--until", metavar="FIELD=VALUE", action="append", default=[],
                   help="also collect until a message's (dotted) FIELD equals VALUE; "
                        "repeated, the conditions are met one after the other")

    n = sub.add_parser("nodes", help="the ROS node names seen on ros_discovery_info")
    common(n, 5.0)
    n.add_argument("--until", action="append", default=[],
                   help="stop early once this node name is seen (repeatable); exit 1 if not")
    n.add_argument("--ready-file", help="written once the reader exists")

    pp = sub.add_parser("publish-profile", help="publish synthetic ProfileScans on /profile")
    pp.add_argument("--count", type=int, default=100)
    pp.add_argument("--rate", type=float, default=50.0, help="wall-clock Hz (0: as fast as possible)")
    pp.add_argument("--heights-file", help="heights [m] per scan instead of the tilted line")
    pp.add_argument("--topic", default="/profile")
    pp.add_argument("--pixels", type=int, default=800)
    pp.add_argument("--pitch", type=float, default=50e-6, help="x_increment [m]")
    pp.add_argument("--x-min", type=float, default=0.0, help="[m]")
    pp.add_argument("--h0", type=float, default=0.010, help="height at x = 0 [m]")
    pp.add_argument("--slope", type=float, default=-0.35, help="dh/dx of the line")
    pp.add_argument("--z-min", type=float, default=-0.02)
    pp.add_argument("--z-max", type=float, default=0.02)
    pp.add_argument("--t0", type=float, default=0.0, help="stamp of the first scan [s]")
    pp.add_argument("--stamp-step", type=float, default=0.02, help="stamp spacing [s]")
    pp.add_argument("--frame-id", default="profiler")
    pp.add_argument("--depth", type=int, default=10, help="writer KEEP_LAST depth")
    pp.add_argument("--clock", action="store_true", help="also publish /clock with each scan")
    pp.add_argument("--wait", type=float, default=5.0, help="seconds to wait for a matched reader")
    pp.add_argument("--min-readers", type=int, default=1)
    pp.add_argument("--start-file", help="publish only once this file exists (see echo --matched-file)")
    pp.add_argument("--publish-anyway", action="store_true", help="publish even if no reader matched")
    pp.add_argument("--linger", type=float, default=60.0,
                    help="seconds to wait for acks at the end (exit 1 without them)")
    pp.add_argument("--summary")
    pp.add_argument("--domain", type=int, default=argparse.SUPPRESS)
    pp.add_argument("--msg-dir", action="append", default=argparse.SUPPRESS)

    pb = sub.add_parser("publish-bad", help="publish samples under TYPE's name that do not "
                                            "decode as TYPE (see --shape)")
    pb.add_argument("topic")
    pb.add_argument("type", help="e.g. heapflow_msgs/msg/ProfileScan")
    pb.add_argument("--count", type=int, default=3)
    pb.add_argument("--shape", choices=["byte", "truncated"], default="byte",
                    help="byte: a one-byte struct; truncated: a header and one float32")
    pb.add_argument("--wait", type=float, default=60.0, help="seconds to wait for the readers")
    pb.add_argument("--min-readers", type=int, default=1)
    pb.add_argument("--linger", type=float, default=60.0, help="seconds to wait for acks")
    common(pb, 10.0)

    pr = sub.add_parser("publish-reading", help="publish lab_msgs/msg/Reading messages")
    pr.add_argument("topic")
    pr.add_argument("--count", type=int, default=10)
    pr.add_argument("--rate", type=float, default=20.0, help="Hz")
    pr.add_argument("--wait", type=float, default=20.0, help="seconds to wait for a reader")
    pr.add_argument("--reliability", choices=["reliable", "best_effort"], default="reliable")
    pr.add_argument("--linger", type=float, default=60.0,
                    help="seconds to wait for acks at the end (exit 1 without them)")
    common(pr, 10.0)

    for verb, helptext in (("param-set", "set one parameter (rcl_interfaces/srv/SetParameters)"),
                           ("param-get", "get parameters (rcl_interfaces/srv/GetParameters)"),
                           ("param-list", "list parameters (rcl_interfaces/srv/ListParameters)"),
                           ("param-describe",
                            "describe parameters (rcl_interfaces/srv/DescribeParameters)"),
                           ("param-types",
                            "parameter types (rcl_interfaces/srv/GetParameterTypes)")):
        sp = sub.add_parser(verb, help=helptext)
        sp.add_argument("node", help="node name, e.g. heapflow_sim or /ns/node")
        if verb == "param-set":
            sp.add_argument("name")
            sp.add_argument("value")
            sp.add_argument("--type", choices=["auto"] + [k for k in PTYPE if k != "not_set"],
                            default="auto", help="parameter type (auto: as `ros2 param set` reads it)")
        elif verb in ("param-get", "param-describe", "param-types"):
            sp.add_argument("names", nargs="+")
        else:
            sp.add_argument("--prefix", action="append", default=[])
        common(sp, 10.0)
        sp.add_argument("--retry", type=float, default=2.0, help="resend after this many seconds")
        sp.add_argument("--late-reader", type=float, default=0.0, metavar="S",
                        help="make the reply reader only S s after the first request")
        sp.add_argument("--framing", choices=["cyclone", "basic"], default="cyclone",
                        help="service request framing: rmw_cyclonedds's (default) or "
                             "rmw_fastrtps's (see call_service)")

    a = p.parse_args(argv)
    reg = rosidl.Registry(a.msg_dir or [DEFAULT_MSG_DIR])
    cmd = {"echo": cmd_echo, "nodes": cmd_nodes, "publish-profile": cmd_publish_profile,
           "param-set": cmd_param_set, "param-get": cmd_param_get,
           "publish-reading": cmd_publish_reading, "publish-bad": cmd_publish_bad,
           "param-list": cmd_param_list, "param-describe": cmd_param_describe,
           "param-types": cmd_param_types}[a.cmd]
    return cmd(a, reg)


if __name__ == "__main__":
    sys.exit(main())
