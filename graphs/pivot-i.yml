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
extends: ../dataflow.yml
nodes:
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
      output_dir: out/pivot-i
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
      map: executor/occupancy
      ranking: executor/ranking
      camera: executor/camera_info
