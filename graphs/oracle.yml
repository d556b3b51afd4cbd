# The manipulation stack's ceiling and the IK validator against the simulator's judge (issue 12):
# the simulator bridge driven by the `manipulation-oracle` operator instead of a method. For each
# step it searches base poses around the step's target, validates them with the IK validator
# (the same requests the episode executor sends) and executes the best in the simulator.
#
#   target/release/dataflow run graphs/oracle.yml --set "oracle.episodes=[{task: open_cabinet, trial: 0}]"
#   target/release/dataflow bench oracle       # every trial of every task: target/bench/oracle.{json,md}
#   target/release/dataflow bench agreement    # + random cases: target/bench/agreement.{json,md}
#
# Prints one ORACLE line per trial (feasible, and the base of each step). The camera is tiny:
# nothing here looks at images.
extends: ../dataflow.yml
remove: [executor, navigation, segmentation, backproject, local_map, renderer, keypoints, vlm, sampler, heatmap, ik]
nodes:
  - id: sim
    path: .venv/bin/python
    args: [-m, sim_bridge, node]
    build: bash scripts/setup-python.sh
    env: {PYTHONPATH: python:.}
    config: {seed: 2026, width: 64, height: 36}
    config_schema: sim_bridge/config.schema.json
    inputs:
      command: oracle/sim_command
    outputs: [base_pose: Pose2, occupancy: OccupancyGrid, task: Task, ground_truth: GroundTruth, outcome: Outcome]

  - id: oracle
    operator: manipulation-oracle
    config: {validator: {repo_root: .}}
    inputs:
      outcome: sim/outcome
      task: sim/task
      ground_truth: sim/ground_truth
      occupancy: sim/occupancy
      base_pose: sim/base_pose
