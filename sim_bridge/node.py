"""``python -m sim_bridge node``: the bridge as a node of a dataflow graph.

A thin loop over :class:`sim_bridge.bridge.Bridge`: each frame on the ``command`` input is
handed to ``Bridge.handle`` and its messages are sent on the outputs of the same name. Config
(the node's ``config:`` in YAML): ``seed``, ``width``, ``height``, ``fov_y_deg``,
``scenes_dir``, ``occupancy``, and ``episodes: [{task, trial}]`` to reset by itself at start
(for demos; the graph's executor normally sends ``reset``).

Outputs the graph does not declare (e.g. ``ground_truth`` in a graph with a real VLM) are not
sent; each is named once on stderr. stdout carries the control protocol of
``python/dataflow_node`` only: pybullet's C-level prints are redirected to stderr.
"""

from __future__ import annotations

import os
import sys
from typing import Any

from . import wire


def episodes_of(config: dict[str, Any]) -> list[bytes]:
    out = []
    for i, ep in enumerate(config.get("episodes", []) or []):
        if not isinstance(ep, dict) or set(ep) != {"task", "trial"}:
            raise ValueError(f"sim bridge config: episodes[{i}] must be {{task, trial}}, got {ep!r}")
        out.append(wire.encode_json({"type": "reset", "request_id": 0, "task": ep["task"], "trial": ep["trial"]}))
    return out


def _protect_stdout() -> None:
    """Points fd 1 (C printf) at stderr and keeps Python's sys.stdout on the real stdout."""
    try:
        sys.stdout.flush()
        real = os.dup(1)
        os.dup2(2, 1)
        sys.stdout = os.fdopen(real, "w", buffering=1)
    except (OSError, ValueError, AttributeError):  # no real fds (e.g. under a test runner)
        pass


def run() -> int:
    if os.environ.get("DATAFLOW_NODE_ID"):
        _protect_stdout()
    from dataflow_node import Node  # type: ignore[import-not-found]  # python/dataflow_node (the lead's)

    from .bridge import Bridge, BridgeConfig

    with Node.from_env() as node:
        config = node.config or {}
        startup = episodes_of(config)
        bridge = Bridge(BridgeConfig.from_dict(config))
        missing: set[str] = set()

        def send(messages: list[tuple[str, int, bytes]]) -> None:
            for output, kind, payload in messages:
                if output in missing:
                    continue
                try:
                    node.send(output, kind=kind, body=payload)
                except Exception as e:  # dataflow_node.NodeError: output not in the graph
                    if "has no output" not in str(e):
                        raise
                    missing.add(output)
                    print(f"[sim_bridge] output `{output}` is not declared in the graph; not sent", file=sys.stderr)

        try:
            if node.ready() is False:
                return 0
            for body in startup:
                send(bridge.handle(body))
            for frame in node.events():
                if frame is None or frame.input != "command" or frame.end_of_stream:
                    continue
                if frame.kind != wire.KIND_SIM_COMMAND:
                    reply = wire.outcome(0, "unknown", False, failure=(
                        "bad_command", f"input command carries kind {frame.kind}, expected SimCommand ({wire.KIND_SIM_COMMAND})"))
                    send([("outcome", wire.KIND_OUTCOME, wire.encode_json(reply))])
                    continue
                send(bridge.handle(frame.body))
                if bridge.stopped:
                    break
        finally:
            bridge.close()
    return 0


if __name__ == "__main__":
    sys.exit(run())
