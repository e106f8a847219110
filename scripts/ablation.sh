#!/usr/bin/env bash
# What each training ingredient buys (fov 360, w = 1, the same budget of 3000 steps each), evaluated
# paired with the expert on held-out seed 2026 (n = 3, 6, 9, 15; 100 games). Resumable. Two jobs at a time.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/eval_lib.sh
common="--arch deepsets --bearing-loss 0 --fov 360 --width 1 --iters 3000 --seed 5 --no-progress"
run() {  # name, extra training flags
  out=runs/ablation/$1
  [ -f "$out/manifest.json" ] || $T train $common $2 --out "$out" > "runs/ablation-$1.out" 2>&1
  ev docs/ablation_$1 --model "$out" --sizes 3,6,9,15 --games 100
}
mkdir -p runs/ablation
slot; run a-paper    "--no-body-frame --dagger 0 --groups 1 --size-bias 0" &
slot; run b-body     "--dagger 0 --groups 1 --size-bias 0" &
slot; run c-dagger   "--dagger 3 --groups 1 --size-bias 0" &
slot; run d-sizebias "--dagger 3 --groups 1" &
slot; run e-mixed    "--dagger 3" &
wait
