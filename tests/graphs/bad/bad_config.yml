nodes:
  - id: a
    operator: test-source
    config: {count: many}
