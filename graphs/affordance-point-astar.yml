# Baseline "Affordance Point + A*" (Table 1 of the paper): the VLM picks the affordance point g
# as in our method (keypoint clusterer -> point query), and a classical planner drives the base
# to the nearest collision-free pose in X_free at r* = 0.7 m from g, facing it. No direction
# query, no ranking. Coarse navigation first, as for our method.
#
#   target/release/dataflow run graphs/affordance-point-astar.yml
#
# affordance-point-rrtstar.yml is this graph with `planning.planner: rrt_star`. The VLM is the
# SIMULATED one (labelled in every line and answer), as in ../dataflow.yml.
nodes:
  - id: sim
    path: ../.venv/bin/python
    args: [-m, sim_bridge, node]
    build: bash ../scripts/setup-python.sh
    env: {PYTHONPATH: ../python:..}
    config: {seed: 2026, width: 1280, height: 720}
    inputs:
      command: executor/sim_command
    outputs: [rgb: Image, depth: DepthImage, segmentation: Segmentation, camera_info: CameraInfo,
              base_pose: Pose2, occupancy: OccupancyGrid, task: Task, ground_truth: GroundTruth,
              outcome: Outcome]

  - id: executor
    operator: episode-executor
    config:
      await_direction: false
      output_dir: ../out/affordance-point-astar
    inputs:
      outcome: sim/outcome
      task: sim/task
      ground_truth: sim/ground_truth
      rgb: sim/rgb
      depth: sim/depth
      segmentation: sim/segmentation
      camera_info: sim/camera_info
      base_pose: sim/base_pose
      occupancy: sim/occupancy
      plan: navigation/plan
      affordance_point: vlm/affordance_point
      placement: placement/placement
      validation: ik/result

  - id: navigation
    operator: coarse-navigation
    config: {target_input: points}
    inputs:
      map: executor/nav_map
      base_pose: executor/nav_pose
      target: executor/nav_target

  - id: segmentation
    operator: segmentation
    config: {backend: sim, step: {advance_on_success: true}}
    inputs:
      rgb: executor/rgb
      segmentation: executor/segmentation
      task: sim/task
      outcome: sim/outcome

  - id: backproject
    operator: backproject
    config: {step: {advance_on_success: true}}
    inputs:
      depth: executor/depth
      mask: segmentation/mask
      camera_info: executor/camera_info
      occupancy: executor/occupancy
      task: sim/task
      outcome: sim/outcome

  - id: local_map
    operator: local-map
    inputs:
      occupancy: executor/occupancy
      base_pose: executor/base_pose
      footprint: backproject/footprint

  - id: keypoints
    operator: keypoint-clusterer
    config: {vlm_requests: true, step: {advance_on_success: true}}
    inputs:
      rgb: executor/rgb
      depth: executor/depth
      camera_info: executor/camera_info
      mask: segmentation/mask
      task: sim/task
      outcome: sim/outcome

  - id: vlm
    operator: vlm-ranker
    config:
      backend: simulated
      queries: {direction: false, affordance_point: true, ranking: false}
    inputs:
      task: sim/task
      ground_truth: sim/ground_truth
      point_request: keypoints/point_request
      keypoint_image: keypoints/annotated

  - id: placement
    operator: fixed-distance-placement
    config:
      r_star: 0.7
      use_x_free: true
      target_input: point_choice
      planning: {planner: astar}
      label: affordance_point+astar
    inputs:
      map: executor/occupancy
      base_pose: executor/base_pose
      x_free: local_map/x_free
      target: executor/affordance_point

  - id: ik
    operator: ik-validator
    config: {repo_root: ..}
    inputs:
      base_pose: executor/validator_pose
      ground_truth: executor/validator_truth
      occupancy: executor/validator_map
