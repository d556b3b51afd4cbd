"""The node loop against a stand-in for python/dataflow_node (same API, no Zenoh)."""

from __future__ import annotations

import json
import sys
import types
from dataclasses import dataclass
from typing import Any, Iterator

import pytest

from sim_bridge import node, wire


@dataclass
class FakeFrame:
    input: str
    kind: int
    body: bytes
    seq: int = 0
    publish_time_ns: int = 0
    end_of_stream: bool = False


class FakeNode:
    sent: list[tuple[str, int, bytes]] = []
    frames: list[FakeFrame] = []
    config: dict[str, Any] = {}

    @classmethod
    def from_env(cls) -> "FakeNode":
        return cls()

    def __enter__(self) -> "FakeNode":
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def ready(self) -> bool:
        return True

    def events(self) -> Iterator[FakeFrame]:
        yield from self.frames

    def send(self, output: str, kind: int, body: bytes) -> None:
        if output == "ground_truth":  # as if the graph did not declare it
            raise RuntimeError(f"node `sim` has no output `{output}`; outputs: [...]")
        self.sent.append((output, kind, body))


def test_node_loop_answers_commands_and_stops(monkeypatch: pytest.MonkeyPatch) -> None:
    module = types.ModuleType("dataflow_node")
    module.Node = FakeNode  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "dataflow_node", module)
    FakeNode.sent = []
    FakeNode.config = {"width": 64, "height": 36, "occupancy": False, "episodes": [{"task": "throw_can", "trial": 2}]}
    FakeNode.frames = [
        FakeFrame("command", wire.KIND_SIM_COMMAND, b"garbage"),
        FakeFrame("command", 999, b"{}"),
        FakeFrame("command", wire.KIND_SIM_COMMAND, wire.encode_json({"type": "observe", "request_id": 7})),
        FakeFrame("command", wire.KIND_SIM_COMMAND, wire.encode_json({"type": "shutdown", "request_id": 8})),
        FakeFrame("command", wire.KIND_SIM_COMMAND, wire.encode_json({"type": "observe", "request_id": 9})),
    ]
    assert node.run() == 0
    outcomes = [json.loads(b) for o, k, b in FakeNode.sent if o == "outcome"]
    assert [o["request_id"] for o in outcomes] == [0, 0, 0, 7, 8], "episode reset, 2 bad frames, observe, shutdown; nothing after"
    assert outcomes[0]["ok"] and outcomes[1]["failure"]["kind"] == "bad_command" and "kind 999" in outcomes[2]["failure"]["detail"]
    kinds = {o: k for o, k, _ in FakeNode.sent}
    assert kinds == {"task": 100, "camera_info": 8, "rgb": 1, "depth": 2, "segmentation": 4,
                     "base_pose": 9, "outcome": 103}


def test_bad_episode_config_is_an_error() -> None:
    with pytest.raises(ValueError, match="episodes"):
        node.episodes_of({"episodes": [{"task": "throw_can"}]})
