"""trainer eval on the compiled backend against TorchScript: wall time on the same games, as JSON.

    python benchmarks/bench_eval_backends.py [--model models/fov360-w1] [--n 15] [--games 200] [--rounds 1]

The compiled programs for n are built (or loaded from the cache) first, outside the timing. Each round runs
`trainer eval --backend torchscript` and `--backend compiled` as whole commands (imports included), taking
turns (the order flips each round), and counts the games where the two captured differently (float
reassociation can flip a byte or an action, and a game goes another way from there). Reports each wall time,
the ratio compiled / TorchScript per round and their median.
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


def run(model: str, n: int, games: int, backend: str, out: Path) -> float:
    cmd = [sys.executable, "-m", "trainer.cli", "eval", "--model", model, "--sizes", str(n), "--games", str(games),
           "--seed", "2026", "--backend", backend, "--json", str(out)]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="models/fov360-w1")
    ap.add_argument("--n", type=int, default=15)
    ap.add_argument("--games", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=1)
    args = ap.parse_args()
    from agentnet.model import load_model

    load_model(args.model, backend="compiled").prepare(args.n)  # compiled (or from the cache) before any timing
    rounds = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            order = ("torchscript", "compiled") if r % 2 == 0 else ("compiled", "torchscript")
            wall, per = {}, {}
            for b in order:
                out = Path(tmp) / f"r{r}-{b}.json"
                wall[b] = run(args.model, args.n, args.games, b, out)
                per[b] = [(g["expert"], g["policy"]) for g in json.loads(out.read_text())["results"][0]["per_game"]]
            rounds.append({"order": list(order), "wall_s_torchscript": round(wall["torchscript"], 1),
                           "wall_s_compiled": round(wall["compiled"], 1),
                           "ratio": round(wall["compiled"] / wall["torchscript"], 3),
                           "games_that_differ": sum(a != b for a, b in zip(per["torchscript"], per["compiled"],
                                                                           strict=True)),
                           "policy_captures": {b: sum(p for _, p in per[b]) for b in order},
                           "expert_captures": sum(e for e, _ in per["torchscript"])})
            print(json.dumps(rounds[-1]), file=sys.stderr, flush=True)
    print(json.dumps({"model": args.model, "n": args.n, "games": args.games, "cpus": os.cpu_count(),
                      "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
                      "speedup_median": round(1 / statistics.median(r["ratio"] for r in rounds), 2), "rounds": rounds,
                      "provenance": provenance()}, indent=1))


if __name__ == "__main__":
    main()
