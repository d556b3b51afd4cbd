# Baseline "PIVOT(M_local^+, I_aff)" (Table 1 of the paper): PIVOT's iterative visual prompting
# (3 rounds of 10 candidates in X_free, a Gaussian refitted to the VLM's top 3; our choice, the
# paper gives no numbers) on the same inputs as our method: the Obstacle Map+ with the numbered
# candidates and the Affordance RGB, with the direction and the affordance point g asked as in
# ../dataflow.yml. The only difference from our method is the sampler node.
#
#   target/release/dataflow run graphs/pivot-m-iaff.yml
#
# The VLM is the SIMULATED one (labelled in every line and answer).
extends: ../dataflow.yml
nodes:
  - id: sampler
    operator: pivot-sampler
    config:
      pivot: {images: map_and_affordance_rgb, label: pivot_m_iaff}
    inputs:
      task: sim/task
      affordance_point: executor/affordance_point
      x_free: local_map/x_free
      map: executor/occupancy
      ranking: executor/ranking
set:
  - "executor.output_dir=out/pivot-m-iaff"
