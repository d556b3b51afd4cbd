# The default graph (../dataflow.yml) with a RECORDING as the sensor source instead of the
# simulator: node `sim` is the `recorded-sensors` operator, which answers each command with what
# the bridge published after that command in the recording (byte for byte), and refuses a
# command the recording never saw. Every other node is the default graph's, unchanged (a test
# checks that: tests/it/runs.rs), so the method runs exactly as it did live:
#
#   target/release/dataflow run graphs/ours-recorded-sensors.yml
#
# prints the recorded episode's trial line (recordings/README.md: open_cabinet trial 0 at
# 320x180). For a sensor log of a real robot, set `strict: false` and the graph's episodes.
nodes:
  - id: sim
    operator: recorded-sensors
    config:
      recording: ../recordings/open_cabinet_t0_320x180.mcap
    inputs:
      command: executor/sim_command

  - id: executor
    operator: episode-executor
    config:
      episodes:
        - {task: open_cabinet, trial: 0}
      output_dir: ../out/recorded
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
      direction: vlm/direction
      affordance_point: vlm/affordance_point
      candidate_ranking: vlm/candidate_ranking
      placement: sampler/placement
      validation: ik/result
      direction_rgb: renderer/direction_rgb
      affordance_rgb: renderer/affordance_rgb
      obstacle_map_plus: renderer/obstacle_map_plus
      heatmap: heatmap/heatmap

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

  - id: renderer
    operator: arrow-renderer
    config: {vlm_requests: true, step: {advance_on_success: true}}
    inputs:
      rgb: executor/rgb
      depth: executor/depth
      camera_info: executor/camera_info
      occupancy: executor/occupancy
      base_pose: executor/base_pose
      footprint: backproject/footprint
      direction: executor/direction
      candidates: sampler/candidates
      task: sim/task
      outcome: sim/outcome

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
    config: {backend: simulated}
    inputs:
      task: sim/task
      ground_truth: sim/ground_truth
      direction_request: renderer/direction_request
      direction_image: renderer/direction_rgb
      point_request: keypoints/point_request
      keypoint_image: keypoints/annotated
      candidate_set: sampler/candidates
      affordance_rgb: renderer/affordance_rgb
      obstacle_map: renderer/obstacle_map_plus

  - id: sampler
    operator: coarse-to-fine-sampler
    inputs:
      task: sim/task
      affordance_point: executor/affordance_point
      x_free: local_map/x_free
      ranking: executor/ranking

  - id: heatmap
    operator: round-heatmap
    inputs:
      x_free: local_map/x_free
      rounds: sampler/rounds

  - id: ik
    operator: ik-validator
    config: {repo_root: ..}
    inputs:
      base_pose: executor/validator_pose
      ground_truth: executor/validator_truth
      occupancy: executor/validator_map
