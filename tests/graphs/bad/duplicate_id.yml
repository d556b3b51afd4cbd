nodes:
  - id: a
    operator: test-source
  - id: a
    operator: test-source
