#!/usr/bin/env bash
# Captures / expert against message latency, 0 to 200 ms at 20 ms ticks (50 Hz; 0 to 10 ticks), for the shipped
# fov360-w1 and fov180-w2 models, n = 9 and 15, 200 paired games per point on held-out seed 2026. Each agent
# reads the freshest message of each teammate that has arrived, up to max_age = 10 ticks (200 ms) old, as a
# lockstep run does with the same settings. Resumable: results already written are skipped. JOBS evaluations at a
# time (default 2).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/eval_lib.sh
for L in 0 20 40 60 100 140 200; do
  for m in models/fov360-w1 models/fov180-w2; do
    slot; ev "docs/latency_$(basename "$m")_$L" --model "$m" --sizes 9,15 --games 200 --latency-ms "$L" --tick-ms 20 \
      --max-age 10 &
  done
done
wait
