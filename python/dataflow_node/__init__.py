"""Node-side library for external programs in a dataflow graph (Python).

The supervisor (`dataflow run`) starts an external node with these environment variables:

* ``DATAFLOW_NODE_ID``: the node's id.
* ``DATAFLOW_ZENOH_CONNECT``: JSON list of Zenoh endpoints of the supervisor's router
  (loopback, e.g. ``["tcp/127.0.0.1:41234"]``).
* ``DATAFLOW_INPUTS``: JSON object, input name -> Zenoh key of the producer's output.
* ``DATAFLOW_OUTPUTS``: JSON object, output name -> Zenoh key to publish on.
* ``DATAFLOW_OUTPUT_KINDS``: JSON object, output name -> message kind id (or null).
* ``DATAFLOW_CONFIG``: JSON of the node's ``config:`` (``null`` if none).
* ``DATAFLOW_SEED``: the run's seed.
* ``DATAFLOW_ZENOH_AUTH`` (only when the run uses authentication, ``--auth``): the path of a
  file of ``user:password`` lines; the node presents the first line's credentials.

Control protocol: once its subscribers and publishers exist, the node prints the line
``@@dataflow ready`` on stdout; the supervisor answers ``start`` on the node's stdin when every
node is ready, and ``stop`` (or closes stdin) to stop it (other lines, such as the built-in
nodes' ``connect``, are ignored). On leaving, the node publishes an
end-of-stream frame on every output. Frames are the 24-byte header of ``wire.py`` + a body.

    from dataflow_node import Node
    with Node.from_env() as node:
        node.ready()
        for frame in node.events():
            node.send("out", kind=frame.kind, body=frame.body)
"""

from __future__ import annotations

import json
import os
import queue
import sys
import threading
from dataclasses import dataclass
from typing import Any, Iterator, Optional

from .wire import FLAG_END_OF_STREAM, Frame, decode_frame, encode_frame, now_ns

__all__ = ["Node", "Frame", "NodeError", "encode_frame", "decode_frame"]

READY_LINE = "@@dataflow ready"


class NodeError(RuntimeError):
    """A node cannot run: missing environment, bad configuration, transport failure."""


def _env_json(name: str, default: Any) -> Any:
    raw = os.environ.get(name)
    if raw is None:
        return default
    try:
        return json.loads(raw)
    except json.JSONDecodeError as e:
        raise NodeError(f"environment variable {name} is not valid JSON: {e}") from e


def _credentials(path: str) -> tuple[str, str]:
    """The first ``user:password`` line of a credentials file (the error never shows it)."""
    try:
        with open(path, encoding="utf-8") as f:
            first = f.readline().rstrip("\n")
    except OSError as e:
        raise NodeError(f"DATAFLOW_ZENOH_AUTH: cannot read the credentials file {path}: {e}") from e
    user, sep, password = first.partition(":")
    if not sep or not user or not password:
        raise NodeError(f"{path}:1: expected `user:password`")
    return user, password


@dataclass
class _Output:
    key: str
    kind: Optional[int]
    publisher: Any
    seq: int = 0


class Node:
    """One external node: a Zenoh client session with the node's inputs and outputs."""

    def __init__(self, node_id: str, connect: list[str], inputs: dict[str, str], outputs: dict[str, str],
                 output_kinds: dict[str, Optional[int]], config: Any, seed: int) -> None:
        import zenoh  # imported here so that wire.py is usable without zenoh

        self.id = node_id
        self.config = config if config is not None else {}
        self.seed = seed
        self._queue: "queue.Queue[Frame]" = queue.Queue()
        self._open_inputs = set(inputs)
        self._control = threading.Event()
        self._stopped = threading.Event()
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps(connect))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
        conf.insert_json5("listen/endpoints", "[]")
        auth = os.environ.get("DATAFLOW_ZENOH_AUTH")
        if auth:
            user, password = _credentials(auth)
            conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
            conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
        self._session = zenoh.open(conf)
        self._subscribers = []
        for name, key in inputs.items():
            self._subscribers.append(self._session.declare_subscriber(key, self._callback(name)))
        self._outputs: dict[str, _Output] = {}
        for name, key in outputs.items():
            pub = self._session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
            self._outputs[name] = _Output(key=key, kind=output_kinds.get(name), publisher=pub)

    @classmethod
    def from_env(cls) -> "Node":
        node_id = os.environ.get("DATAFLOW_NODE_ID")
        if not node_id:
            raise NodeError("DATAFLOW_NODE_ID is not set: run this program as a node of a graph (`dataflow run`)")
        return cls(
            node_id=node_id,
            connect=_env_json("DATAFLOW_ZENOH_CONNECT", []),
            inputs=_env_json("DATAFLOW_INPUTS", {}),
            outputs=_env_json("DATAFLOW_OUTPUTS", {}),
            output_kinds=_env_json("DATAFLOW_OUTPUT_KINDS", {}),
            config=_env_json("DATAFLOW_CONFIG", None),
            seed=int(os.environ.get("DATAFLOW_SEED", "0")),
        )

    def _callback(self, name: str):
        def on_sample(sample: Any) -> None:
            try:
                frame = decode_frame(bytes(sample.payload.to_bytes()), input=name)
            except ValueError as e:
                print(f"[{self.id}] dropped a bad frame on input `{name}`: {e}", file=sys.stderr)
                return
            self._queue.put(frame)
        return on_sample

    def ready(self) -> bool:
        """Reports ready and waits for `start`. Returns False if told to stop instead."""
        print(READY_LINE, flush=True)

        def read_control() -> None:
            for line in sys.stdin:
                cmd = line.strip()
                if cmd == "start":
                    self._control.set()
                elif cmd == "stop":
                    break
            self._stopped.set()
            self._control.set()
            self._queue.put(Frame(input="", kind=0, flags=0, seq=0, publish_time_ns=0, body=b""))

        threading.Thread(target=read_control, daemon=True, name="dataflow-control").start()
        self._control.wait()
        return not self._stopped.is_set()

    @property
    def stopped(self) -> bool:
        return self._stopped.is_set()

    def events(self, timeout: Optional[float] = None) -> Iterator[Frame]:
        """Frames in arrival order until stop or until every input has ended.

        End-of-stream frames are yielded too (``frame.end_of_stream``) so the node can react;
        with ``timeout`` set, ``None`` is yielded when nothing arrived in that many seconds.
        A node without inputs (a source) gets no events: it produces, then leaves."""
        while self._open_inputs and not self._stopped.is_set():
            try:
                frame = self._queue.get(timeout=timeout)
            except queue.Empty:
                yield None  # type: ignore[misc]
                continue
            if self._stopped.is_set():
                return
            if frame.end_of_stream:
                self._open_inputs.discard(frame.input)
            yield frame

    def send(self, output: str, kind: int, body: bytes) -> None:
        out = self._outputs.get(output)
        if out is None:
            raise NodeError(f"node `{self.id}` has no output `{output}`; outputs: {sorted(self._outputs)}")
        if out.kind is not None and out.kind != kind:
            raise NodeError(f"output `{output}` carries kind {out.kind}, not {kind}")
        out.publisher.put(encode_frame(kind, body, seq=out.seq))
        out.seq += 1

    def close(self) -> None:
        for out in self._outputs.values():
            out.publisher.put(encode_frame(out.kind or 0, b"", seq=out.seq, flags=FLAG_END_OF_STREAM))
            out.seq += 1
        # Let the router take the last frames before the session closes.
        import time
        time.sleep(0.05)
        self._session.close()

    def __enter__(self) -> "Node":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
