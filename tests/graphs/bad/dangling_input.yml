nodes:
  - id: a
    operator: test-source
  - id: b
    operator: test-sink
    inputs:
      in: a/nothing
