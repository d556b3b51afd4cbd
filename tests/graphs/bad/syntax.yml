nodes:
  - id: a
    operator: test-source
    config: {count: [1, 2
