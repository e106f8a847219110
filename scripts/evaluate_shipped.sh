#!/usr/bin/env bash
# Every figure-feeding evaluation of the shipped models and baselines, on held-out seed 2026
# (training used seed 1 and its DAgger games; probes during training used seed 777).
# Resumable: results already written are skipped. Two jobs at a time (the machine has 2 cores).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/eval_lib.sh
ev docs/sizes_fov360-w1 --model models/fov360-w1 --sizes 1-15 --games 200 &
ev docs/sizes_fov180-w2 --model models/fov180-w2 --sizes 1-15 --games 200 &
wait
ev docs/dropcheck_fov360-w1-drop30_0.3 --model models/fov360-w1-drop30 --sizes 1-9 --games 200 --drop 0.3 &
ev docs/dropcheck_fov360-w1_0.3 --model models/fov360-w1 --sizes 1-9 --games 200 --drop 0.3 &
wait
# Baselines and the paper-literal Deep-Sets reference (models/fov360-w1-deepsets).
ev docs/sizes_expert --model expert --sizes 1-15 --games 200 &
ev docs/sizes_fov360-w1-deepsets --model models/fov360-w1-deepsets --sizes 1-15 --games 200 &
wait
ev docs/sizes_greedy360 --model greedy --fov 360 --sizes 1-15 --games 200 &
ev docs/sizes_greedy180 --model greedy --fov 180 --sizes 1-15 --games 200 &
wait
ev docs/sizes_engineered --model engineered --fov 360 --sizes 1-15 --games 200
# Teams larger than any trained (teams in containers play these): 50 games at n = 20 and 30, 20 at 45 and 60.
large() {  # name, then trainer eval's --model (and --fov) arguments
  local name=$1; shift
  slot; ev docs/large20-30_$name "$@" --sizes 20,30 --games 50 &
  slot; ev docs/large45-60_$name "$@" --sizes 45,60 --games 20 &
}
for m in fov360-w1 fov180-w2 fov360-w1-deepsets; do large $m --model models/$m; done
large greedy360 --model greedy --fov 360
large greedy180 --model greedy --fov 180
large engineered --model engineered --fov 360
wait
.venv/bin/trainer sweep sweeps/drop.toml --jobs 2  # the drop-rate figure
