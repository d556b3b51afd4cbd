# Baseline "Object Center + A*" (Table 1 of the paper): a classical planner drives the base to
# the nearest collision-free pose at the preferred distance r* = 0.7 m from the centre of the
# target object, facing it. No perception, no VLM, and (as in the paper) no coarse navigation:
# the planner starts wherever the robot stands.
#
#   target/release/dataflow run graphs/object-center-astar.yml
#
# Our reading, stated: the object centre is the step's object position that coarse navigation
# uses for every other method (the Task's `position`); "collision-free" is the global map
# inflated by the base radius (0.3 m), since X_free needs the perceived footprint (R_t).
# object-center-rrtstar.yml is this graph with `planning.planner: rrt_star`.
extends: ../dataflow.yml
remove: [navigation, segmentation, backproject, local_map, renderer, keypoints, vlm, sampler, heatmap]
nodes:
  - id: executor
    operator: episode-executor
    config:
      coarse_navigation: false
      await_direction: false
      output_dir: out/object-center-astar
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
      placement: placement/placement
      validation: ik/result

  - id: placement
    operator: fixed-distance-placement
    config:
      r_star: 0.7
      use_x_free: false
      target_input: points
      planning: {planner: astar}
      label: object_center+astar
    inputs:
      map: executor/occupancy
      base_pose: executor/base_pose
      target: executor/object_center
