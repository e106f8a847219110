"""Real-time capacity: the highest tick rate at which a team keeps up in realtime mode on this machine. Prints JSON.

    python benchmarks/bench_capacity.py                                  # 7x1, 15x1, 3x5, 1x15 and 60 as 4x15
    python benchmarks/bench_capacity.py --teams 7x1 --captures-games 20  # and captures against the rate
    python benchmarks/bench_capacity.py --teams 7x1,1x15 --backends torchscript,compiled  # both, side by side

"Keeps up" means that fewer than 1 % of the awaited actions miss their tick (the report's
missed_action_share). For each team (PxK: P agent processes hosting K agents each), rates are tried from the
lowest up until one fails; then the gap between the last rate that held and the first that failed is halved
twice. Each try is one realtime launch of `--steps` steps (`models/fov180-w2`, realtime, max_age 2). With
several --backends each team is searched on each in turn (the compiled programs are built before the first
try), and "ratio_to_first" is each backend's rate over the first one's.
With --captures-games G, the first team also plays G games at every rate of the ladder, for captures / expert
against the tick rate.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from bench_runtime import ROOT, groups

from agentnet.compiled import BACKENDS
from agentnet.launcher import launch
from agentnet.scenario import parse
from sim.report import provenance

LADDER = [10, 20, 30, 50, 75, 100, 150, 200, 300]


def size(spec: str) -> int:
    p, k = (int(x) for x in spec.split("x"))
    return p * k


def run(model: Path, spec: str, rate: float, games: int, steps: int | None, seed: int,
        backend: str | None = None) -> dict:
    """One realtime launch; `steps` cuts each game short (None: games play to the end)."""
    sc = parse({"model": str(model), "n": size(spec), "games": games, "seed": seed, "mode": "realtime",
                "rate_hz": rate, "max_age": 2, "team": f"cap-{os.getpid()}-{spec}-{rate:g}",
                "processes": groups(spec, size(spec)), "start_timeout_s": 180.0,
                **({"max_steps": steps} if steps else {})}, "capacity")
    rep = launch(sc, backend=backend)
    r = rep["results"][0]
    return {"rate_hz": rate, "backend": rep["backend"], "missed_action_share": round(rep["missed_action_share"], 4),
            "steps_per_s": round(rep["steps_per_s"], 1), "steps": rep["steps"], "ratio": r["ratio"],
            "policy_captures": r["policy_captures"], "expert_captures": r["expert_captures"],
            "cpu_ms_per_step": {k: round(v, 2) for k, v in rep["cpu_ms_per_step"].items()},
            "loadavg_1min": round(os.getloadavg()[0], 2)}


def capacity(model: Path, spec: str, args, backend: str | None = None) -> dict:
    tries = []

    def ok(rate: float) -> bool:
        t = run(model, spec, rate, 1, args.steps, args.seed, backend)
        tries.append(t)
        print(json.dumps({"team": spec, **{k: t[k] for k in ("backend", "rate_hz", "missed_action_share",
                                                              "steps_per_s")}}), file=sys.stderr, flush=True)
        return t["missed_action_share"] < 0.01

    held, failed = None, None
    for rate in LADDER:
        if ok(rate):
            held = rate
        else:
            failed = rate
            break
    if held is not None and failed is not None:
        for _ in range(2):
            mid = round((held + failed) / 2)
            if mid in (held, failed):
                break
            if ok(mid):
                held = mid
            else:
                failed = mid
    return {"team": spec, "n": size(spec), "backend": tries[0]["backend"], "keeps_up_hz": held, "fails_hz": failed,
            "tries": tries}


def searched(model: Path, spec: str, args) -> list[dict]:
    """The team's capacity on each backend in turn, with each one's ratio to the first."""
    out = [capacity(model, spec, args, b) for b in args.backends]
    for c in out:
        c["ratio_to_first"] = (round(c["keeps_up_hz"] / out[0]["keeps_up_hz"], 2)
                               if c["keeps_up_hz"] and out[0]["keeps_up_hz"] else None)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--teams", default="7x1,15x1,3x5,1x15,4x15", help="comma list of PxK")
    ap.add_argument("--steps", type=int, default=300, help="steps per try (one game, cut short)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", default=str(ROOT / "models" / "fov180-w2"))
    ap.add_argument("--captures-games", type=int, default=0, help="games per rate for captures against the rate")
    ap.add_argument("--backends", default=None,
                    help="comma list of torchscript, compiled, auto (default: agentnet's default backend only)")
    args = ap.parse_args()
    args.backends = args.backends.split(",") if args.backends else [None]
    for b in args.backends:
        if b is not None and b not in BACKENDS:
            raise SystemExit(f"--backends: {b!r} is not one of {', '.join(BACKENDS)}")
    teams = args.teams.split(",")
    for t in teams:
        groups(t, size(t))  # a bad team fails before anything runs
    model = Path(args.model)
    out = {"model": str(model), "steps": args.steps, "cpus": os.cpu_count(),
           "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()), "teams": [c for t in teams
                                                                               for c in searched(model, t, args)]}
    if args.captures_games:
        out["captures_vs_rate"] = {"team": teams[0], "games": args.captures_games,
                                   "runs": [run(model, teams[0], r, args.captures_games, None, args.seed,
                                                args.backends[0]) for r in LADDER]}
    print(json.dumps({**out, "provenance": provenance()}, indent=1))


if __name__ == "__main__":
    main()
