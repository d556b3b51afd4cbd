"""The real node (`python -m sim_bridge node`) over Zenoh with python/dataflow_node: the test
plays the supervisor (environment, ready/start on stdio) and the graph (a Zenoh peer that the
node's client session connects to), sends SimCommand frames and decodes the replies."""

from __future__ import annotations

import json
import os
import queue
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "python"))
zenoh = pytest.importorskip("zenoh")
dataflow_wire = pytest.importorskip("dataflow_node.wire")

from sim_bridge import wire  # noqa: E402

OUTPUTS = ["rgb", "depth", "segmentation", "camera_info", "base_pose", "task", "ground_truth", "outcome"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_node_over_zenoh() -> None:
    port = free_port()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    got: "queue.Queue[tuple[str, bytes]]" = queue.Queue()
    subs = [session.declare_subscriber(f"test/sim/{o}", (lambda o: lambda s: got.put((o, bytes(s.payload.to_bytes()))))(o))
            for o in OUTPUTS]
    pub = session.declare_publisher("test/executor/command")
    env = dict(os.environ, PYTHONPATH=f"{ROOT / 'python'}:{ROOT}", DATAFLOW_NODE_ID="sim",
               DATAFLOW_ZENOH_CONNECT=json.dumps([f"tcp/127.0.0.1:{port}"]),
               DATAFLOW_INPUTS=json.dumps({"command": "test/executor/command"}),
               DATAFLOW_OUTPUTS=json.dumps({o: f"test/sim/{o}" for o in OUTPUTS}),
               DATAFLOW_OUTPUT_KINDS=json.dumps({}),
               DATAFLOW_CONFIG=json.dumps({"width": 64, "height": 36, "occupancy": False}), DATAFLOW_SEED="1")
    proc = subprocess.Popen([sys.executable, "-m", "sim_bridge", "node"], cwd=ROOT, env=env, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdin is not None
        line = proc.stdout.readline()
        assert line.strip() == "@@dataflow ready", (line, proc.stderr.read() if proc.poll() is not None else "")  # type: ignore[union-attr]
        proc.stdin.write("start\n")
        proc.stdin.flush()
        commands = [{"type": "reset", "request_id": 1, "task": "throw_can", "trial": 0},
                    {"type": "move_base", "request_id": 2, "pose": {"x": 0.0, "y": 0.0, "yaw": float("nan")}},
                    {"type": "shutdown", "request_id": 3}]
        bodies = [wire.encode_json(c) if i != 1 else b'{"type":"move_base","request_id":2,"pose":{"x":0,"y":0,"yaw":NaN}}'
                  for i, c in enumerate(commands)]
        outcomes, seen = [], set()

        def await_outcome(timeout: float, want: int) -> dict | None:
            deadline = time.time() + timeout
            while time.time() < deadline:
                try:
                    name, data = got.get(timeout=max(0.01, deadline - time.time()))
                except queue.Empty:
                    return None
                frame = dataflow_wire.decode_frame(data)
                if frame.end_of_stream:
                    continue
                seen.add(name)
                if name == "rgb":
                    rgb, _ = wire.decode_image(frame.body)
                    assert rgb.shape == (36, 64, 3)
                if name == "outcome":
                    reply = json.loads(frame.body)
                    if reply["request_id"] == want:
                        return reply
                    assert reply["request_id"] == 1, reply  # only a repeated reset may interleave
            return None

        # The subscription may take a moment to reach the test's peer: resend the first
        # command until it is answered (a repeated reset is harmless).
        for attempt in range(10):
            pub.put(dataflow_wire.encode_frame(wire.KIND_SIM_COMMAND, bodies[0], seq=attempt))
            first = await_outcome(3.0, 1)
            if first is not None:
                break
        assert first is not None, "the node never answered the reset"
        outcomes.append(first)
        for seq, body in enumerate(bodies[1:], start=10):
            pub.put(dataflow_wire.encode_frame(wire.KIND_SIM_COMMAND, body, seq=seq))
            reply = await_outcome(30.0, commands[seq - 9]["request_id"])
            assert reply is not None, f"no outcome for command {seq}"
            outcomes.append(reply)
        assert [o["request_id"] for o in outcomes] == [1, 2, 3]
        assert outcomes[0]["ok"] and outcomes[1]["failure"]["kind"] == "bad_command" and outcomes[2]["ok"]
        assert seen == set(OUTPUTS)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        for s in subs:
            s.undeclare()
        session.close()
