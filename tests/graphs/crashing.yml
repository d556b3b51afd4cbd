# `broken` aborts (a crash, not an error) after 20 messages.
nodes:
  - id: source
    operator: test-source
    config: {count: 1000, interval_ms: 2}
  - id: broken
    operator: test-fail
    config: {after: 20, how: abort}
    inputs:
      in: source/value
