nodes:
  - id: a
    operator: no-such-operator
