# Baseline "PIVOT(I)" (Table 1 of the paper): PIVOT's iterative visual prompting with the plain
# RGB image only: each round's 10 candidates (drawn in X_free, as the paper's appendix says) are
# marked on the camera image and the VLM picks the best; a Gaussian is refitted to its top 3
# (3 rounds; our choice, the paper gives no numbers). No direction query, no Obstacle Map+.
# The first Gaussian is centred on the affordance point g, asked as in ../dataflow.yml (our
# reading: PIVOT needs a starting distribution and g is the method's shared target).
#
#   target/release/dataflow run graphs/pivot-i.yml
#
# The VLM is the SIMULATED one (labelled in every line and answer); it ranks only candidates
# visible in the image it is shown (the rest at random), as a VLM would.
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
      episodes:
        - {task: throw_can, trial: 0}
        - {task: move_pot, trial: 0}
        - {task: mug_on_shelf, trial: 0}
        - {task: open_cabinet, trial: 0}
        - {task: open_dishwasher, trial: 0}
      output_dir: ../out/pivot-i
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
      candidate_ranking: vlm/candidate_ranking
      placement: sampler/placement
      validation: ik/result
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
    inputs:
      rgb: executor/rgb
      depth: executor/depth
      camera_info: executor/camera_info
      occupancy: executor/occupancy
      base_pose: executor/base_pose
      footprint: backproject/footprint
      candidates: sampler/candidates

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
      queries: {direction: false, affordance_point: true, ranking: true}
      ranking_images: [plain_rgb]
    inputs:
      task: sim/task
      ground_truth: sim/ground_truth
      point_request: keypoints/point_request
      keypoint_image: keypoints/annotated
      candidate_set: sampler/candidates
      ranking_rgb: renderer/candidate_rgb
      camera_info: executor/camera_info

  - id: sampler
    operator: pivot-sampler
    config:
      pivot: {images: rgb, label: pivot_i}
    inputs:
      task: sim/task
      affordance_point: executor/affordance_point
      x_free: local_map/x_free
      ranking: executor/ranking
      camera: executor/camera_info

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
