# The default graph (../dataflow.yml) with a RECORDING as the sensor source instead of the
# simulator: node `sim` is the `recorded-sensors` operator, which answers each command with what
# the bridge published after that command in the recording (byte for byte), and refuses a
# command the recording never saw. Every other node is the default graph's (`extends`), so the
# method runs exactly as it did live:
#
#   target/release/dataflow run graphs/ours-recorded-sensors.yml
#
# prints the recorded episode's trial line (recordings/README.md: open_cabinet trial 0 at
# 320x180). For a sensor log of a real robot, set `strict: false` and the graph's episodes.
extends: ../dataflow.yml
nodes:
  - id: sim
    operator: recorded-sensors
    config:
      recording: recordings/open_cabinet_t0_320x180.mcap
    inputs:
      command: executor/sim_command
set:
  - "executor.episodes=[{task: open_cabinet, trial: 0}]"
  - "executor.output_dir=out/recorded"
