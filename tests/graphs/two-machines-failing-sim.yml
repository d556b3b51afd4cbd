# The machines test of a remote node that fails: graphs/two-machines.yml with a `sim` that
# exits at once with an error on the robot machine (a program that cannot start), so the
# coordinator must name the node and its machine, with its stderr.
extends: ../../graphs/two-machines.yml
nodes:
  - id: sim
    path: .venv/bin/python
    args: [-c, "import sys; print('sim: cannot open the camera (the test failure)', file=sys.stderr); sys.exit(3)"]
    inputs:
      command: executor/sim_command
    outputs: [rgb: Image, depth: DepthImage, segmentation: Segmentation, camera_info: CameraInfo,
              base_pose: Pose2, occupancy: OccupancyGrid, task: Task, ground_truth: GroundTruth,
              outcome: Outcome]
    deploy: {machine: robot}
