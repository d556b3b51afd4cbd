# The default graph: the paper's method (Lin et al., AAAI 2026) end to end in simulation, one
# trial of each of the five tasks (graphs/ours.yml is the same graph, run from graphs/).
#
#   mkdir -p out && target/release/dataflow run dataflow.yml [--record out/run.mcap]
#
# Prints one line per trial ("[executor] TASK <task> trial <n> | step ... | SUCCESS" or
# "| FAIL: <stage and cause>"), writes the Affordance RGB and Obstacle Map+ PNGs of every step
# to out/ (written by the episode executor from the renderer's images), and ends by itself.
#
# The episode executor drives the big cycle: bridge -> executor (gate) -> segmentation ->
# backproject -> local map / arrow renderer / keypoint clusterer -> VLM ranker <-> sampler
# (4 rounds) -> executor -> bridge (move_base) -> IK validator -> executor -> bridge (execute).
# Coarse navigation runs before every step. The VLM is the SIMULATED one (a noise model over the
# simulator's ground truth, not a VLM; its answers say `simulated: true`).
nodes:
  - id: sim
    path: .venv/bin/python
    args: [-m, sim_bridge, node]
    build: bash scripts/setup-python.sh
    env: {PYTHONPATH: python:.}
    config: {seed: 2026, width: 1280, height: 720}
    config_schema: sim_bridge/config.schema.json
    inputs:
      command: executor/sim_command
    outputs: [rgb: Image, depth: DepthImage, segmentation: Segmentation, camera_info: CameraInfo,
              base_pose: Pose2, occupancy: OccupancyGrid, task: Task, ground_truth: GroundTruth,
              outcome: Outcome]

  - id: executor
    operator: episode-executor
    config:
      episodes:
        - {task: throw_can, trial: 0}
        - {task: move_pot, trial: 0}
        - {task: mug_on_shelf, trial: 0}
        - {task: open_cabinet, trial: 0}
        - {task: open_dishwasher, trial: 0}
      output_dir: out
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
    # Within 1.5 m of the object (the paper), and not nearer than 1.2 m: a step that starts
    # beside its object (after a pick) backs off to a viewing distance, as each trial starts
    # 1.3-1.6 m away, so the arrows around the object are in view (docs/results.md).
    config: {target_input: points, min_distance_m: 1.2}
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
    config: {step: {advance_on_success: true}, surface: true}
    inputs:
      depth: executor/depth
      mask: segmentation/mask
      camera_info: executor/camera_info
      occupancy: executor/occupancy
      task: sim/task
      outcome: sim/outcome

  - id: local_map
    operator: local-map
    config: {obstacle_heights: true}
    inputs:
      occupancy: executor/occupancy
      base_pose: executor/base_pose
      footprint: backproject/footprint
      surface: backproject/surface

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
      # The observation's map: an X_free published before it belongs to an earlier observation.
      map: executor/occupancy
      ranking: executor/ranking

  - id: heatmap
    operator: round-heatmap
    inputs:
      x_free: local_map/x_free
      rounds: sampler/rounds

  - id: ik
    operator: ik-validator
    config: {repo_root: .}
    inputs:
      request: executor/validator_request
      occupancy: executor/validator_map
