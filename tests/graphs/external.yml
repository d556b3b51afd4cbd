# A Python node publishes into the graph and receives from it over Zenoh.
nodes:
  - id: py-source
    path: ../../.venv/bin/python
    args: [../python/counter_node.py, source, "50"]
    env: {PYTHONPATH: ../../python}
    outputs: [value: Counter]
  - id: relay
    operator: test-relay
    inputs:
      in: py-source/value
  - id: py-sink
    path: ../../.venv/bin/python
    args: [../python/counter_node.py, sink, "50"]
    env: {PYTHONPATH: ../../python}
    inputs:
      in: relay/out
