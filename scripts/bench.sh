#!/usr/bin/env bash
# `make bench`: every benchmark, printed as markdown tables with ratios against its reference,
# measured side by side in the same run. Copy the tables into BENCHMARKS.md with the date and
# machine they print.
set -euo pipefail
cd "$(dirname "$0")/.."
echo "# dropj benchmarks — $(date -u +%Y-%m-%d), $(nproc) cores, $(uname -m)"
# The gymnasium reference for the simulator table, measured in the same run when installed
# (pip install gymnasium box2d pygame).
if python3 -c "import gymnasium, Box2D" 2>/dev/null; then
  echo; echo "gymnasium CarRacing-v3 reference (services/simulator/benches/gym_steps.py):"
  python3 services/simulator/benches/gym_steps.py 600 | tee /tmp/dropj-gym.txt
  gym=$(grep -Eo '[0-9]+(\.[0-9]+)? steps/s' /tmp/dropj-gym.txt | head -1 | cut -d' ' -f1 || true)
  [ -n "${gym:-}" ] && export DROPJ_GYM_STEPS_PER_SEC=$gym
fi
for spec in "dropj-bus:bus" "dropj-simulator:env_steps" "dropj-recorder:recorder" "dropj-world-model:wm"; do
  crate=${spec%%:*}; bench=${spec##*:}
  if cargo bench -p "$crate" --bench "$bench" --no-run >/dev/null 2>&1; then
    echo; cargo bench -q -p "$crate" --bench "$bench" 2>/dev/null
  else
    echo; echo "($crate: no bench \`$bench\` yet)"
  fi
done
