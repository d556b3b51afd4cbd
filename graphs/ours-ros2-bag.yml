# The default graph (../dataflow.yml) perceiving through a ROS 2 robot's log: what the method
# sees (RGB-D, camera info, the base and camera poses, the map) comes from a rosbag2 (MCAP
# storage, CDR messages, TIAGo's topics: /xtion/rgb/image_raw, /xtion/depth_registered/image_raw,
# /xtion/rgb/camera_info, /tf, /tf_static, /map), read by node `robot` (operator
# `ros2-bag-sensors`), which answers each of the executor's commands with the bag's next
# observation. The simulator stays, as the judge: it runs the same episode, executes each
# command and judges it, and gives what a robot's log has no topic for (the task, the
# segmentation, the ground truth); its own camera frames go unused. The bag here
# (recordings/ros2/, made from the frames of recordings/open_cabinet_t0_320x180.mcap by
# tests/python/recording_to_rosbag2.py with the `rosbags` package) gives that run's trial line:
#
#   target/release/dataflow run graphs/ours-ros2-bag.yml
#
# For a real robot's bag, point `robot.bag` at it and give the method its task, segmentation
# and outcomes from your own nodes.
extends: ../dataflow.yml
nodes:
  - id: robot
    operator: ros2-bag-sensors
    config:
      bag: recordings/ros2/open_cabinet_t0_320x180
      # The simulated camera's range (the bridge's camera_info), not the Xtion's data sheet.
      depth_min_m: 0.1
      depth_max_m: 8.0
    inputs:
      command: executor/sim_command
  - id: executor
    operator: episode-executor
    config:
      episodes:
        - {task: open_cabinet, trial: 0}
      output_dir: out/ros2
    inputs:
      outcome: sim/outcome
      task: sim/task
      ground_truth: sim/ground_truth
      segmentation: sim/segmentation
      rgb: robot/rgb
      depth: robot/depth
      camera_info: robot/camera_info
      base_pose: robot/base_pose
      occupancy: robot/occupancy
      plan: navigation/plan
      direction: vlm/direction
      affordance_point: vlm/affordance_point
      candidate_ranking: vlm/candidate_ranking
      placement: sampler/placement
      validation: ik/result
      direction_rgb: renderer/direction_rgb
      affordance_rgb: renderer/affordance_rgb
      obstacle_map_plus: renderer/obstacle_map_plus
      heatmap: heatmap/heatmap
set:
  # The recorded run's camera (recordings/README.md: 320x180), so the judge's segmentation
  # matches the bag's images.
  - "sim.width=320"
  - "sim.height=180"
