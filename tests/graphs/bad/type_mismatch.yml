nodes:
  - id: cam
    operator: test-frame-source
  - id: b
    operator: test-sink
    inputs:
      in: cam/depth
