# The pybullet bridge as a node of a graph: it resets to one trial by itself, publishes every
# sensor and sim message, and a Rust node decodes each with the Rust message types.
nodes:
  - id: sim
    path: ../../.venv/bin/python
    args: [-m, sim_bridge, node]
    env: {PYTHONPATH: "../../python:../.."}
    config: {episodes: [{task: throw_can, trial: 0}], width: 320, height: 180}
    config_schema: ../../sim_bridge/config.schema.json
    outputs: [rgb: Image, depth: DepthImage, segmentation: Segmentation, camera_info: CameraInfo,
              base_pose: Pose2, occupancy: OccupancyGrid, task: Task, ground_truth: GroundTruth,
              outcome: Outcome]
  - id: decode
    operator: test-decode
    inputs:
      rgb: sim/rgb
      depth: sim/depth
      segmentation: sim/segmentation
      camera_info: sim/camera_info
      base_pose: sim/base_pose
      occupancy: sim/occupancy
      task: sim/task
      ground_truth: sim/ground_truth
      outcome: sim/outcome
