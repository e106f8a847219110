#!/usr/bin/env bash
# Captures vs message drop rate, the comm-dropout model beside the plain model of the same width, on
# held-out seed 2026 (n = 3, 6, 9; 100 paired games per size). Resumable: results already written are skipped.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/eval_lib.sh
for p in 0 0.1 0.3 0.5 0.7 0.9; do
  ev docs/drop_fov360-w1_$p --model models/fov360-w1 --sizes 3,6,9 --games 100 --drop $p &
  ev docs/drop_fov360-w1-drop30_$p --model models/fov360-w1-drop30 --sizes 3,6,9 --games 100 --drop $p &
  wait
done
