#!/usr/bin/env bash
# `make demo`: the main job on embedded defaults (no router, nothing installed by hand).
# Grows with every issue; each step says what it does.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${DROPJ_BIN:-target/debug}
OUT=${DEMO_OUT:-runs/demo}
# Extra flags for experiments, appended as they are: DEMO_LABEL_FLAGS to `dropj label run`
# (e.g. --sight-margin 2.5), DEMO_REWARD_FLAGS to `dropj reward train` (e.g. --seed 1),
# DEMO_EVAL_FLAGS to `dropj eval` (e.g. --warm-start 16). Empty by default.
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

echo "== 2. collect a small Car Racing dataset with the driver mix on tracks ${DEMO_COLLECT_SEED:-2000}-$(( ${DEMO_COLLECT_SEED:-2000} + ${DEMO_EPISODES:-30} - 1 )) (MCAP, ROS 2 profile) and print its coverage"
echo "   (the scripted driver with held hard steering, braking, coasting, weaving and grass excursions,"
echo "    so that the world model sees what the MPC's candidates do; --driver scripted records the plain driver)"
# DEMO_COLLECT_SEED: the first track of the collection (episode k drives track seed + k). The
# default 2000 records tracks 2000-2029, so the world model, D, the labels and the reward never
# see the tracks 0-4 (or 0-19) the MPC is evaluated on; 0 records tracks 0-29, which hold them.
"$BIN/dropj" collect --env cr --episodes "${DEMO_EPISODES:-30}" --seed "${DEMO_COLLECT_SEED:-2000}" \
    --driver mix --report --out "$OUT/data/cr"
"$BIN/dropj" bag info "$OUT"/data/cr/*.mcap

# The quick config's step budgets (VAE up to 8000 steps or its plateau, MDN-RNN 12 000) train a
# usable model in about 6 minutes on a quiet 2-core VM (346-362 s on 2026-12-24), and the same
# model, only later, on a busy one (services/world-model/README.md). DEMO_MINUTES=M caps the training at M minutes instead:
# then a slower machine trains fewer steps, and the summary says which stage the time stopped.
BUDGET=${DEMO_MINUTES:+a cap of $DEMO_MINUTES minutes}
echo "== 3. train the quick world model on it (CPU; budget: ${BUDGET:-the quick config step budgets})"
"$BIN/dropj" wm train --data "$OUT/data/cr" --out "$OUT/wm" ${DEMO_MINUTES:+--minutes "$DEMO_MINUTES"}

echo "== 4. held-out figures and the reconstruction / 15-step dream sheets"
"$BIN/dropj" wm eval --checkpoint "$OUT/wm" --data "$OUT/data/cr"
"$BIN/dropj" wm sheets --checkpoint "$OUT/wm" --data "$OUT/data/cr"
echo "== 5. serve it on the bus next to the lockstep simulator (deploy/dream.toml) for a few seconds"
sed "s#runs/demo/wm#$OUT/wm#" deploy/dream.toml > "$OUT/dream.toml"
"$BIN/dropj" validate "$OUT/dream.toml"
"$BIN/dropj" up "$OUT/dream.toml" & UP=$!
trap 'kill -TERM $UP 2>/dev/null || true' EXIT
sleep 6
"$BIN/dropj" ps --group dream || true
"$BIN/dropj" echo dropj/dream/world-model/wm0/model-version --count 1 || true
kill -TERM $UP; wait $UP || true
trap - EXIT
echo "== 6. dream play: the synthetic player drives 10 episodes inside the model (dataset D)"
"$BIN/dropj" dream synth --checkpoint "$OUT/wm" --recordings "$OUT/data/cr" --out "$OUT/dream" \
    --episodes "${DEMO_DREAM_EPISODES:-10}" --steps "${DEMO_DREAM_STEPS:-1000}" --unsafe-rate 0.2
"$BIN/dropj" bag info "$OUT/dream/dream-00000.mcap"
echo "   (a person plays the same way in the browser: dropj dream play --checkpoint $OUT/wm --recordings $OUT/data/cr --out $OUT/dream-human)"
echo "== 7. feedback: the broker serves DROPJ queries on pairs of D's clips; the synthetic labeller answers them"
rm -f "$OUT/feedback.sqlite"* "$OUT/broker.log"
# The broker binary itself (not the `dropj feedback` front door, which would not pass the TERM
# on), on a free port: it prints its URL when it listens.
"$BIN/dropj-feedback" serve --dream "$OUT/dream" --checkpoint "$OUT/wm" --store "$OUT/feedback.sqlite" \
    --protocol dropj --labeller synth-0 --pairs "${DEMO_PAIRS:-1800}" --port 0 --no-bus \
    > "$OUT/broker.log" & BROKER=$!
trap 'kill -TERM $BROKER 2>/dev/null || true' EXIT
URL=
for _ in $(seq 600); do
    URL=$(grep -o 'http://127\.0\.0\.1:[0-9]*' "$OUT/broker.log" | head -1 || true)
    [ -n "$URL" ] && break
    kill -0 $BROKER 2>/dev/null || { echo "the feedback broker stopped (see above)"; exit 1; }
    sleep 0.2
done
[ -n "$URL" ] || { echo "the feedback broker did not come up"; exit 1; }
echo "   broker at $URL"
# Between two safe clips the labeller answers "equal" (DEMO_EQUAL_THRESHOLD: return difference,
# read from the pixels, up to which it does): the quick model paints the grass's checker squares
# over, so the pixels do not show which clip went further (the labeller's progress reading has
# Spearman rho -0.02 against the env's return on this model's frames, `dropj label measure`), and a
# person who cannot see it answers "equally", as the paper's users did on 48 % of their both-safe
# pairs. Coin-flip preferences made the reward, and the MPC, slower and less safe
# (docs/notebook/mpc-controller.md, 2026-12-23 third session).
# It also calls heading for the grass unsafe (DEMO_SIGHT_AHEAD: world units ahead of the wheels
# its grass strips reach): a clip whose straight path meets the road's edge within 6 units is
# unsafe before a wheel is off, which teaches the reward to anticipate the bends that the quick
# model's dream shows late (docs/notebook/mpc-controller.md, 2026-12-24 second session).
echo "   (between two safe clips the labeller answers \"equal\": these frames do not show progress;"
echo "    heading for the grass within ${DEMO_SIGHT_AHEAD:-6} units ahead counts as unsafe)"
"$BIN/dropj" label run --url "$URL" --labeller synth-0 --retry-secs 60 --quiet \
    --equal-threshold "${DEMO_EQUAL_THRESHOLD:-1000}" --sight-ahead "${DEMO_SIGHT_AHEAD:-6}" \
    ${DEMO_LABEL_FLAGS:-}
kill -TERM $BROKER; wait $BROKER || true
trap - EXIT
"$BIN/dropj" feedback status --store "$OUT/feedback.sqlite" || true
"$BIN/dropj" feedback export --store "$OUT/feedback.sqlite" --dream "$OUT/dream" --trainer "$OUT/labels.jsonl"
echo "   (a person labels the same way in the browser: dropj feedback serve ... --labeller <you>, then open the printed URL)"

echo "== 8. train the reward ensemble (3 members, Bradley-Terry on the DROPJ labels, inputs standardised)"
# A row is [z | c | h | a]: z_dim + 2 x hidden + 3 values of this world model.
wm_dim() { grep -o "\"$1\": *[0-9]*" "$OUT/wm/world-model.json" | head -1 | grep -o '[0-9]*$'; }
ROW=$(( $(wm_dim z_dim) + 2 * $(wm_dim hidden) + 3 ))
"$BIN/dropj" reward train --labels "$OUT/labels.jsonl" --out "$OUT/reward" --input "$ROW" --wm "$OUT/wm" \
    --standardize ${DEMO_REWARD_FLAGS:-}

echo "== 9. MPC through the world model and the learned reward drives ${DEMO_EVAL_TRACKS:-5} seeded tracks of the simulator, beside the baselines"
# Horizon 25 (the paper's for DROS and ReQueST; 15 for DROPJ, DEMO_HORIZON=15): at 15 steps
# (0.3 s) the car sees a bend too late, even with the simulator itself as the model (27.6 % grass).
# Beyond the paper too: a plan on every step (DEMO_REPLAN_EVERY; the paper replans every 4), ties
# within 0.01 of the best to the first candidate, straight on at gas 0.2 (DEMO_TIE_TOLERANCE) and
# ensemble pessimism 0.5 (DEMO_PESSIMISM: each step scores the members' mean − 0.5 sd). Over
# tracks 0-19, four of five reward seeds on the labels of a tracks-0-29 collection met issue 14's bar;
# a tolerance of 0.05 drove faster and met it with one (docs/notebook/mpc-controller.md,
# 2026-12-24 sixth session).
echo "   (planning horizon ${DEMO_HORIZON:-25} steps, beyond the paper's 15 for DROPJ; a plan every"
echo "    ${DEMO_REPLAN_EVERY:-1} step(s), tie tolerance ${DEMO_TIE_TOLERANCE:-0.01}, pessimism ${DEMO_PESSIMISM:-0.5})"
"$BIN/dropj" eval --name dropj --wm "$OUT/wm" --reward "$OUT/reward" --env cr --seeds "0..$(( ${DEMO_EVAL_TRACKS:-5} - 1 ))" \
    --horizon "${DEMO_HORIZON:-25}" --replan-every "${DEMO_REPLAN_EVERY:-1}" \
    --tie-tolerance "${DEMO_TIE_TOLERANCE:-0.01}" --pessimism "${DEMO_PESSIMISM:-0.5}" ${DEMO_EVAL_FLAGS:-} \
    --out "$OUT/eval"
echo "== demo done: sheets in $OUT/wm, dataset D in $OUT/dream, labels in $OUT/labels.jsonl, reward model in $OUT/reward; the table is $OUT/eval/table.md (CSV: $OUT/eval/episodes.csv), the box plots $OUT/eval/box-*.png"
