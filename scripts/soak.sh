#!/usr/bin/env bash
# Soak: runs the whole-graph test graphs again and again (default 500 runs in all, round robin)
# with the release build, each under a time limit, and checks that every run completes, none
# hangs, and that /dev/shm and the temporary folder hold no more of the runtime's files after
# than before (iceoryx2's resources, Zenoh's shared memory, the runs' `dataflow-r<pid>x...`
# folders). The pipeline deadlock found by CI (tests/graphs/pipeline.yml, 5 hangs in 150 runs
# under load) is what this catches before CI does.
#
#   bash scripts/soak.sh [RUNS] [LIMIT_SECONDS]      # summary in target/soak.json
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-500}
limit=${2:-60}
cargo build --release --locked -p dataflow-testkit >/dev/null
bin=target/release/dataflow-testkit
graphs=(
  tests/graphs/pipeline.yml
  tests/graphs/frames.yml
  tests/graphs/frames-late-consumer.yml
  tests/graphs/ordered-inputs.yml
  tests/graphs/early-finish.yml
)
tmp=${TMPDIR:-/tmp}
state() { # what of ours is on the machine: /dev/shm entries, and run folders
  echo "$(ls /dev/shm | grep -c -E '^iox2_|zenoh' || true) $(ls "$tmp" | grep -c '^dataflow-r[0-9]*x' || true)"
}
read -r shm_before dirs_before <<<"$(state)"
failures=0; hangs=0; started=$(date +%s)
log=$(mktemp)
trap 'rm -f "$log"' EXIT
for ((i = 0; i < runs; i++)); do
  g=${graphs[$((i % ${#graphs[@]}))]}
  set +e
  timeout "$limit" "$bin" run "$g" >"$log" 2>&1
  rc=$?
  set -e
  if [ "$rc" -eq 124 ]; then
    hangs=$((hangs + 1)); echo "run $i ($g): HUNG past ${limit} s"; tail -5 "$log"
  elif [ "$rc" -ne 0 ]; then
    failures=$((failures + 1)); echo "run $i ($g): exit $rc"; tail -5 "$log"
  fi
  if (((i + 1) % 50 == 0)); then echo "$((i + 1))/$runs runs, $failures failed, $hangs hung"; fi
done
sleep 1
read -r shm_after dirs_after <<<"$(state)"
wall=$(($(date +%s) - started))
mkdir -p target
cat >target/soak.json <<JSON
{"benchmark": "soak", "runs": $runs, "graphs": $(printf '"%s",' "${graphs[@]}" | sed 's/,$//;s/^/[/;s/$/]/'),
 "limit_s": $limit, "failures": $failures, "hangs": $hangs, "wall_s": $wall,
 "dev_shm_entries": {"before": $shm_before, "after": $shm_after},
 "run_folders": {"before": $dirs_before, "after": $dirs_after}}
JSON
cat target/soak.json
if [ "$failures" -ne 0 ] || [ "$hangs" -ne 0 ] || [ "$shm_after" -gt "$shm_before" ] || [ "$dirs_after" -gt "$dirs_before" ]; then
  echo "soak: FAILED"; exit 1
fi
echo "soak: ok"
