#!/usr/bin/env bash
# Records the reference episodes in recordings/ again (run after an intended behaviour change;
# the replay tests in testkit/tests/it/runs.rs then pass on the new files). Each one is the default
# graph at 320x180 (graphs/ours-small.yml) on one episode, seed 0, simulated VLM.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --locked
# Into a scratch folder first: each recording stores the commit of the checkout, marked
# `-dirty` if a tracked file has changed, and the files in recordings/ are tracked.
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
record() { # file, episode
    target/release/dataflow run graphs/ours-small.yml --set "executor.episodes=[$2]" --record "$scratch/$1"
    target/release/dataflow record-info "$scratch/$1" | head -1
}
record open_cabinet_t0_320x180.mcap "{task: open_cabinet, trial: 0}"
record throw_can_t0_320x180.mcap "{task: throw_can, trial: 0}"
record open_dishwasher_t1_320x180.mcap "{task: open_dishwasher, trial: 1}"
mv "$scratch"/*.mcap recordings/
# The README's picture of a run: the first one's 3-D scene, rendered from its view channels.
.venv/bin/python scripts/render_scene.py recordings/open_cabinet_t0_320x180.mcap docs/scene-open-cabinet.png
# The ROS 2 bag of the first one's frames (graphs/ours-ros2-bag.yml).
rm -rf recordings/ros2/open_cabinet_t0_320x180
.venv/bin/python tests/python/recording_to_rosbag2.py recordings/open_cabinet_t0_320x180.mcap recordings/ros2/open_cabinet_t0_320x180
