#!/usr/bin/env bash
# Relay recipes inside the 60-minute budget, and the no-radio twins of the radio models.
#   relay-n12:  the relay on teams of up to 12 under a disc radio drawn in 0.5..2.0, 3,500 steps;
#   relay-n15:  the relay on teams of up to 15 under the shipped relay's radio (0.3..2.0), 2,700 steps;
#   twin-relay: the shipped relay's command without --radio;
#   twin-w1:    fov360-w1-radio's command without --radio;
#   relay-ft:   over the budget, the shipped relay fine-tuned on teams of up to 15 (2,000 more steps; tuning
#               seed, and held out: results/experiments/heldout_relay-ft_*.json);
#   and the shipped relay with its psi cut off from teammates' messages (scripts/relay_ablation.py).
# Recipes are compared with the shipped relay on the tuning seed 555 (n = 9 and 15, 100 games, disc R = 2.0,
# 1.0, 0.7: results/docs/tune_*.json); the twins with their radio models on held-out seed 2026 (200 games, R = 1.0
# and 0.7: results/docs/twin_*.json). --probe-every 0: probes do not change the weights, and the budget is
# the training's. Resumable: training resumes from its checkpoint and results already written are skipped.
# RUNS (default ~/runs) holds the training runs. Two jobs at a time: the machine has 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/eval_lib.sh
RUNS=${RUNS:-$HOME/runs}
mkdir -p "$RUNS"
train() {  # run name, options
  local out=$RUNS/$1; shift
  [ -f "$out/manifest.json" ] || $T train "$@" --probe-every 0 --no-progress --out "$out" > "$out.out" 2>&1
}
tune() {  # run folder or model, results name
  local R
  for R in 2.0 1.0 0.7; do
    [ -f "results/docs/tune_$2_$R.json" ] || $T eval --model "$1" --sizes 9,15 --games 100 --seed 555 \
      --radio "disc:$R" --json "results/docs/tune_$2_$R.json" > /dev/null
  done
}
train relay-n12 --fov 360 --width 2 --relay --radio disc:0.5-2.0 --n-max 12 --max-agents 432 --iters 3500 &
train relay-n15 --fov 360 --width 2 --relay --radio disc:0.3-2.0 --n-max 15 --max-agents 432 --iters 2700 &
wait
cp "$RUNS/relay-n12/manifest.json" results/docs/run_relay-n12.json
cp "$RUNS/relay-n15/manifest.json" results/docs/run_relay-n15.json
tune models/fov360-w2-relay fov360-w2-relay &
tune "$RUNS/relay-n12" relay-n12 &
wait
tune "$RUNS/relay-n15" relay-n15
train twin-relay --fov 360 --width 2 --relay --iters 4000 &
train twin-w1 --fov 360 --width 1 --iters 4000 &
wait
cp "$RUNS/twin-relay/manifest.json" results/experiments/run_twin-relay.json
cp "$RUNS/twin-w1/manifest.json" results/experiments/run_twin-w1.json
for R in 1.0 0.7; do
  for m in twin-relay twin-w1; do
    slot; ev "docs/twin_${m#twin-}_$R" --model "$RUNS/$m" --sizes 9,15 --games 200 --radio "disc:$R" &
  done
done
wait
train relay-ft --init models/fov360-w2-relay --fov 360 --width 2 --relay --radio disc:0.3-2.0 --n-max 15 \
  --max-agents 432 --dagger 1 --iters 2000 --lr 5e-4 --seed 3
cp "$RUNS/relay-ft/manifest.json" results/docs/run_relay-ft.json
tune "$RUNS/relay-ft" relay-ft &
for R in 2.0 1.0 0.7; do
  ev "experiments/heldout_relay-ft_$R" --model "$RUNS/relay-ft" --sizes 9,15 --games 200 --radio "disc:$R"
done &
[ -f results/docs/relay_ablation.json ] || .venv/bin/python scripts/relay_ablation.py models/fov360-w2-relay \
  --ranges 1.0,0.7 --seed 555 --games 100 --json results/docs/relay_ablation.json &
wait
