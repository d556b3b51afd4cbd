# The default graph perceiving and acting through a live ROS 2 robot over Zenoh, rmw_zenoh's way
# (operators/ros2/src/rmw_zenoh.rs: key expressions `<domain>/<topic>/<DDS type>/<type hash>`,
# CDR payloads; rmw_zenoh_cpp 0.2 on ROS 2 Jazzy, Humble's with `type_hashes: not_supported`).
# Node `robot` (operator `ros2-bridge`) takes the robot's RGB-D, camera info, tf and map (TIAGo's
# topic names) in place of the simulator's camera, and sends the method's decisions out:
#   base goals     geometry_msgs/PoseStamped        /goal_pose (Nav2)
#   arm motions    trajectory_msgs/JointTrajectory  /arm_left_controller/joint_trajectory,
#                                                   /torso_controller/joint_trajectory,
#                                                   /gripper_left_controller/joint_trajectory
#   trial outcomes std_msgs/String (JSON)           /dataflow/trial_outcome
# A base goal is answered once Nav2 lists it SUCCEEDED on /navigate_to_pose/_action/status
# (`navigation_status_topic: ""` for a robot without Nav2), an arm motion once /joint_states
# shows the arm at its last waypoint; /tf_static and /map, transient-local
# on a robot, are asked of its publication caches.
#
#   target/release/dataflow run graphs/ros2-robot.yml --set "robot.connect=[tcp/ROBOT:7447]"
#
# As in ours-ros2-bag.yml, the simulator stays as the judge and gives what a robot does not
# publish (the task, the segmentation, the objects' ground truth, the judged outcome of each
# command): a robot run in earnest needs those from your own nodes (a segmentation service,
# a real VLM) and is not built yet. The whole-system test drives this graph with a Python
# robot (tests/python/fake_ros2_robot.py) that publishes a recording's frames on Zenoh.
extends: ours-ros2-bag.yml
nodes:
  - id: robot
    operator: ros2-bridge
    config:
      connect: [tcp/127.0.0.1:7447]
      # The simulated camera's range (the bridge's camera_info), not the Xtion's data sheet.
      depth_min_m: 0.1
      depth_max_m: 8.0
    inputs:
      command: executor/sim_command
      report: executor/report
