#!/usr/bin/env bash
# `make demo`: the main job on embedded defaults (no router, nothing installed by hand).
# Grows with every issue; each step says what it does.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${DROPJ_BIN:-target/debug}
OUT=${DEMO_OUT:-runs/demo}
mkdir -p "$OUT"

echo "== 1. bus check: a two-process group (deploy/ping.toml) for 5 seconds"
"$BIN/dropj" validate deploy/ping.toml
"$BIN/dropj" up deploy/ping.toml & UP=$!
trap 'kill -TERM $UP 2>/dev/null || true' EXIT
sleep 3
"$BIN/dropj" ps --group ping || true
"$BIN/dropj" topics --group ping --window-secs 2 || true
kill -TERM $UP; wait $UP || true
trap - EXIT

echo "== 2. collect a small Car Racing dataset with the scripted driver (MCAP, ROS 2 profile)"
"$BIN/dropj" collect --env cr --episodes "${DEMO_EPISODES:-6}" --out "$OUT/data/cr"
"$BIN/dropj" bag info "$OUT"/data/cr/*.mcap

echo "== 3. train the quick world model on it (CPU, ${DEMO_MINUTES:-8} minutes budget)"
"$BIN/dropj" wm train --data "$OUT/data/cr" --out "$OUT/wm" --minutes "${DEMO_MINUTES:-8}"

echo "== 4. held-out figures and the reconstruction / 15-step dream sheets"
"$BIN/dropj" wm eval --checkpoint "$OUT/wm" --data "$OUT/data/cr"
"$BIN/dropj" wm sheets --checkpoint "$OUT/wm" --data "$OUT/data/cr"
echo "== demo done: sheets and curves in $OUT/wm (sheet-reconstruction.png, sheet-dream.png)"
