# A short run of the default graph for the whole-system test (testkit/tests/it/pipeline.rs) and the
# reference recording (recordings/): one episode (open_cabinet trial 0, one step) at 320x180.
extends: ../dataflow.yml
set:
  - "sim.width=320"
  - "sim.height=180"
  - "executor.episodes=[{task: open_cabinet, trial: 0}]"
  - "executor.output_dir=out/small"
