#!/usr/bin/env python3
"""heapflow's parameter services as a ROS 2 Jazzy user meets them: real rclpy on
rmw_fastrtps_cpp (the ros-jazzy-* wheels, see tests/ros/params_real.rs for how they are
found).  Every subcommand prints one JSON object (and writes it to --summary).

  rclpy_params.py first-calls NODE --count N     N fresh clients, one first call each
  rclpy_params.py describe NODE NAME...          describe_parameters + get_parameter_types
  rclpy_params.py get NODE NAME...               get_parameters
  rclpy_params.py set NODE NAME VALUE [--type T] set_parameters (VALUE typed as
                                                 `ros2 param set` does, or as --type says)
  rclpy_params.py wait-fit NODE --mu X           waits for an /ndt_fit with mu held at X
                                                 (heapflow_msgs from the colcon build)

first-calls: each of the N calls is made by a new rclpy node with a new client, as
`ros2 param get` does: the client waits for the service (rclpy's wait_for_service), then
sends one get_parameters request at once, with no settling pause, and the time from the
send to the reply is recorded.  No request is ever resent.

Run it inside the loopback-only namespace (tests/common/netns.rs, netns_run.sh)."""
import argparse
import json
import math
import statistics
import sys
import time

import rclpy
import rclpy.executors
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import (DescribeParameters, GetParameters, GetParameterTypes,
                                SetParameters)

TYPE_NAME = {ParameterType.PARAMETER_NOT_SET: "not_set", ParameterType.PARAMETER_BOOL: "bool",
             ParameterType.PARAMETER_INTEGER: "integer",
             ParameterType.PARAMETER_DOUBLE: "double",
             ParameterType.PARAMETER_STRING: "string",
             ParameterType.PARAMETER_DOUBLE_ARRAY: "double_array"}
FIELD = {ParameterType.PARAMETER_BOOL: "bool_value",
         ParameterType.PARAMETER_INTEGER: "integer_value",
         ParameterType.PARAMETER_DOUBLE: "double_value",
         ParameterType.PARAMETER_STRING: "string_value",
         ParameterType.PARAMETER_DOUBLE_ARRAY: "double_array_value"}


def finite(v):
    """v with NaN and infinities as None: JSON has no NaN (an unfitted mu is NaN)."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [finite(x) for x in v]
    return v


def emit(a, out):
    text = json.dumps(finite(out), indent=1, sort_keys=True, allow_nan=False)
    if a.summary:
        with open(a.summary, "w") as f:
            f.write(text + "\n")
    print(text)


def call(node, srv, service, request, timeout):
    """(reply or None, seconds waiting for the service, seconds from send to reply)."""
    client = node.create_client(srv, service)
    t0 = time.monotonic()
    if not client.wait_for_service(timeout_sec=timeout):
        return None, time.monotonic() - t0, None
    t1 = time.monotonic()
    fut = client.call_async(request)
    executor = rclpy.executors.SingleThreadedExecutor(context=node.context)
    rclpy.spin_until_future_complete(node, fut, executor=executor, timeout_sec=timeout)
    t2 = time.monotonic()
    node.destroy_client(client)
    return (fut.result() if fut.done() else None), t1 - t0, t2 - t1


def value_of(pv):
    v = getattr(pv, FIELD[pv.type]) if pv.type in FIELD else None
    return {"type": TYPE_NAME.get(pv.type, pv.type),
            "value": list(v) if pv.type == ParameterType.PARAMETER_DOUBLE_ARRAY else v}


def cmd_first_calls(a):
    lat, found, missing = [], [], 0
    for i in range(a.count):
        # A context of its own: a new DDS participant, as a new `ros2 param` process has,
        # which heapflow has to discover before it can answer.
        ctx = rclpy.Context()
        rclpy.init(context=ctx)
        node = rclpy.create_node(f"first_call_{i}", context=ctx)
        reply, wait_s, call_s = call(node, GetParameters, f"/{a.node}/get_parameters",
                                     GetParameters.Request(names=[a.name]), a.timeout)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        found.append(wait_s)
        if reply is None or len(reply.values) != 1:
            missing += 1
        else:
            lat.append(call_s)
    lat_ms = sorted(x * 1e3 for x in lat)

    def q(p):
        return round(lat_ms[min(len(lat_ms) - 1, int(p * len(lat_ms)))], 2) if lat_ms else None
    emit(a, {"node": a.node, "calls": a.count, "answered": len(lat), "unanswered": missing,
             "median_ms": round(statistics.median(lat_ms), 2) if lat_ms else None,
             "p90_ms": q(0.9), "max_ms": round(max(lat_ms), 2) if lat_ms else None,
             "over_1s": sum(x > 1000 for x in lat_ms),
             "latencies_ms": [round(x, 2) for x in lat_ms],
             "wait_for_service_median_ms": round(statistics.median(found) * 1e3, 2)})
    return 0 if missing == 0 else 1


def cmd_describe(a):
    node = rclpy.create_node("rclpy_params_describe")
    d, _, _ = call(node, DescribeParameters, f"/{a.node}/describe_parameters",
                   DescribeParameters.Request(names=a.names), a.timeout)
    t, _, _ = call(node, GetParameterTypes, f"/{a.node}/get_parameter_types",
                   GetParameterTypes.Request(names=a.names), a.timeout)
    node.destroy_node()
    out = {"node": a.node, "names": a.names, "replied": d is not None and t is not None}
    if d is not None:
        out["descriptors"] = [{
            "name": x.name, "type": TYPE_NAME.get(x.type, x.type),
            "description": x.description, "additional_constraints": x.additional_constraints,
            "read_only": bool(x.read_only),
            "floating_point_range": [[r.from_value, r.to_value, r.step]
                                     for r in x.floating_point_range],
            "integer_range": [[r.from_value, r.to_value, r.step] for r in x.integer_range],
        } for x in d.descriptors]
    if t is not None:
        out["types"] = [TYPE_NAME.get(x, x) for x in t.types]
    emit(a, out)
    return 0 if out["replied"] else 1


def cmd_get(a):
    node = rclpy.create_node("rclpy_params_get")
    r, _, _ = call(node, GetParameters, f"/{a.node}/get_parameters",
                   GetParameters.Request(names=a.names), a.timeout)
    node.destroy_node()
    out = {"node": a.node, "names": a.names, "replied": r is not None}
    if r is not None:
        out["values"] = [value_of(v) for v in r.values]
    emit(a, out)
    return 0 if r is not None else 1


def typed(text, kind):
    """A ParameterValue from text, as `ros2 param set` types it (or as `kind` says)."""
    pv = ParameterValue()
    if kind in (None, "auto"):
        low = text.lower()
        if low in ("true", "false"):
            kind = "bool"
        else:
            try:
                int(text)
                kind = "integer"
            except ValueError:
                try:
                    float(text)
                    kind = "double"
                except ValueError:
                    kind = "string"
    if kind == "bool":
        pv.type, pv.bool_value = ParameterType.PARAMETER_BOOL, text.lower() == "true"
    elif kind == "integer":
        pv.type, pv.integer_value = ParameterType.PARAMETER_INTEGER, int(text)
    elif kind == "double":
        pv.type, pv.double_value = ParameterType.PARAMETER_DOUBLE, float(text)
    else:
        pv.type, pv.string_value = ParameterType.PARAMETER_STRING, text
    return pv


def cmd_set(a):
    node = rclpy.create_node("rclpy_params_set")
    p = Parameter(name=a.name, value=typed(a.value, a.type))
    r, _, _ = call(node, SetParameters, f"/{a.node}/set_parameters",
                   SetParameters.Request(parameters=[p]), a.timeout)
    node.destroy_node()
    out = {"node": a.node, "name": a.name, "value": a.value, "replied": r is not None}
    if r is not None:
        out["successful"] = all(x.successful for x in r.results) and len(r.results) == 1
        out["reason"] = "; ".join(x.reason for x in r.results if x.reason)
    emit(a, out)
    return 0 if r is not None else 1


def cmd_wait_fit(a):
    from heapflow_msgs.msg import NdtFit
    node = rclpy.create_node("rclpy_params_wait_fit")
    seen = []
    node.create_subscription(NdtFit, "/ndt_fit", seen.append, 10)
    deadline = time.monotonic() + a.timeout
    hit = None
    while hit is None and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
        hit = next((f for f in seen if f.mu_fixed and abs(f.mu - a.mu) < 1e-12), None)
    node.destroy_node()
    out = {"node": a.node, "fits": len(seen), "found": hit is not None,
           "mu": [f.mu for f in seen], "mu_fixed": [bool(f.mu_fixed) for f in seen]}
    emit(a, out)
    return 0 if hit is not None else 1


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)

    def common(sp):
        sp.add_argument("node")
        sp.add_argument("--timeout", type=float, default=30.0, help="seconds per call")
        sp.add_argument("--summary", help="also write the JSON here")
    f = sub.add_parser("first-calls")
    common(f)
    f.add_argument("--count", type=int, default=100)
    f.add_argument("--name", default="seed", help="the parameter each call gets")
    d = sub.add_parser("describe")
    common(d)
    d.add_argument("names", nargs="+")
    g = sub.add_parser("get")
    common(g)
    g.add_argument("names", nargs="+")
    s = sub.add_parser("set")
    common(s)
    s.add_argument("name")
    s.add_argument("value")
    s.add_argument("--type", choices=["auto", "bool", "integer", "double", "string"])
    w = sub.add_parser("wait-fit")
    common(w)
    w.add_argument("--mu", type=float, required=True)
    a = p.parse_args()
    rclpy.init()
    try:
        return {"first-calls": cmd_first_calls, "describe": cmd_describe, "get": cmd_get,
                "set": cmd_set, "wait-fit": cmd_wait_fit}[a.cmd](a)
    finally:
        rclpy.shutdown()


if __name__ == "__main__":
    sys.exit(main())
