# "Ours + reachability" (issue 13; not in the paper): the paper's method (../dataflow.yml) with
# the arm's reachability as the geometric term. The same Algorithm 1 (direction query, affordance
# point g, four ranking rounds, the increasing alpha_t, the final rule), but w_geo is R(x), not
# the distance window around r* = 0.7 m: for each candidate x, at the pose the placement would
# take there, the fraction of the step's grasps G_t with a collision-free IK solution against
# the PERCEIVED obstacle map with heights (local_map/obstacles), each weighted by its room to
# the joint limits (dataflow_kinematics::reach_term). G_t comes from the ground truth, as it is
# given to every method; nothing else of it is used.
#
#   target/release/dataflow run graphs/ours-reach.yml
#
# ours-reach-alpha-{0,0.5,1}.yml fix alpha; reach-only.yml turns the semantic term off.
extends: ../dataflow.yml
nodes:
  - id: sampler
    operator: coarse-to-fine-sampler
    config:
      sampler: {geometric: reachability}
      reach: {repo_root: .}
    inputs:
      task: sim/task
      affordance_point: executor/affordance_point
      x_free: local_map/x_free
      map: executor/occupancy
      ranking: executor/ranking
      obstacles: local_map/obstacles
      ground_truth: sim/ground_truth
set:
  - "executor.output_dir=out/ours-reach"
