# Baseline "Object Center + A*" (Table 1 of the paper): a classical planner drives the base to
# the nearest pose in X_free at the preferred distance r* = 0.7 m from the centre of the target
# object, facing it (appendix: "select a base placement from X_free by optimizing for a fixed
# preferred distance r* = 0.7 m to the center"). No perception, no VLM, and (as in the paper)
# no coarse navigation: the planner starts wherever the robot stands.
#
#   target/release/dataflow run graphs/object-center-astar.yml
#
# Our reading, stated: the object centre is the step's object position that coarse navigation
# uses for every other method (the Task's `position`). X_free is the paper's: base positions
# with at least 0.4 m clearance from every obstacle of the global map (node `local_map`). The
# baseline has no perception, so the object's perceived footprint R_t is not added
# (`footprint_is_obstacle: false`); the object is in the global map anyway. The path itself
# runs on the map inflated by the base radius (0.3 m), as every method's navigation does.
# object-center-rrtstar.yml is this graph with `planning.planner: rrt_star`.
extends: ../dataflow.yml
remove: [navigation, segmentation, backproject, renderer, keypoints, vlm, sampler, heatmap]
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

  # X_free from the global map alone (no R_t: this baseline perceives nothing). The executor
  # forwards the map and the base pose of the observation the method runs on.
  - id: local_map
    operator: local-map
    config: {footprint_is_obstacle: false}
    inputs:
      occupancy: executor/occupancy
      base_pose: executor/base_pose

  - id: placement
    operator: fixed-distance-placement
    config:
      r_star: 0.7
      use_x_free: true
      target_input: points
      planning: {planner: astar}
      label: object_center+astar
    inputs:
      map: executor/occupancy
      base_pose: executor/base_pose
      x_free: local_map/x_free
      target: executor/object_center
