#!/usr/bin/env bash
# Train the shipped scan models (one core each, all three at once). Resumable: rerun after an interruption
# and each run picks up from its checkpoint; finished runs are skipped. Copy runs/<name>/{psi.pt,mu.pt,
# manifest.json,log.jsonl} into models/<name> to ship them.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/eval_lib.sh
recipe="--arch scan --scan-core bigru --scan-layers 2 --bearing-loss 1.0 --dagger 2 --seed 1"
recipe="$recipe --no-progress"
one() {  # name, extra flags
  [ -f "runs/$1/manifest.json" ] || $T train $recipe $2 --out "runs/$1" > "runs/$1.out" 2>&1
}
mkdir -p runs
# 6,800 steps took about 54 minutes of one core, inside the 60-minute budget. fov180-w2 met its floors at
# 5,000 and ships from that run.
one fov360-w1 "--iters 6800 --probe-every 3400 --fov 360 --width 1" &
one fov180-w2 "--iters 5000 --probe-every 2500 --fov 180 --width 2" &
# fov360-w1-drop30 is for links that drop 30 %: trained at 0.5, it kept more at 30 % drop than trained at 0.3.
one fov360-w1-drop30 "--iters 6800 --probe-every 3400 --fov 360 --width 1 --comm-dropout 0.5" &
wait
