# Three processes in a line plus a ping-pong cycle: source -> relay -> sink, and
# source -> pinger <-> ponger (the cycle), pinger -> sink2.
nodes:
  - id: source
    operator: test-source
    config: {count: 200}
  - id: relay
    operator: test-relay
    inputs:
      in: source/value
  - id: sink
    operator: test-sink
    config: {expect: 200, hops: 1}
    inputs:
      in: relay/out
  - id: pinger
    operator: test-pinger
    inputs:
      tick: source/value
      pong: ponger/pong
  - id: ponger
    operator: test-ponger
    inputs:
      ping: pinger/ping
  - id: sink2
    operator: test-sink
    config: {expect: 200, hops: 2}
    inputs:
      in: pinger/done
