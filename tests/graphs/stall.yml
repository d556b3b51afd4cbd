# Stalls by design (the stall detector's test): `source` sends two counters, then stays
# without sending or finishing, and `silent` sends nothing at all; the relay and the sinks wait
# on them for ever. `dataflow run --stall-timeout 2` stops the graph and names who waits.
nodes:
  - id: source
    operator: test-source
    config: {count: 2, hold: true}
  - id: silent
    operator: test-source
    config: {count: 0, hold: true}
  - id: relay
    operator: test-relay
    inputs:
      in: source/value
  - id: sink
    operator: test-sink
    inputs:
      in: relay/out
  - id: lonely
    operator: test-sink
    inputs:
      in: silent/value
