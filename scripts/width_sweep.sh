#!/usr/bin/env bash
# Message-width sweep for the captures-vs-width figure: small networks (hidden 64), short runs,
# evaluated on held-out seed 2026 (n = 3, 6, 9; 100 games). Resumable: finished runs are skipped.
set -euo pipefail
cd "$(dirname "$0")/.."
T=.venv/bin/trainer
for fov in 360 180; do
  for w in 0 1 2 4 7; do
    out=runs/sweep/fov${fov}-w${w}
    [ -f "$out/manifest.json" ] || $T train --fov $fov --width $w --hidden 64 --feat 64 --iters 2000 --dagger 1 \
      --seed 3 --out "$out" --no-progress
    [ -f results/width_fov${fov}_w${w}.json ] || $T eval --model "$out" --sizes 3,6,9 --games 100 --seed 2026 \
      --json results/width_fov${fov}_w${w}.json
  done
done
