# `broken` fails after 20 messages: the graph must stop, name it, and keep what was recorded.
nodes:
  - id: source
    operator: test-source
    config: {count: 1000, interval_ms: 2}
  - id: broken
    operator: test-fail
    config: {after: 20}
    inputs:
      in: source/value
  - id: sink
    operator: test-sink
    inputs:
      in: broken/out
