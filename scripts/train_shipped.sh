#!/usr/bin/env bash
# Train the shipped scan models (one core each, three at once, then two). Resumable: rerun after an interruption
# and each run picks up from its checkpoint; finished runs are skipped. Copy runs/<name>/{psi.pt,mu.pt,
# manifest.json,log.jsonl} into models/<name> to ship them.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/eval_lib.sh
# The recipe is the defaults of `trainer train` (arch scan, two bidirectional GRU layers, bearing loss 1.0,
# 2 DAgger rounds, seed 1, 6,800 steps, a probe every 3,400): each model adds its field of view and width.
one() {  # name, extra flags
  [ -f "runs/$1/manifest.json" ] || $T train $2 --no-progress --out "runs/$1" > "runs/$1.out" 2>&1
}
mkdir -p runs
# 6,800 steps took about 54 minutes of one core, inside the 60-minute budget. fov180-w2 met its floors at
# 5,000 and ships from that run.
one fov360-w1 "--fov 360 --width 1" &
one fov180-w2 "--fov 180 --width 2 --iters 5000 --probe-every 2500" &
# fov360-w1-drop30 is for links that drop 30 %: trained at 0.5, it kept more at 30 % drop than trained at 0.3.
one fov360-w1-drop30 "--fov 360 --width 1 --comm-dropout 0.5" &
wait
# Under a radio (docs/radio.md), each trained across disc ranges 0.3 to 2.0, 4,000 steps to stay inside the
# 60-minute budget: the one-hop twin of fov360-w1, and the relay (w = 2: one byte for the sender's bearing,
# which the scan sorts by, one for news relayed from beyond the radio's reach).
one fov360-w1-radio "--fov 360 --width 1 --radio disc:0.3-2.0 --iters 4000 --probe-every 2000" &
one fov360-w2-relay "--fov 360 --width 2 --relay --radio disc:0.3-2.0 --iters 4000 --probe-every 2000" &
wait
# The relay that ships, fov360-w3-relay (docs/radio.md, "The shipped relay"): 3 bytes, its own angle and the angles
# of the farthest teammates it heard on each side (fixed, --relay-items); only mu learns, 2,000 steps from
# fov360-w1 as of commit b5d7def (before its fine-tune on larger teams), 84 CPU minutes with those 54. It is row
# (b)'s run b2000 of the relays' calibration: `ROWS=b scripts/relay_calibration.sh`, then copy
# ~/runs/relay/b2000/{psi.pt,mu.pt,manifest.json,log.jsonl} into models/fov360-w3-relay.
