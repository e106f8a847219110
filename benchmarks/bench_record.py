"""What recording costs: the same lockstep launch with and without --record, taking turns. Prints JSON.

    python benchmarks/bench_record.py                          # 15 agents, one per process, 3 rounds
    python benchmarks/bench_record.py --grouping 3x5 --drop 0.3

Each round runs the launch once plain and once recorded (a rosbag2 in a temp folder), in an order that
alternates from round to round, so load that drifts during the run weighs on both alike. Compare through
`ratio` (recorded steps/s over plain steps/s in the same round) and its median. The bag's size, message
count and the recorder thread's own time are reported beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from bench_runtime import ROOT, groups, stand_in_model

from agentnet.launcher import launch
from agentnet.scenario import parse
from sim.report import provenance


def run(model: Path, args, record: bool) -> dict:
    sc = parse({"model": str(model), "n": args.n, "games": args.games, "seed": args.seed,
                "team": f"benchrec-{os.getpid()}-{int(record)}", "link": {"drop": args.drop},
                "processes": groups(args.grouping, args.n), "start_timeout_s": 120.0}, "bench")
    tmp = Path(tempfile.mkdtemp(prefix="bench-record-"))
    try:
        rep = launch(sc, bags=tmp / "bag" if record else None)
        cpu = rep["cpu_ms_per_step"]
        out = {"steps": rep["steps"], "steps_per_s": round(rep["steps_per_s"], 1), "p99_ms": round(rep["p99_ms"], 2),
               "cpu_ms_per_step": {"simulator": round(cpu["simulator"], 2), "agents": round(cpu["agents"], 2)},
               "per_game": [g["policy"] for g in rep["results"][0]["per_game"]]}
        if record:
            bag = rep["bag"]
            size = sum(f.stat().st_size for f in (tmp / "bag").glob("*.mcap"))
            out["bag"] = {"files": bag["files"], "messages": bag["messages"], "mb": round(size / 2**20, 2),
                          "writer_ms_per_step": round(1000 * bag["writer_s"] / rep["steps"], 3),
                          "error": bag["error"]}
        return out
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=15)
    ap.add_argument("--grouping", default=None, help="PxK agent processes (default: n x 1, one agent per process)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--games", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--drop", type=float, default=0.3)
    ap.add_argument("--model", default=None, help="default: models/fov180-w2, else an untrained stand-in")
    args = ap.parse_args()
    args.grouping = args.grouping or f"{args.n}x1"
    groups(args.grouping, args.n)  # a bad grouping fails before anything runs
    model = Path(args.model) if args.model else ROOT / "models" / "fov180-w2"
    if not (model / "manifest.json").is_file():
        model = stand_in_model()
    rounds = []
    for r in range(args.rounds):
        order = [False, True] if r % 2 == 0 else [True, False]
        res = {("recorded" if rec else "plain"): run(model, args, rec) for rec in order}
        res["order"] = ["recorded" if rec else "plain" for rec in order]
        res["ratio"] = round(res["recorded"]["steps_per_s"] / res["plain"]["steps_per_s"], 3)
        assert res["recorded"]["per_game"] == res["plain"]["per_game"], "recording changed the games"
        rounds.append(res)
        print(json.dumps({"round": r, "plain": res["plain"]["steps_per_s"],
                          "recorded": res["recorded"]["steps_per_s"], "ratio": res["ratio"]}), file=sys.stderr,
              flush=True)

    def med(key, sub):
        return statistics.median(r[sub][key] for r in rounds)

    out = {"n": args.n, "grouping": args.grouping, "games": args.games, "seed": args.seed, "drop": args.drop,
           "model": str(model), "cpus": os.cpu_count(), "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
           "summary": {"ratio": [r["ratio"] for r in rounds],
                       "ratio_median": statistics.median(r["ratio"] for r in rounds),
                       "plain_steps_per_s_median": med("steps_per_s", "plain"),
                       "recorded_steps_per_s_median": med("steps_per_s", "recorded"),
                       "writer_ms_per_step_median": statistics.median(r["recorded"]["bag"]["writer_ms_per_step"]
                                                                      for r in rounds),
                       "bag_mb_median": statistics.median(r["recorded"]["bag"]["mb"] for r in rounds)},
           "rounds": rounds}
    print(json.dumps({**out, "provenance": provenance()}, indent=1))


if __name__ == "__main__":
    main()
