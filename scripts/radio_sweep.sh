#!/usr/bin/env bash
# Captures / expert against the radio's range R (a disc on the chord distance between defenders), 360°,
# n = 9 and 15, 200 paired games per point on held-out seed 2026: the baselines, the shipped model trained
# without a radio, the radio-trained one-hop model and the relay model. Greedy sends nothing, so the radio
# cannot touch it: it is evaluated once. Resumable: results already written are skipped; models not yet in
# models/ are skipped too. JOBS evaluations at a time (default 2).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/eval_lib.sh
ev docs/radio_greedy --model greedy --sizes 9,15 --games 200
for R in 2.0 1.4 1.0 0.7 0.5 0.35; do
  for m in engineered flood models/fov360-w1 models/fov360-w1-radio models/fov360-w2-relay; do
    name=$(basename "$m")
    if [[ $m == models/* && ! -f $m/manifest.json ]]; then continue; fi
    slot; ev "docs/radio_${name}_$R" --model "$m" --sizes 9,15 --games 200 --radio "disc:$R" &
  done
done
wait
