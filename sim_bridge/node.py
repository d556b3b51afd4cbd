"""``python -m sim_bridge node``: the bridge as a node of a dataflow graph.

A thin loop over :class:`sim_bridge.bridge.Bridge`: each frame on the ``command`` input is
handed to ``Bridge.handle`` and its messages are sent on the outputs of the same name. Config
(the node's ``config:`` in YAML): ``seed``, ``width``, ``height``, ``fov_y_deg``,
``scenes_dir``, ``occupancy``, and ``episodes: [{task, trial}]`` to reset by itself at start
(for demos; the graph's executor normally sends ``reset``)."""

from __future__ import annotations

import sys
from typing import Any

from . import wire
from .bridge import Bridge, BridgeConfig


def episodes_of(config: dict[str, Any]) -> list[bytes]:
    out = []
    for i, ep in enumerate(config.get("episodes", []) or []):
        if not isinstance(ep, dict) or set(ep) != {"task", "trial"}:
            raise ValueError(f"sim bridge config: episodes[{i}] must be {{task, trial}}, got {ep!r}")
        out.append(wire.encode_json({"type": "reset", "request_id": 0, "task": ep["task"], "trial": ep["trial"]}))
    return out


def run() -> int:
    from dataflow_node import Node  # type: ignore[import-not-found]  # python/dataflow_node (the lead's)

    with Node.from_env() as node:
        config = node.config or {}
        bridge = Bridge(BridgeConfig.from_dict(config))
        startup = episodes_of(config)
        node.ready()
        try:
            for body in startup:
                for output, kind, payload in bridge.handle(body):
                    node.send(output, kind=kind, body=payload)
            for frame in node.events():
                if frame.input != "command" or frame.end_of_stream:
                    continue
                if frame.kind != wire.KIND_SIM_COMMAND:
                    reply = wire.outcome(0, "unknown", False, failure=(
                        "bad_command", f"input command carries kind {frame.kind}, expected SimCommand ({wire.KIND_SIM_COMMAND})"))
                    node.send("outcome", kind=wire.KIND_OUTCOME, body=wire.encode_json(reply))
                    continue
                for output, kind, payload in bridge.handle(frame.body):
                    node.send(output, kind=kind, body=payload)
                if bridge.stopped:
                    break
        finally:
            bridge.close()
    return 0


if __name__ == "__main__":
    sys.exit(run())
