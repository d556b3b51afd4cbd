"""Reads a recording with the official `mcap` package and checks it against expectations.

usage: check_mcap.py FILE EXPECT_JSON
EXPECT_JSON: {"/topic": {"count": N, "schema": "Name", "encoding": "json"}, ...}
Prints a JSON summary of what it found; exits 1 on any mismatch."""

import json
import sys

from mcap.reader import make_reader


def main() -> int:
    path, expect = sys.argv[1], json.loads(sys.argv[2])
    counts: dict[str, int] = {}
    schemas: dict[str, str] = {}
    encodings: dict[str, str] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            print("no summary section", file=sys.stderr)
            return 1
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            schemas[channel.topic] = schema.name if schema else ""
            encodings[channel.topic] = channel.message_encoding
            if channel.message_encoding == "json":
                json.loads(message.data)
    print(json.dumps({"counts": counts, "schemas": schemas, "encodings": encodings}, sort_keys=True))
    ok = True
    for topic, want in expect.items():
        got = {"count": counts.get(topic), "schema": schemas.get(topic), "encoding": encodings.get(topic)}
        for k, v in want.items():
            if got[k] != v:
                print(f"{topic}: {k} = {got[k]!r}, expected {v!r}", file=sys.stderr)
                ok = False
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
