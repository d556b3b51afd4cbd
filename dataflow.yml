# The default graph.
#
# DEMO GRAPH: the affordance-guided base-placement pipeline (sim bridge -> segmentation ->
# back-projection -> local map -> arrow renderer -> keypoint clusterer -> VLM ranker <-> sampler
# -> IK validator -> sim bridge) replaces this once its operators land (issue 8). Until then it
# exercises the runtime: camera-sized frames over shared memory and a two-node cycle.
nodes:
  - id: camera
    operator: test-frame-source
    config: {count: 10, width: 1280, height: 720}
  - id: checker
    operator: test-frame-sink
    inputs:
      rgb: camera/rgb
      depth: camera/depth
      digest: camera/digest
  - id: ticks
    operator: test-source
    config: {count: 100}
  - id: pinger
    operator: test-pinger
    inputs:
      tick: ticks/value
      pong: ponger/pong
  - id: ponger
    operator: test-ponger
    inputs:
      ping: pinger/ping
