#!/usr/bin/env bash
# Message-width sweep of the paper's Deep-Sets network (the Deep-Sets rows and dashed lines of the width table
# and figure in docs/results.md): small networks (hidden 64), short runs (2000 steps),
# evaluated on held-out seed 2026 (n = 3, 6, 9; 100 games). Resumable: finished runs are skipped. Two at a time.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/eval_lib.sh
one() {  # fov, width
  out=runs/sweep/fov$1-w$2
  [ -f "$out/manifest.json" ] || $T train --arch deepsets --bearing-loss 0 --fov $1 --width $2 --hidden 64 \
    --feat 64 --iters 2000 --dagger 1 --seed 3 --out "$out" --no-progress > "runs/sweep-fov$1-w$2.out" 2>&1
  ev docs/width_fov$1_w$2 --model "$out" --sizes 3,6,9 --games 100
}
mkdir -p runs/sweep
for fov in 360 180; do
  for w in 0 1 2 4 7; do
    slot; one $fov $w &
  done
done
wait
