#!/usr/bin/env bash
# Message-width sweep of the shipped scan network for the width table and figure in docs/results.md (2-layer
# bigru core, bearing loss, the shipped sizes):
# w = 0, 1, 2, 4, 7 at both fields of view, 2,500 steps with one DAgger round each (about 20 minutes of
# one core per run, against 54 for a shipped model), evaluated on held-out seed 2026 (n = 3, 6, 9;
# 100 games). Resumable: a run picks up from its checkpoint, finished runs and results are skipped.
# JOBS=1 leaves a core free (default 2 at a time).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/eval_lib.sh
recipe="--arch scan --scan-layers 2 --iters 2500 --dagger 1 --seed 3 --no-progress"
one() {  # fov, width
  out=runs/sweep-scan/fov$1-w$2
  loss=$([ "$2" -gt 0 ] && echo "--bearing-loss 1.0" || echo "--bearing-loss 0")
  [ -f "$out/manifest.json" ] || $T train $recipe $loss --fov $1 --width $2 --out "$out" \
    > "runs/sweep-scan-fov$1-w$2.out" 2>&1
  ev docs/width_scan_fov$1_w$2 --model "$out" --sizes 3,6,9 --games 100
}
mkdir -p runs/sweep-scan
# The widths the shipped models use first, then the rest, alternating the fields of view.
for fw in "360 1" "180 2" "360 0" "180 0" "360 2" "180 1" "360 4" "180 4" "360 7" "180 7"; do
  slot; one $fw &
done
wait
