#!/usr/bin/env bash
# Every figure-feeding evaluation of the shipped models and baselines, on held-out seed 2026
# (training used seed 1 and its DAgger games; probes during training used seed 777).
# Resumable: results already written are skipped. Two jobs at a time (the machine has 2 cores).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/eval_lib.sh
ev sizes_fov360-w1 --model models/fov360-w1 --sizes 1-15 --games 200 &
ev sizes_fov180-w2 --model models/fov180-w2 --sizes 1-15 --games 200 &
wait
ev dropcheck_fov360-w1-drop30_0.3 --model models/fov360-w1-drop30 --sizes 1-9 --games 200 --drop 0.3 &
ev dropcheck_fov360-w1_0.3 --model models/fov360-w1 --sizes 1-9 --games 200 --drop 0.3 &
wait
# Baselines and the paper-literal Deep-Sets reference (models/fov360-w1-deepsets).
ev sizes_expert --model expert --sizes 1-15 --games 200 &
ev sizes_fov360-w1-deepsets --model models/fov360-w1-deepsets --sizes 1-15 --games 200 &
wait
ev sizes_greedy360 --model greedy --fov 360 --sizes 1-15 --games 200 &
ev sizes_greedy180 --model greedy --fov 180 --sizes 1-15 --games 200 &
wait
ev sizes_engineered --model engineered --fov 360 --sizes 1-15 --games 200
# Teams larger than any trained (teams in containers play these): 20 games at n = 30, 3 at n = 60.
for m in fov360-w1 fov180-w2 fov360-w1-deepsets; do
  slot; ev large30_$m --model models/$m --sizes 30 --games 20 &
  slot; ev large60_$m --model models/$m --sizes 60 --games 3 &
done
wait
scripts/drop_sweep.sh  # the drop-rate figure
