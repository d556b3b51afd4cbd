# 1280x720 RGB + f32 depth frames from one process to another over iceoryx2.
nodes:
  - id: camera
    operator: test-frame-source
    config: {count: 5, width: 1280, height: 720}
  - id: checker
    operator: test-frame-sink
    inputs:
      rgb: camera/rgb
      depth: camera/depth
      digest: camera/digest
