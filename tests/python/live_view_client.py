"""A Foxglove WebSocket client of `dataflow run --view`, as a viewer is one.

    live_view_client.py ws://127.0.0.1:PORT [--timeout S]

Connects offering the protocol's subprotocol `foxglove.sdk.v1` (the Foxglove SDK's name for
what was `foxglove.websocket.v1`; the SDK refuses the old name with HTTP 400), subscribes to every channel
as soon as it is advertised, decodes each message (JSON channels: its JSON body), and prints a
JSON summary on stdout when the server closes the connection (the run ended):

    {"server": {...serverInfo...}, "channels": {topic: {"schema": ..., "encoding": ...}},
     "received": {topic: count}, "first": {topic: decoded JSON of its first message},
     "times": count of time messages, "errors": [...]}

The WebSocket framing is the `websockets` package's (pinned in sim_bridge/requirements.txt);
the Foxglove protocol's messages are decoded here from its published specification
(github.com/foxglove/ws-protocol, docs/spec.md; v1 advertisements carry their schemas inline): text frames are JSON operations, binary
frames start with an opcode byte (1: message data, u32 subscription id, u64 timestamp, payload;
2: time, u64).
"""

import argparse
import json
import struct
import sys

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("url")
    ap.add_argument("--timeout", type=float, default=120.0, help="seconds to wait for any frame")
    args = ap.parse_args()

    summary = {"server": None, "channels": {}, "received": {}, "first": {}, "times": 0, "errors": []}
    by_subscription = {}
    next_subscription = 1
    with connect(args.url, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=30) as ws:
        if ws.subprotocol != SUBPROTOCOL:
            summary["errors"].append(f"server chose subprotocol {ws.subprotocol!r}")
        while True:
            try:
                frame = ws.recv(timeout=args.timeout)
            except ConnectionClosed:
                break
            except TimeoutError:
                summary["errors"].append(f"nothing for {args.timeout} s")
                break
            if isinstance(frame, str):
                op = json.loads(frame)
                kind = op.get("op")
                if kind == "serverInfo":
                    summary["server"] = op
                elif kind == "advertise":
                    subscriptions = []
                    for ch in op["channels"]:
                        summary["channels"][ch["topic"]] = {
                            "schema": ch.get("schemaName"),
                            "encoding": ch.get("encoding"),
                            "schema_encoding": ch.get("schemaEncoding"),
                            "schema_bytes": len(ch.get("schema", "")),
                        }
                        by_subscription[next_subscription] = ch
                        subscriptions.append({"id": next_subscription, "channelId": ch["id"]})
                        next_subscription += 1
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
                elif kind == "status" and op.get("level", 0) >= 2:
                    summary["errors"].append(f"server status: {op.get('message')}")
                continue
            opcode = frame[0]
            if opcode == 1:
                subscription, _stamp = struct.unpack_from("<IQ", frame, 1)
                payload = frame[13:]
                ch = by_subscription.get(subscription)
                if ch is None:
                    summary["errors"].append(f"data for unknown subscription {subscription}")
                    continue
                topic = ch["topic"]
                summary["received"][topic] = summary["received"].get(topic, 0) + 1
                if topic not in summary["first"]:
                    try:
                        message = json.loads(payload)
                    except ValueError as e:
                        summary["errors"].append(f"{topic}: undecodable JSON: {e}")
                        continue
                    # Large fields (image data) only by their size: the summary stays small.
                    summary["first"][topic] = {
                        k: (f"<{len(v)} chars>" if isinstance(v, str) and len(v) > 200 else v)
                        for k, v in message.items()
                    } if isinstance(message, dict) else message
            elif opcode == 2:
                summary["times"] += 1
            else:
                summary["errors"].append(f"unknown binary opcode {opcode}")
    json.dump(summary, sys.stdout)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
