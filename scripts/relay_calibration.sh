#!/usr/bin/env bash
# The relays' calibration rows (docs/radio.md, "Relays: calibration rows"). Resumable: a training resumes from
# its checkpoint, a finished one (manifest.json with its training) is skipped, results already written are kept.
#   b: engineered relayed items (--relay-items): psi fixed (own angle, and the angles of the farthest teammates
#      heard on each side), mu learns;
#   a: a learned relay with byte 0 the fixed angle code (--angle-byte), learned bytes 1-2, the KL toward the same
#      network hearing everyone (--teacher-kl) and the beyond-range head (--beyond-loss);
#   f: the distributed scan (--relay-fields, 4 bytes): byte 0 the angle code, bytes 1-2 the boundary fields L and
#      R, byte 3 their arcs; the KL toward the same network hearing everyone; 4 exchange rounds a state, so a field
#      can cross four hops in training.
# Both warm-start from fov360-w1's weights before its fine-tune on larger teams (commit b5d7def, 53.8 CPU
# minutes), of the same names and shapes (scripts/warm_start.py), so each row's CPU time includes those 53.8
# minutes (manifest: training.cpu_s_with_init), and the relay stays within 90 minutes of one core.
# Seeds: training 11 (states, DAgger games); held out 2026 (games, label states). Nothing is tuned: one recipe
# per row. RUNS (default ~/runs/relay) holds the runs; one training at a time, nice 10, one thread each.
# ROWS (default "b a f") picks the rows to run, e.g. ROWS=a scripts/relay_calibration.sh; ROWS=g: two pushes
# toward news for (f) (below).
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${RUNS:-$HOME/runs/relay}
ROWS=${ROWS:-b a f}
row() { [[ " $ROWS " == *" $1 "* ]]; }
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
  [ -f "$out/manifest.json" ] || .venv/bin/python scripts/warm_start.py "$W1" "$out" "$@"
}
heldout() {  # run name, games: closed loop at n = 9, 15 and four disc ranges, then the fixable labels
  local R
  for R in 2.0 1.4 1.0 0.7; do
    [ -f "results/experiments/heldout_$1_$R.json" ] || nice -n 10 $T eval --model "$RUNS/$1" --sizes 9,15 \
      --games "$2" --jobs 2 --seed 2026 --radio "disc:$R" --json "results/experiments/heldout_$1_$R.json" > /dev/null
  done
  [ -f "results/experiments/fixable_$1_2026.json" ] || nice -n 10 .venv/bin/python scripts/fixable_labels.py \
    "$RUNS/$1" --sizes 9,15 --ranges 1.0,1.4 --states 5000 --seed 2026 --cache "$RUNS/fix" \
    --json "results/experiments/fixable_$1_2026.json" > "$RUNS/fixable_$1.txt"
}
ablate() {  # run name: n = 15 at R = 1.0 and 1.4, psi hearing only itself (paired with the held-out games)
  [ -f "results/experiments/relay_ablation_$1.json" ] || nice -n 10 .venv/bin/python scripts/relay_ablation.py \
    "$RUNS/$1" --ranges 1.0,1.4 --sizes 15 --games 200 --seed 2026 --variants "own only" \
    --json "results/experiments/relay_ablation_$1.json"
}
W1=$RUNS/w1-6800  # models/fov360-w1 as of b5d7def
if [ ! -f "$W1/manifest.json" ]; then
  mkdir -p "$W1"
  for f in $(git ls-tree --name-only b5d7def models/fov360-w1/); do git show "b5d7def:$f" > "$W1/$(basename "$f")"; done
fi
MIX="--radio disc:0.6-2.0 --n-max 15 --max-agents 432 --dagger 2 --dagger-games 8 --lr 7e-4 --seed 11 --ckpt-every 100"
if row b; then
warm b6800-init width=3 relay=true angle_byte=true relay_items=true
train b1000 --fov 360 --width 3 --relay --angle-byte --relay-items --init "$RUNS/b6800-init" $MIX --iters 1000
cp "$RUNS/b1000/manifest.json" results/experiments/run_b1000.json
heldout b1000 200
train b2000 --fov 360 --width 3 --relay --angle-byte --relay-items --init "$RUNS/b6800-init" $MIX --iters 2000
heldout b2000 200
# News travels? The same games with psi hearing only itself: bytes 1-2 are then the sender's own angle (the edge
# token), so no relayed item reaches mu.
ablate b1000
fi
if row a; then
warm a6800-init width=3 relay=true angle_byte=true
train a1000 --fov 360 --width 3 --relay --angle-byte --teacher-kl 1.0 --beyond-loss 0.2 --init "$RUNS/a6800-init" \
  $MIX --iters 1000
cp "$RUNS/a1000/manifest.json" results/experiments/run_a1000.json
heldout a1000 "${A_GAMES:-200}"
fi
if row f; then
warm f6800-init width=4 relay=true angle_byte=true relay_fields=true
train f1000 --fov 360 --width 4 --relay --angle-byte --relay-fields --teacher-kl 1.0 --rounds 4 \
  --init "$RUNS/f6800-init" $MIX --iters 1000
cp "$RUNS/f1000/manifest.json" results/experiments/run_f1000.json
heldout f1000 200
# News travels? psi hearing only itself: every field starts afresh at its sender, so none carries news.
ablate f1000
for R in 1.0 1.4; do  # does psi pass its fields on, and does mu read them?
  [ -f "results/experiments/field_use_f1000_$R.json" ] || .venv/bin/python scripts/field_use.py "$RUNS/f1000" \
    --radius "$R" --json "results/experiments/field_use_f1000_$R.json" > /dev/null
done
train f2000 --fov 360 --width 4 --relay --angle-byte --relay-fields --teacher-kl 1.0 --rounds 4 \
  --init "$RUNS/f6800-init" $MIX --iters 2000
cp "$RUNS/f2000/manifest.json" results/experiments/run_f2000.json
heldout f2000 200
ablate f2000
# The same 1,000 steps with ranges drawn only where relaying pays (0.7-1.4), n = 15 at three ranges.
train f1000-near --fov 360 --width 4 --relay --angle-byte --relay-fields --teacher-kl 1.0 --rounds 4 \
  --init "$RUNS/f6800-init" ${MIX/disc:0.6-2.0/disc:0.7-1.4} --iters 1000
for R in 1.0 1.4 2.0; do
  [ -f "results/experiments/heldout_f1000-near_$R.json" ] || nice -n 10 $T eval --model "$RUNS/f1000-near" \
    --sizes 15 --games 200 --jobs 1 --seed 2026 --radio "disc:$R" \
    --json "results/experiments/heldout_f1000-near_$R.json" > /dev/null
done
ablate f1000-near
fi
if row g; then
# Two pushes toward news within the 90-minute budget (1,700 steps from the same start, the rest of (f)'s recipe):
#   f1700-beyond: a head per side on mu's boundary item (its field, arc and sender) predicts the teammates beyond
#   the radio on that side (--beyond-loss 0.3), a direct signal for psi's fields to carry them;
#   f1700-kl3: the KL toward the network hearing everyone weighed 3 instead of 1.
warm f6800-init width=4 relay=true angle_byte=true relay_fields=true
train f1700-beyond --fov 360 --width 4 --relay --angle-byte --relay-fields --teacher-kl 1.0 --beyond-loss 0.3 \
  --rounds 4 --init "$RUNS/f6800-init" $MIX --iters 1700
train f1700-kl3 --fov 360 --width 4 --relay --angle-byte --relay-fields --teacher-kl 3.0 --rounds 4 \
  --init "$RUNS/f6800-init" $MIX --iters 1700
for r in f1700-beyond f1700-kl3; do
  cp "$RUNS/$r/manifest.json" "results/experiments/run_$r.json"
  heldout "$r" 200
  ablate "$r"
done
fi
