# Runs for a long time unless interrupted (SIGINT test).
nodes:
  - id: source
    operator: test-source
    config: {count: 100000, interval_ms: 5}
  - id: sink
    operator: test-sink
    inputs:
      in: source/value
