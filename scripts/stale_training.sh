#!/usr/bin/env bash
# Training on stale messages, against its twin. Both fine-tune the shipped fov360-w1 for 2,000 steps with the
# same recipe (--init, lr 3e-4, 2 DAgger rounds, the first at step 0, seed 3); the stale one also plays its DAgger
# games and reads its teammates' messages with 0-200 ms of latency (+-10 ms jitter) at 20 ms ticks, up to 10 ticks
# old. Then both are evaluated as sweeps/latency.toml evaluates the shipped models: n = 9 and 15, 200 paired
# games per point on held-out seed 2026, latency 0, 100 and 200 ms (0, 5 and 10 ticks), no jitter. Resumable:
# training resumes from its checkpoint and results already written are skipped. RUNS (default ~/runs) holds the
# training runs. A third run, stale-nobear, drops the bearing loss as well (--bearing-loss 0), so that the message
# is free to carry more than the sender's bearing of the moment.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/eval_lib.sh
RUNS=${RUNS:-$HOME/runs}
FT=(--fov 360 --width 1 --init models/fov360-w1 --iters 2000 --lr 3e-4 --dagger 2 --probe-every 0 --seed 3
    --no-progress)
train() {  # run name, extra options
  local out=$RUNS/ft-$1; shift
  [ -f "$out/manifest.json" ] && [ "$(.venv/bin/python -c "import json,sys; t=json.load(open(sys.argv[1]))['training']; \
print(t['iters'] == t['iters_planned'])" "$out/manifest.json")" = True ] || .venv/bin/trainer train "${FT[@]}" "$@" --out "$out"
}
train twin &
train stale --latency-ms 0-200 --jitter-ms 10 &
wait
train stale-nobear --latency-ms 0-200 --jitter-ms 10 --bearing-loss 0
for L in 0 100 200; do
  for m in twin stale stale-nobear; do
    slot; ev "docs/stale_${m}_$L" --model "$RUNS/ft-$m" --sizes 9,15 --games 200 --latency-ms "$L" --tick-ms 20 \
      --max-age 10 &
  done
done
wait
