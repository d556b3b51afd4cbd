# A node's inputs reach it in the order they were published, not in the order they are
# declared: `test-merge-sink` declares `odd` before `even`, starts late (both queues full), and
# fails unless it gets 0, 1, 2, ... (testkit/src/ordering.rs).
nodes:
  - id: producer
    operator: test-alternator
    config: {count: 200}
  - id: consumer
    operator: test-merge-sink
    config: {expect: 200, start_delay_ms: 300}
    inputs:
      odd: producer/odd
      even: producer/even
