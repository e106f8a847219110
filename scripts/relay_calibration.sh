#!/usr/bin/env bash
# The relays' calibration rows (docs/radio.md, "Relays: calibration rows"). Resumable: a training resumes from
# its checkpoint, a finished one (manifest.json with its training) is skipped, results already written are kept.
#   b: engineered relayed items (--relay-items): psi fixed (own angle, and the angles of the farthest teammates
#      heard on each side), mu learns, warm-started from fov360-w1's matching weights (scripts/warm_start.py).
# Seeds: training 11 (states, DAgger games), tuning 555 (games) and 555 (label states), held out 2026 (games and
# label states). RUNS (default ~/runs/relay) holds the runs; one training at a time, nice 10, one thread.
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${RUNS:-$HOME/runs/relay}
T=".venv/bin/trainer"
mkdir -p "$RUNS"
export OMP_NUM_THREADS=1
trained() { [ -f "$RUNS/$1/manifest.json" ] && grep -q '"iters_planned"' "$RUNS/$1/manifest.json"; }
train() {  # run name, options
  local out=$RUNS/$1; shift
  trained "${out##*/}" || nice -n 10 $T train "$@" --probe-every 0 --no-progress --out "$out" >> "$out.out" 2>&1
}
ROW_B="--fov 360 --width 3 --relay --angle-byte --relay-items"
[ -f "$RUNS/b-init/manifest.json" ] || .venv/bin/python scripts/warm_start.py models/fov360-w1 "$RUNS/b-init" \
  width=3 relay=true angle_byte=true relay_items=true
train b-items $ROW_B --init "$RUNS/b-init" --radio disc:0.6-2.0 --n-max 15 --max-agents 432 --dagger 2 \
  --dagger-games 8 --iters 2000 --lr 7e-4 --seed 11 --ckpt-every 100
