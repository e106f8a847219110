#!/usr/bin/env bash
# Teams of 30 and 60: fine-tune a model trained on teams of up to 9 on teams of up to 30 (--init). One DAgger
# round at step 0 on every size 1..30 (6 games per size at the weights' mean, at least 4), then STEPS steps at
# lr 5e-4 (cosine decay), a group of n defenders capped at CAP / n states (--max-agents), seed 3.
#   large-360: fov360-w1, 900 steps, --max-agents 432: the shipped recipe, inside the 90-minute budget;
#   large-180: fov180-w2 with the same recipe;
#   ft30-a:    fov360-w1, 1,200 steps, --max-agents 576: the first try, 47 CPU minutes, over the budget.
# Candidates are compared on the tuning seed 555 (30 games at n = 30, 10 at n = 60: results/docs/tune_*.json);
# held-out figures use seed 2026 (sweeps/shipped.toml). Resumable: training resumes from its
# checkpoint and results already written are skipped. RUNS (default ~/runs) holds the training runs.
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${RUNS:-$HOME/runs}
FT=(--n-max 30 --dagger 1 --dagger-games 6 --lr 5e-4 --seed 3 --probe-every 0 --no-progress)
train() {  # run name, starting model, extra options
  local out=$RUNS/$1 init=$2; shift 2
  [ -f "$out/manifest.json" ] && [ "$(.venv/bin/python -c "import json,sys; t=json.load(open(sys.argv[1]))['training']; \
print(t['iters'] == t['iters_planned'])" "$out/manifest.json")" = True ] || \
    .venv/bin/trainer train --init "$init" "${FT[@]}" "$@" --out "$out" > "$out.out" 2>&1
}
tune() {  # run name: n = 30 (30 games) and n = 60 (10 games) on the tuning seed
  local n
  for n in 30 60; do
    [ -f "results/docs/tune_$1_$n.json" ] || .venv/bin/trainer eval --model "$RUNS/$1" --sizes $n \
      --games $((n == 30 ? 30 : 10)) --seed 555 --json "results/docs/tune_$1_$n.json" > /dev/null
  done
}
train large-360 models/fov360-w1 --fov 360 --width 1 --iters 900 --max-agents 432 &
train large-180 models/fov180-w2 --fov 180 --width 2 --iters 900 --max-agents 432 &
wait
train ft30-a models/fov360-w1 --fov 360 --width 1 --iters 1200 --max-agents 576
tune ft30-a
# Held out (seed 2026): large-180 at n = 9 and 15 (200 games), 30 (50) and 60 (20); large-360 is shipped as
# models/fov360-w1, and sweeps/shipped.toml evaluates it.
E() { local out=results/experiments/large-180_$1.json; shift; [ -f "$out" ] || .venv/bin/trainer eval --model "$RUNS/large-180" \
  "$@" --seed 2026 --json "$out" > /dev/null; }
E 30 --sizes 30 --games 50 &
E 60 --sizes 60 --games 20 &
wait
E 9-15 --sizes 9,15 --games 200 --jobs 2
