#!/usr/bin/env bash
# Message-width sweep for the captures-vs-width figure: small networks (hidden 64), short runs (2000 steps),
# evaluated on held-out seed 2026 (n = 3, 6, 9; 100 games). Resumable: finished runs are skipped. Two at a time.
set -euo pipefail
cd "$(dirname "$0")/.."
T=.venv/bin/trainer
one() {  # fov, width
  out=runs/sweep/fov$1-w$2
  [ -f "$out/manifest.json" ] || $T train --fov $1 --width $2 --hidden 64 --feat 64 --iters 2000 --dagger 1 \
    --seed 3 --out "$out" --no-progress > "runs/sweep-fov$1-w$2.out" 2>&1
  [ -f results/width_fov$1_w$2.json ] || $T eval --model "$out" --sizes 3,6,9 --games 100 --seed 2026 \
    --json results/width_fov$1_w$2.json > results/width_fov$1_w$2.txt
}
mkdir -p runs/sweep
slot() { while [ "$(jobs -rp | wc -l)" -ge 2 ]; do wait -n; done; }
for fov in 360 180; do
  for w in 0 1 2 4 7; do
    slot; one $fov $w &
  done
done
wait
