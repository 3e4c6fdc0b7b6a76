#!/usr/bin/env bash
# `make bench`: every benchmark, printed as markdown tables with ratios against its reference,
# measured side by side in the same run. Copy the tables into BENCHMARKS.md with the date and
# machine they print.
set -euo pipefail
cd "$(dirname "$0")/.."
echo "# dropj benchmarks — $(date -u +%Y-%m-%d), $(nproc) cores, $(uname -m)"
# The simulator bench runs its gymnasium reference (scripts/reference/gym_car_racing.py) itself
# and prints "not measured" with the reason when gymnasium is missing (make bench-deps).
for spec in "dropj-bus:bus" "dropj-simulator:env_steps" "dropj-recorder:recorder" "dropj-kernels:kernels" "dropj-world-model:wm" "dropj-dream-play:dream" "dropj-dream-play:page" "dropj-feedback-broker:broker" "dropj-reward-trainer:reward" "dropj-mpc-controller:planner" "dropj-ros2-bridge:roundtrip"; do
  crate=${spec%%:*}; bench=${spec##*:}
  if cargo bench -p "$crate" --bench "$bench" --no-run >/dev/null 2>&1; then
    echo; cargo bench -q -p "$crate" --bench "$bench" 2>/dev/null
  else
    echo; echo "($crate: no bench \`$bench\` yet)"
  fi
done
