"""An external test node: `source N` publishes N Counter messages; `sink N` checks that N
arrive in order with one hop (through a built-in relay) and exits non-zero otherwise."""

import json
import sys

from dataflow_node import Node

COUNTER = 900


def main() -> int:
    role, n = sys.argv[1], int(sys.argv[2])
    with Node.from_env() as node:
        if not node.ready():
            return 0
        if role == "source":
            for i in range(n):
                node.send("value", kind=COUNTER, body=json.dumps({"value": i, "hops": 0}).encode())
            return 0
        expected = 0
        for frame in node.events():
            if frame.end_of_stream:
                continue
            msg = json.loads(frame.body)
            if frame.kind != COUNTER or msg["value"] != expected or msg["hops"] != 1:
                print(f"unexpected message {msg} (kind {frame.kind}), expected value {expected} with 1 hop", file=sys.stderr)
                return 1
            expected += 1
        if expected != n:
            print(f"input ended after {expected} messages, expected {n}", file=sys.stderr)
            return 1
        print(f"received {n} messages in order")
        return 0


if __name__ == "__main__":
    sys.exit(main())
