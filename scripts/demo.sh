#!/usr/bin/env bash
# `make demo`: the main job on embedded defaults (no router, nothing installed by hand).
# Grows with every issue; each step says what it does.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=target/release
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

if [ -x "$BIN/dropj-simulator" ] && "$BIN/dropj-simulator" collect --help >/dev/null 2>&1; then
  echo "== 2. collect a small Car Racing dataset with the scripted driver"
  "$BIN/dropj" collect --env cr --episodes "${DEMO_EPISODES:-6}" --out "$OUT/data/cr"
fi
if [ -x "$BIN/dropj-world-model" ] && "$BIN/dropj-world-model" train --help >/dev/null 2>&1 && [ -d "$OUT/data/cr" ]; then
  echo "== 3. train the quick world model on it, then write the sheets"
  "$BIN/dropj" wm train --data "$OUT/data/cr" --out "$OUT/wm" ${DEMO_WM_ARGS:-}
fi
echo "== demo done: outputs in $OUT"
