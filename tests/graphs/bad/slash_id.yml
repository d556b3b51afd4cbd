nodes:
  - id: a/b
    operator: test-source
