nodes:
  - id: a
    operator: test-source
    colour: red
