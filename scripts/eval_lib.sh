# Sourced by the evaluation scripts: `ev PATH ARGS...` runs `trainer eval ARGS` on held-out seed 2026 into
# results/PATH.json (PATH is docs/NAME or experiments/NAME, results/README.md; console table in results/PATH.txt),
# skipping results already written.
T=.venv/bin/trainer
ev() {  # json name, then trainer eval arguments
  local out=results/$1.json; shift
  [ -f "$out" ] || $T eval "$@" --seed 2026 --json "$out" > "${out%.json}.txt"
}
slot() {  # wait until fewer than $JOBS (default 2: the machine has 2 cores) background jobs run
  while [ "$(jobs -rp | wc -l)" -ge "${JOBS:-2}" ]; do wait -n; done
}
