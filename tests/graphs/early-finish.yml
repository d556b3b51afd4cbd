# A consumer that finishes early (after 5 of 500 messages, with a 2-message queue) must not
# hold up its producer, whose other consumer wants all 500.
nodes:
  - id: source
    operator: test-source
    config: {count: 500}
  - id: quitter
    operator: test-sink
    config: {finish_after: 5}
    inputs:
      in: {source: source/value, queue_size: 2}
  - id: sink
    operator: test-sink
    config: {expect: 500}
    inputs:
      in: source/value
