"""trainer eval --jobs: wall time of K worker processes against one, on the same games, as JSON.

    python benchmarks/bench_eval_jobs.py [--model models/fov360-w1] [--n 30] [--games 20] [--jobs 2] [--rounds 1]

Each round runs `trainer eval --jobs 1` and `--jobs K` as whole commands (spawn and imports included), taking
turns (the order flips each round), and checks that both gave the same captures on every game. Reports each
wall time and the ratio jobs K / jobs 1 per round, and their median.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sim.report import provenance

ROOT = Path(__file__).resolve().parents[1]


def run(model: str, n: int, games: int, jobs: int, out: Path) -> float:
    cmd = [sys.executable, "-m", "trainer.cli", "eval", "--model", model, "--sizes", str(n), "--games", str(games),
           "--seed", "2026", "--jobs", str(jobs), "--json", str(out)]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="models/fov360-w1")
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--games", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=1)
    args = ap.parse_args()
    rounds = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            order = (1, args.jobs) if r % 2 == 0 else (args.jobs, 1)
            wall, per = {}, {}
            for k in order:
                out = Path(tmp) / f"r{r}-j{k}.json"
                wall[k] = run(args.model, args.n, args.games, k, out)
                per[k] = [(g["expert"], g["policy"]) for g in json.loads(out.read_text())["results"][0]["per_game"]]
            rounds.append({"order": list(order), "wall_s_jobs1": round(wall[1], 1),
                           f"wall_s_jobs{args.jobs}": round(wall[args.jobs], 1),
                           "ratio": round(wall[args.jobs] / wall[1], 3), "same_games": per[1] == per[args.jobs],
                           "policy_captures": sum(p for _, p in per[1]), "expert_captures": sum(e for e, _ in per[1])})
            print(json.dumps(rounds[-1]), file=sys.stderr, flush=True)
    print(json.dumps({"model": args.model, "n": args.n, "games": args.games, "jobs": args.jobs, "cpus": os.cpu_count(),
                      "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
                      "ratio_median": statistics.median(r["ratio"] for r in rounds), "rounds": rounds,
                      "provenance": provenance()}, indent=1))


if __name__ == "__main__":
    main()
