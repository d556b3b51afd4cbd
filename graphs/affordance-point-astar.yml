# Baseline "Affordance Point + A*" (Table 1 of the paper): the VLM picks the affordance point g
# as in our method (keypoint clusterer -> point query), and a classical planner drives the base
# to the nearest collision-free pose in X_free at r* = 0.7 m from g, facing it. No direction
# query, no ranking. Coarse navigation first, as for our method.
#
#   target/release/dataflow run graphs/affordance-point-astar.yml
#
# affordance-point-rrtstar.yml is this graph with `planning.planner: rrt_star`. The VLM is the
# SIMULATED one (labelled in every line and answer), as in ../dataflow.yml.
extends: ../dataflow.yml
remove: [renderer, sampler, heatmap]
nodes:
  - id: executor
    operator: episode-executor
    config:
      await_direction: false
      output_dir: out/affordance-point-astar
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
