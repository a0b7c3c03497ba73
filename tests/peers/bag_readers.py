#!/usr/bin/env python3
"""Read a rosbag2 bag with two independent third-party readers and summarise it.

  bag_readers.py BAG [--summary FILE] [--every-scan]

BAG is a bag folder (metadata.yaml + .mcap) or a single .mcap file. The readers:

  rosbags   (PyPI `rosbags`): rosbag2 reader; every type is registered from the
            ros2msg definitions embedded in the bag (no default typestore, so a
            missing or wrong definition is an error, not silently papered over);
  mcap      (PyPI `mcap` + `mcap-ros2-support`): the MCAP reference reader and its
            ROS 2 CDR decoder, which also decodes from the embedded schemas.

None of this is heapflow code: it is the yardstick for heapflow's bags. Prints
per-topic counts; with --summary writes strict JSON:

  {"ok": bool, "errors": [str],
   "topics": {TOPIC: {"type": str, "count_metadata": int|null,
                      "qos": [{"reliability", "durability", "depth"}] (rosbags' view),
                      "rosbags": READER, "mcap": READER}}}

  READER = {"count", "first_stamp": [sec, nanosec]|null, "last_stamp",
            "lengths": {field: [distinct lengths]},
            ProfileScan:    "first_heights_bits": [uint32 bit patterns of heights],
                            "first_intensities": [float|null]
            VibrationState: "t": [float per message], "t_bits": [uint64 bit patterns]
            other packages: "scalars": {field: [value per message]} (top-level scalars)
            PointCloud2:    "cloud": {height, width, point_step, row_step, is_dense,
                            is_bigendian, fields: [{name, offset, datatype, count}],
                            n_points, first_points: [{field: value}]}
            VelocityProfile: "first": {n_bins, steps, interval_bits, bin_size_bits,
                            half_width_bits, r_bits, height_bits, depth_bits, v_t_bits,
                            occupancy_bits} (float32 bit patterns)
            ShearBand:      "first": {a_bits, a_err_bits (uint64), n_points, valid,
                            r_bits, slope_bits, height_bits, v_t0_bits, h_s_bits,
                            h_s_over_h_bits}
            with --every-scan, also "every": one entry per message, in bag order:
            ProfileScan:    {stamp, frame_id, x_min_bits, x_increment_bits, heights_bits}
            PointCloud2:    {stamp, frame_id, height, width, point_step, row_step,
                            is_dense, is_bigendian, fields, x_bits, y_bits, z_bits}
                            (float32 bit patterns of each point's x, y, z)}

Exit status 0 only when both readers decode every message, agree on the counts and
on every summarised value, and (for a folder) match the counts in metadata.yaml."""
import argparse
import json
import math
import pathlib
import struct
import sys


def stamp_of(msg):
    """[sec, nanosec] of msg.header.stamp, or of msg.clock for rosgraph_msgs/Clock."""
    h = getattr(msg, "header", None)
    s = getattr(h, "stamp", None) if h is not None else getattr(msg, "clock", None)
    if s is None or not hasattr(s, "sec"):
        return None
    return [int(s.sec), int(s.nanosec)]


def f32_bits(values):
    """Exact bit patterns of float32 values (numpy array or list of Python floats)."""
    if hasattr(values, "view"):
        import numpy as np
        return [int(b) for b in np.asarray(values, dtype=np.float32).view(np.uint32)]
    return [struct.unpack("<I", struct.pack("<f", v))[0] for v in values]


def finite_or_none(v):
    v = float(v)
    return v if math.isfinite(v) else None


def plain_scalar(v):
    if hasattr(v, "item"):
        v = v.item()
    if isinstance(v, float):
        return finite_or_none(v)
    return v


DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def cloud_summary(msg):
    import numpy as np
    fields = [{"name": f.name, "offset": int(f.offset), "datatype": int(f.datatype),
               "count": int(f.count)} for f in msg.fields]
    data = bytes(msg.data)
    step = int(msg.point_step)
    order = ">" if msg.is_bigendian else "<"
    dtype = np.dtype({"names": [f["name"] for f in fields],
                      "formats": [order + DTYPES[f["datatype"]] for f in fields],
                      "offsets": [f["offset"] for f in fields],
                      "itemsize": step})
    n = len(data) // step if step else 0
    points = np.frombuffer(data[: n * step], dtype=dtype) if n else []
    first = [{name: plain_scalar(p[name]) for name in dtype.names} for p in points[:2]]
    return {"height": int(msg.height), "width": int(msg.width), "point_step": step,
            "row_step": int(msg.row_step), "is_dense": bool(msg.is_dense),
            "is_bigendian": bool(msg.is_bigendian), "fields": fields,
            "data_len": len(data), "n_points": n, "first_points": first}


def every_entry(short, msg):
    """One message of --every-scan, exactly (bit patterns), or None for other types."""
    if short == "ProfileScan":
        return {"stamp": stamp_of(msg), "frame_id": msg.header.frame_id,
                "x_min_bits": f32_bits([msg.x_min])[0],
                "x_increment_bits": f32_bits([msg.x_increment])[0],
                "heights_bits": f32_bits(msg.heights)}
    if short == "PointCloud2":
        import numpy as np
        c = cloud_summary(msg)
        order = ">" if msg.is_bigendian else "<"
        dtype = np.dtype({"names": [f["name"] for f in c["fields"]],
                          "formats": [order + DTYPES[f["datatype"]] for f in c["fields"]],
                          "offsets": [f["offset"] for f in c["fields"]],
                          "itemsize": c["point_step"]})
        n, data = c["n_points"], bytes(msg.data)
        points = np.frombuffer(data[: n * c["point_step"]], dtype=dtype)
        out = {"stamp": stamp_of(msg), "frame_id": msg.header.frame_id}
        out.update({k: c[k] for k in ("height", "width", "point_step", "row_step",
                                      "is_dense", "is_bigendian", "fields")})
        for axis in ("x", "y", "z"):
            out[axis + "_bits"] = f32_bits(points[axis]) if axis in dtype.names else None
        return out
    return None


def new_reader_summary():
    return {"count": 0, "first_stamp": None, "last_stamp": None, "lengths": {}}


def summarise(rs, msgtype, msg, every=False):
    """Fold one decoded message into a reader summary."""
    first = rs["count"] == 0
    rs["count"] += 1
    s = stamp_of(msg)
    if s is not None:
        if rs["first_stamp"] is None:
            rs["first_stamp"] = s
        rs["last_stamp"] = s
    fields = getattr(msg, "__dataclass_fields__", None) or getattr(msg, "__slots__", ())
    for name in fields:
        v = getattr(msg, name, None)
        # uint8[] arrives as bytes from mcap_ros2 and as a numpy array from rosbags.
        if isinstance(v, str) or not hasattr(v, "__len__"):
            continue
        lens = rs["lengths"].setdefault(name, [])
        if len(v) not in lens:
            lens.append(len(v))
            lens.sort()
    short = msgtype.split("/")[-1]
    if every:
        e = every_entry(short, msg)
        if e is not None:
            rs.setdefault("every", []).append(e)
    if short == "ProfileScan" and first:
        rs["first_heights_bits"] = f32_bits(msg.heights)
        rs["first_intensities"] = [finite_or_none(v) for v in msg.intensities]
    elif short == "VibrationState":
        rs.setdefault("t", []).append(finite_or_none(msg.t))
        # JSON readers need not parse decimals exactly (serde_json by default does
        # not); the bit pattern is exact.
        rs.setdefault("t_bits", []).append(struct.unpack("<Q", struct.pack("<d", msg.t))[0])
    elif short == "PointCloud2" and first:
        rs["cloud"] = cloud_summary(msg)
    elif short == "VelocityProfile" and first:
        rs["first"] = {"n_bins": int(msg.n_bins), "steps": int(msg.steps),
                       "interval_bits": f32_bits([msg.interval])[0],
                       "bin_size_bits": f32_bits([msg.bin_size])[0],
                       "half_width_bits": f32_bits([msg.half_width])[0]}
        for name in ("r", "height", "depth", "v_t", "occupancy"):
            rs["first"][name + "_bits"] = f32_bits(getattr(msg, name))
    elif short == "ShearBand" and first:
        rs["first"] = {"a_bits": struct.unpack("<Q", struct.pack("<d", msg.a))[0],
                       "a_err_bits": struct.unpack("<Q", struct.pack("<d", msg.a_err))[0],
                       "n_points": int(msg.n_points),
                       "valid": [bool(v) for v in msg.valid]}
        for name in ("r", "slope", "height", "v_t0", "h_s", "h_s_over_h"):
            rs["first"][name + "_bits"] = f32_bits(getattr(msg, name))
    elif not msgtype.startswith(("heapflow_msgs/", "rosgraph_msgs/", "sensor_msgs/")):
        # A foreign type (recorded raw): its top-level scalar fields, per message, so a
        # test can compare them with what the publisher sent.
        for name in fields:
            v = getattr(msg, name, None)
            if name.startswith("_"):
                continue  # reader bookkeeping (rosbags' __msgtype__), not a field
            if isinstance(v, str) or (not hasattr(v, "__len__") and
                                      (isinstance(v, (bool, int, float)) or hasattr(v, "item"))):
                rs.setdefault("scalars", {}).setdefault(name, []).append(plain_scalar(v))


def topic_entry(out, topic, msgtype):
    return out.setdefault(topic, {"type": msgtype, "count_metadata": None, "qos": [],
                                  "rosbags": new_reader_summary(),
                                  "mcap": new_reader_summary()})


def read_rosbags(bag, out, errors, every):
    from rosbags.highlevel import AnyReader
    try:
        with AnyReader([bag]) as r:
            for c in r.connections:
                t = topic_entry(out, c.topic, c.msgtype)
                if bag.is_dir():
                    t["count_metadata"] = c.msgcount
                for q in getattr(c.ext, "offered_qos_profiles", []) or []:
                    t["qos"].append({"reliability": q.reliability.name.lower(),
                                     "durability": q.durability.name.lower(),
                                     "depth": q.depth})
            for c, _, raw in r.messages():
                t = topic_entry(out, c.topic, c.msgtype)
                try:
                    msg = r.deserialize(raw, c.msgtype)
                except Exception as e:  # a message that does not decode is the finding
                    errors.append(f"rosbags could not decode a {c.msgtype} on {c.topic}: {e}")
                    continue
                summarise(t["rosbags"], c.msgtype, msg, every)
    except Exception as e:
        errors.append(f"rosbags could not read {bag}: {type(e).__name__}: {e}")


def read_mcap(files, out, errors, every):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    for f in files:
        try:
            with open(f, "rb") as fh:
                reader = make_reader(fh, decoder_factories=[DecoderFactory()])
                header = reader.get_header()
                if header.profile != "ros2":
                    errors.append(f"{f.name}: MCAP profile is {header.profile!r}, not 'ros2'")
                summary = reader.get_summary()
                for ch in (summary.channels.values() if summary else []):
                    sc = summary.schemas.get(ch.schema_id)
                    if sc is None or sc.encoding != "ros2msg" or ch.message_encoding != "cdr":
                        errors.append(f"{f.name}: channel {ch.topic} has schema encoding "
                                      f"{getattr(sc, 'encoding', None)!r} and message encoding "
                                      f"{ch.message_encoding!r}, not ros2msg/cdr")
                    if "offered_qos_profiles" not in ch.metadata:
                        errors.append(f"{f.name}: channel {ch.topic} has no offered_qos_profiles")
                for schema, channel, _, msg in reader.iter_decoded_messages():
                    t = topic_entry(out, channel.topic, schema.name)
                    summarise(t["mcap"], schema.name, msg, every)
        except Exception as e:
            errors.append(f"mcap reader failed in {f.name}: {type(e).__name__}: {e}")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("bag", type=pathlib.Path)
    p.add_argument("--summary", type=pathlib.Path)
    p.add_argument("--every-scan", action="store_true",
                   help="also list every ProfileScan and PointCloud2, bit for bit")
    a = p.parse_args()
    bag = a.bag
    if not bag.exists():
        sys.exit(f"{bag} does not exist")
    files = [bag] if bag.is_file() else sorted(bag.glob("*.mcap"))
    out, errors = {}, []
    if not files:
        errors.append(f"no .mcap file in {bag}")
    read_rosbags(bag, out, errors, a.every_scan)
    read_mcap(files, out, errors, a.every_scan)

    for topic, t in sorted(out.items()):
        nr, nm = t["rosbags"]["count"], t["mcap"]["count"]
        note = ""
        if nr != nm:
            note = "  <- readers disagree"
            errors.append(f"{topic}: rosbags decoded {nr} messages, mcap {nm}")
        elif json.dumps(t["rosbags"], sort_keys=True) != json.dumps(t["mcap"], sort_keys=True):
            note = "  <- decoded values differ"
            errors.append(f"{topic}: rosbags and mcap decode different values")
        if t["count_metadata"] is not None and t["count_metadata"] != nm:
            errors.append(f"{topic}: metadata.yaml says {t['count_metadata']} messages, "
                          f"the MCAP holds {nm}")
        print(f"{topic:24s} {t['type']:36s} rosbags={nr:7d} mcap={nm:7d}{note}")
    for e in errors:
        print("ERROR:", e)
    ok = not errors
    if a.summary:
        a.summary.write_text(json.dumps({"ok": ok, "errors": errors, "topics": out},
                                        indent=1, allow_nan=False))
    print("bag OK" if ok else "bag NOT OK")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
