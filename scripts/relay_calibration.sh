#!/usr/bin/env bash
# The relays' calibration rows (docs/radio.md, "Relays: calibration rows"). Resumable: a training resumes from
# its checkpoint, a finished one (manifest.json with its training) is skipped, results already written are kept.
#   b: engineered relayed items (--relay-items): psi fixed (own angle, and the angles of the farthest teammates
#      heard on each side), mu learns;
#   a: a learned relay with byte 0 the fixed angle code (--angle-byte), learned bytes 1-2, the KL toward the same
#      network hearing everyone (--teacher-kl) and the beyond-range head (--beyond-loss).
# Both warm-start from fov360-w1's weights of the same names and shapes (scripts/warm_start.py), so each row's
# CPU time includes fov360-w1's (manifest: training.cpu_s_with_init).
# Seeds: training 11 (states, DAgger games); held out 2026 (games, label states). Nothing is tuned: one recipe
# per row. RUNS (default ~/runs/relay) holds the runs; one training at a time, nice 10, one thread each.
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
warm() {  # run name, settings
  local out=$RUNS/$1; shift
  [ -f "$out/manifest.json" ] || .venv/bin/python scripts/warm_start.py models/fov360-w1 "$out" "$@"
}
heldout() {  # run name, games: closed loop at n = 9, 15 and four disc ranges, then the fixable labels
  local R
  for R in 2.0 1.4 1.0 0.7; do
    [ -f "results/experiments/heldout_$1_$R.json" ] || nice -n 10 $T eval --model "$RUNS/$1" --sizes 9,15 \
      --games "$2" --jobs 2 --seed 2026 --radio "disc:$R" --json "results/experiments/heldout_$1_$R.json" > /dev/null
  done
  [ -f "results/experiments/fixable_$1_2026.json" ] || nice -n 10 .venv/bin/python scripts/fixable_labels.py \
    "$RUNS/$1" --sizes 9,15 --ranges 1.0,1.4 --states 20000 --seed 2026 --cache "$RUNS/fix" \
    --json "results/experiments/fixable_$1_2026.json" > "$RUNS/fixable_$1.txt"
}
MIX="--radio disc:0.6-2.0 --n-max 15 --max-agents 432 --dagger 2 --dagger-games 8 --lr 7e-4 --seed 11 --ckpt-every 100"
warm b-init width=3 relay=true angle_byte=true relay_items=true
train b-items --fov 360 --width 3 --relay --angle-byte --relay-items --init "$RUNS/b-init" $MIX --iters 2000
cp "$RUNS/b-items/manifest.json" results/experiments/run_b-items.json
warm a-init width=3 relay=true angle_byte=true
heldout b-items 200
train a-kl --fov 360 --width 3 --relay --angle-byte --teacher-kl 1.0 --beyond-loss 0.2 --init "$RUNS/a-init" $MIX \
  --iters 1200
cp "$RUNS/a-kl/manifest.json" results/experiments/run_a-kl.json
heldout a-kl "${A_GAMES:-100}"
