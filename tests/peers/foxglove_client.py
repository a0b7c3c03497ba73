#!/usr/bin/env python3
"""A Foxglove WebSocket client (foxglove.websocket.v1) that judges heapflow's live view.

Third-party code only: the `websockets` library speaks WebSocket, and mcap-ros2-support's
decoder decodes each message with the `ros2msg` schema the server advertised. The
protocol framing (JSON ops, binary opcode 1 = messageData, 2 = time) is read here as the
specification writes it.

Modes:
  listen     connect, read serverInfo and advertise, subscribe to --topics, collect for
             --seconds after the first message of the first topic, or until it has
             --count messages, or until the server closes; write a JSON report to --out
             (each message with its receive time, monotonic seconds).
  stall      connect, subscribe to every channel, then never read for --seconds.
  garbage    connect, send bytes that are no protocol message, report whether the server
             closed the connection.

A channel with encoding "json" (heapflow's /profile/xy) is decoded with json.loads.

Exit code 0 when the mode ran (the Rust test judges the report), 2 on connection failure.
"""

import argparse
import asyncio
import json
import socket
import struct
import sys
import time

import websockets
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

SUBPROTOCOL = "foxglove.websocket.v1"


async def connect(url, timeout, rcvbuf=None):
    """Connects, retrying while the server is not up yet; `rcvbuf` [bytes] shrinks the
    socket's receive buffer (a client that stalls then stalls after less data)."""
    deadline = time.monotonic() + timeout
    last = None
    host, port = url.split("//", 1)[1].rsplit(":", 1)
    while time.monotonic() < deadline:
        try:
            sock = None
            if rcvbuf:
                sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
                sock.connect((host, int(port)))
            return await websockets.connect(
                url, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=5, sock=sock
            )
        except (OSError, websockets.exceptions.WebSocketException) as e:
            last = e
            await asyncio.sleep(0.1)
    print(f"cannot connect to {url} within {timeout} s: {last}", file=sys.stderr)
    sys.exit(2)


async def handshake(ws):
    """serverInfo, then the advertise ops (batches sent right after it): collected
    until 0.3 s after the first, or 10 s without one. Binary messages before a
    subscription are time messages, passed over."""
    info = json.loads(await ws.recv())
    channels = {}
    deadline = time.monotonic() + 10.0
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        try:
            raw = await asyncio.wait_for(ws.recv(), timeout=left)
        except asyncio.TimeoutError:
            break
        if isinstance(raw, str):
            msg = json.loads(raw)
            if msg.get("op") == "advertise":
                if not channels:
                    deadline = time.monotonic() + 0.3
                for c in msg["channels"]:
                    channels[c["id"]] = c
    return info, channels


def channel_report(channels):
    return {
        c["topic"]: {
            "id": c["id"],
            "encoding": c["encoding"],
            "schemaName": c["schemaName"],
            "schemaEncoding": c.get("schemaEncoding"),
            "schema_len": len(c.get("schema") or ""),
        }
        for c in channels.values()
    }


async def subscribe(ws, channels, topics):
    subs = {}
    wanted = []
    for sub_id, c in enumerate(sorted(channels.values(), key=lambda c: c["id"]), start=1):
        if topics is None or c["topic"] in topics:
            subs[sub_id] = c
            wanted.append({"id": sub_id, "channelId": c["id"]})
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": wanted}))
    return subs


def stamp_of(decoded):
    h = getattr(decoded, "header", None)
    if h is not None:
        return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec
    c = getattr(decoded, "clock", None)
    if c is not None:
        return c.sec * 1_000_000_000 + c.nanosec
    return None


async def listen(args):
    ws = await connect(args.url, args.connect_timeout)
    info, channels = await handshake(ws)
    topics = args.topics.split(",") if args.topics else None
    subs = await subscribe(ws, channels, topics)
    factory = DecoderFactory()
    decoders = {}
    for sub_id, c in subs.items():
        if c["encoding"] == "json":
            decoders[sub_id] = lambda payload: json.loads(payload)
            continue
        schema = Schema(
            id=c["id"], name=c["schemaName"], encoding=c["schemaEncoding"],
            data=c["schema"].encode(),
        )
        decoders[sub_id] = factory.decoder_for(c["encoding"], schema)
    got = {c["topic"]: [] for c in subs.values()}
    times = []
    statuses = []
    first_topic = topics[0] if topics else None
    t_end = None
    closed = None
    while True:
        timeout = None if t_end is None else max(0.0, t_end - time.monotonic())
        if t_end is not None and timeout == 0.0:
            break
        try:
            raw = await asyncio.wait_for(ws.recv(), timeout=timeout or args.idle_timeout)
        except asyncio.TimeoutError:
            break
        except websockets.exceptions.ConnectionClosed as e:
            closed = str(e)
            break
        if isinstance(raw, str):
            msg = json.loads(raw)
            if msg.get("op") == "status":
                statuses.append(msg)
            continue
        op = raw[0]
        if op == 1:
            sub_id, log_time = struct.unpack_from("<IQ", raw, 1)
            payload = raw[13:]
            c = subs[sub_id]
            entry = {"log_time": log_time, "len": len(payload), "recv": time.monotonic()}
            if args.decode_max and len(got[c["topic"]]) >= args.decode_max:
                # A slow client lags: past the limit only the stamp, which every
                # stamped heapflow message has first (after the 4-byte CDR header).
                sec, nsec = struct.unpack_from("<iI", payload, 4)
                entry["stamp"] = sec * 1_000_000_000 + nsec
                got[c["topic"]].append(entry)
                continue
            d = decoders[sub_id](payload)
            if c["encoding"] == "json":
                entry["stamp"] = d.get("stamp_ns")
                entry["json"] = d
                got[c["topic"]].append(entry)
                continue
            entry["stamp"] = stamp_of(d)
            if c["topic"] == "/profile":
                entry["pixels"] = len(d.heights)
                entry["returns"] = sum(1 for h in d.heights if h == h)
                entry["x_min"] = d.x_min
                entry["first_h"] = next((h for h in d.heights if h == h), None)
                entry["frame_id"] = d.header.frame_id
                entry["x_increment"] = d.x_increment
            if c["topic"] == "/vibration":
                entry["frequency"] = d.frequency
            if args.hex:
                entry["hex"] = payload.hex()
            got[c["topic"]].append(entry)
            first = first_topic is None or c["topic"] == first_topic
            if t_end is None and args.seconds and first:
                t_end = time.monotonic() + args.seconds
            if args.count and first and len(got[c["topic"]]) >= args.count:
                break
        elif op == 2:
            times.append(struct.unpack_from("<Q", raw, 1)[0])
    report = {
        "serverInfo": info,
        "channels": channel_report(channels),
        "messages": got,
        "time_messages": len(times),
        "last_time": times[-1] if times else None,
        "statuses": statuses,
        "closed": closed,
    }
    with open(args.out, "w") as f:
        json.dump(report, f)
    await ws.close()


async def stall(args):
    ws = await connect(args.url, args.connect_timeout, rcvbuf=4096)
    _, channels = await handshake(ws)
    await subscribe(ws, channels, None)
    # Never read again: the server's queue for this client fills and drops.
    await asyncio.sleep(args.seconds)
    print("stalled", flush=True)


async def garbage(args):
    ws = await connect(args.url, args.connect_timeout)
    await handshake(ws)
    await ws.send("this is not JSON {")
    closed = False
    statuses = []
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            raw = await asyncio.wait_for(ws.recv(), timeout=1.0)
        except asyncio.TimeoutError:
            continue
        except websockets.exceptions.ConnectionClosed:
            closed = True
            break
        if isinstance(raw, str):
            msg = json.loads(raw)
            if msg.get("op") == "status":
                statuses.append(msg.get("message"))
    with open(args.out, "w") as f:
        json.dump({"closed": closed, "statuses": statuses}, f)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mode", choices=["listen", "stall", "garbage"])
    p.add_argument("--url", default="ws://127.0.0.1:8765")
    p.add_argument("--topics", help="comma-separated; default all (listen)")
    p.add_argument("--seconds", type=float, default=0.0,
                   help="listen: stop this long after the first message of the first topic")
    p.add_argument("--count", type=int, default=0,
                   help="listen: stop once the first topic has this many messages")
    p.add_argument("--idle-timeout", type=float, default=30.0)
    p.add_argument("--connect-timeout", type=float, default=120.0)
    p.add_argument("--hex", action="store_true", help="report each payload's bytes")
    p.add_argument("--decode-max", type=int, default=0,
                   help="listen: decode at most this many messages a topic (0: all)")
    p.add_argument("--out", default="/dev/stdout")
    args = p.parse_args()
    asyncio.run({"listen": listen, "stall": stall, "garbage": garbage}[args.mode](args))


if __name__ == "__main__":
    main()
