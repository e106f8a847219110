#!/usr/bin/env bash
# The scan steps of the ablation, as per-step agreement with the expert on held-out random placements
# (scripts/fit_ceiling.py: 360 deg, teams of 1..9, random states only, seed 5; agreement on seed 999),
# 1,000 steps each, with the shipped scan core (two bidirectional GRU layers of 64). Resumable: finished
# variants are skipped. Two at a time.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/eval_lib.sh
core="--scan-layers 2"
fit() {  # variant, extra flags
  [ -f "results/docs/fit_$1.json" ] || .venv/bin/python scripts/fit_ceiling.py "$1" --steps 1000 $2 \
    --json "results/docs/fit_$1.json" > "results/docs/fit_$1.txt"
}
slot; fit learned "" &
slot; fit scan-exact "$core" &
slot; fit scan-unshaped "$core" &
slot; fit scan "$core" &
wait
