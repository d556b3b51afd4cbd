# The producer publishes five 1280x720 frames and finishes while its consumer is still asleep:
# the frames must still arrive (a finished node's shared memory lives until the graph ends).
nodes:
  - id: camera
    operator: test-frame-source
    config: {count: 5, width: 1280, height: 720}
  - id: checker
    operator: test-frame-sink
    config: {start_delay_ms: 1500}
    inputs:
      rgb: camera/rgb
      depth: camera/depth
      digest: camera/digest
