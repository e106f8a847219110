"""Runtime speed: agents in lockstep with the simulator, one agent per process or grouped in containers.
Prints JSON.

    python benchmarks/bench_runtime.py --model models/fov360-w1            # 15 agents as 15x1, 5x3, 3x5, 1x15
    python benchmarks/bench_runtime.py --model models/fov360-w1 --floor    # ... and the bare floor each round
    python benchmarks/bench_runtime.py --n 60 --groupings 4x15 --rounds 1 --compare --model models/fov360-w1
    python benchmarks/bench_runtime.py --groupings 15x1 --rounds 1         # the old single run
    python benchmarks/bench_runtime.py --groupings 15x1,1x15 --backends torchscript,compiled  # both, side by side

A grouping PxK is P agent processes hosting K agents each (P * K = n). Each round runs every grouping
once, in an order that rotates from round to round, so load that drifts during a run weighs on all
of them alike: compare groupings through `ratio_to_first` (steps/s over the first grouping's in the
same round) more than through absolute figures. With --floor each round also runs
bench_zenoh_floor.py --router --model (n processes, real psi/mu, nothing else). With --backends every
grouping runs on each backend ("15x1/compiled"); agents_model is psi and mu's part of the agents' CPU.

steps_per_s counts game steps over the time spent playing (start-up excluded); p50/p99 are the step
latency (observations out -> every live agent's action in). CPU ms per step: the simulator process
and all agent processes while playing, and the router over the whole launch (start-up included).
RSS: the largest resident memory of all agent processes together, the router and the launcher
(which hosts the simulator), sampled at each game's end. The machine's load average is printed too.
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

import numpy as np

from agentnet.launcher import launch
from agentnet.scenario import parse
from sim.report import provenance

ROOT = Path(__file__).resolve().parents[1]


def stand_in_model() -> Path:
    """A default-size (untrained) model, for the compute cost only."""
    import torch

    from trainer.export import export_model
    from trainer.model import Config, TeamNet

    torch.manual_seed(0)
    return export_model(TeamNet(Config(width=2, fov=180)), Path(tempfile.mkdtemp(prefix="bench-model-")))


def groups(spec: str, n: int) -> list[list[int]]:
    """'3x5' -> [[0..4], [5..9], [10..14]] for n = 15."""
    try:
        p, k = (int(x) for x in spec.lower().split("x"))
    except ValueError:
        raise SystemExit(f"grouping {spec!r}: expected PxK, e.g. 3x5") from None
    if p < 1 or k < 1 or p * k != n:
        raise SystemExit(f"grouping {spec!r}: P x K must be n = {n}")
    return [list(range(j * k, (j + 1) * k)) for j in range(p)]


def run_grouping(model: Path, name: str, args) -> dict:
    """One launch of the candidate `name`: a grouping, or grouping/backend with --backends."""
    spec, _, backend = name.partition("/")
    backend = backend or None
    sc = parse({"model": str(model), "n": args.n, "games": args.games, "seed": args.seed,
                "team": f"bench-{os.getpid()}-{spec}", "link": {"drop": args.drop},
                "processes": groups(spec, args.n), "start_timeout_s": 120.0}, "bench")
    load0 = os.getloadavg()[0]
    t0 = time.monotonic()
    rep = launch(sc, backend=backend)
    wall = time.monotonic() - t0
    comp50 = [a["compute_ms_p50"] for a in rep["agents"].values() if "compute_ms_p50" in a]
    cpu = rep["cpu_ms_per_step"]
    router = 1000 * (rep["router_cpu_s"] or 0) / rep["steps"]
    out = {
        "grouping": spec, "backend": rep["backend"], "steps": rep["steps"], "steps_per_s": round(rep["steps_per_s"], 1),
        "p50_ms": round(rep["p50_ms"], 2), "p99_ms": round(rep["p99_ms"], 2),
        "cpu_ms_per_step": {"simulator": round(cpu["simulator"], 2), "agents": round(cpu["agents"], 2),
                            "agents_model": round(cpu["agents_model"], 2), "router (whole launch)": round(router, 2),
                            "total": round(cpu["simulator"] + cpu["agents"] + router, 2)},
        "rss_mb": {**rep["rss_mb"], "total": round(sum(rep["rss_mb"].values()), 1)},
        "agent_compute_ms_p50": round(float(np.mean(comp50)), 3) if comp50 else None,
        "msgs_sent": rep["msgs_sent"], "deliveries_per_step": round(rep["link"]["offered"] / rep["steps"], 1),
        "drops": rep["drops"], "missing_acts": rep["missing_acts"], "startup_s": round(rep["startup_s"], 2),
        "wall_s": round(wall, 2), "loadavg_1min": [round(load0, 2), round(os.getloadavg()[0], 2)],
        "per_game": [g["policy"] for g in rep["results"][0]["per_game"]],
    }
    if args.compare:
        out["trainer_eval_agreement"] = agreement(model, rep, args, backend)
    return out


def run_floor(model: Path, args) -> dict:
    cmd = [sys.executable, str(ROOT / "benchmarks" / "bench_zenoh_floor.py"), "--router", "--model", str(model),
           "--n", str(args.n), "--steps", str(args.floor_steps)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        return {"error": r.stderr[-500:]}
    f = json.loads(r.stdout)
    return {k: f[k] for k in ("steps_per_s", "p50_ms", "p99_ms", "cpu_ms_per_step")}


def agreement(model: Path, rep: dict, args, backend: str | None = None) -> dict:
    """Per-game captures of the launch against trainer eval's batched psi/mu on the same games (the same
    backend)."""
    from agentnet.model import load_model
    from sim.rollout import rollout
    from trainer.evaluate import team_policy

    m = load_model(model, backend=backend)
    m.prepare(args.n)
    per = rep["results"][0]["per_game"]
    ref = rollout(args.n, args.seed, indices=[g["index"] for g in per], policy=team_policy(m.psi, m.mu), fov=m.fov)
    same = [int(g["policy"]) == int(c) for g, c in zip(per, ref.captures, strict=True)]
    return {"games": len(same), "same_captures": sum(same), "runtime": [g["policy"] for g in per],
            "trainer_eval": ref.captures.tolist()}


def summary(rounds: list[dict], names: list[str]) -> dict:
    def med(xs):
        return round(statistics.median(xs), 2) if xs else None

    out = {}
    for name in names:
        rs = [r[name] for r in rounds if name in r and "steps_per_s" in r[name]]
        out[name] = {
            "steps_per_s": [r["steps_per_s"] for r in rs], "steps_per_s_median": med([r["steps_per_s"] for r in rs]),
            "ratio_to_first_median": med([r["ratio_to_first"] for r in rs if "ratio_to_first" in r]),
            "p50_ms_median": med([r["p50_ms"] for r in rs]), "p99_ms_median": med([r["p99_ms"] for r in rs]),
            "p99_ms": [r["p99_ms"] for r in rs],
            "cpu_ms_per_step_median": med([r["cpu_ms_per_step"]["total"] for r in rs]),
            "agents_cpu_ms_per_step_median": med([r["cpu_ms_per_step"]["agents"] for r in rs]),
            "agents_model_cpu_ms_per_step_median": med([r["cpu_ms_per_step"]["agents_model"] for r in rs]),
            "rss_mb_total_median": med([r["rss_mb"]["total"] for r in rs if "rss_mb" in r]),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=15)
    ap.add_argument("--groupings", default=None, help="comma list of PxK (default for n = 15: 15x1,5x3,3x5,1x15)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--games", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", default=None, help="default: models/fov180-w2, else an untrained stand-in")
    ap.add_argument("--drop", type=float, default=0.0)
    ap.add_argument("--floor", action="store_true", help="also run bench_zenoh_floor.py --router --model each round")
    ap.add_argument("--floor-steps", type=int, default=1000)
    ap.add_argument("--compare", action="store_true",
                    help="also play the same games in-process as trainer eval does and report the agreement")
    ap.add_argument("--backends", default=None,
                    help="comma list of torchscript, compiled, auto: each grouping on each (default: agentnet's)")
    args = ap.parse_args()
    names = (args.groupings or ("15x1,5x3,3x5,1x15" if args.n == 15 else f"{args.n}x1")).split(",")
    for g in names:
        groups(g, args.n)  # a bad grouping fails before anything runs
    if args.backends:
        from agentnet.compiled import BACKENDS

        if bad := [b for b in args.backends.split(",") if b not in BACKENDS]:
            raise SystemExit(f"--backends: {bad[0]!r} is not one of {', '.join(BACKENDS)}")
        names = [f"{g}/{b}" for g in names for b in args.backends.split(",")]
    model = Path(args.model) if args.model else ROOT / "models" / "fov180-w2"
    if not (model / "manifest.json").is_file():
        model = stand_in_model()
    rounds = []
    for r in range(args.rounds):
        order = names[r % len(names):] + names[:r % len(names)]  # rotate, so drifting load hits all alike
        res: dict = {"order": order}
        for g in order:
            res[g] = run_grouping(model, g, args)
        for g in names:
            res[g]["ratio_to_first"] = round(res[g]["steps_per_s"] / res[names[0]]["steps_per_s"], 3)
        if args.floor:
            res["floor"] = run_floor(model, args)
            if "steps_per_s" in res["floor"]:
                for g in names:
                    res[g]["ratio_to_floor"] = round(res[g]["steps_per_s"] / res["floor"]["steps_per_s"], 3)
        rounds.append(res)
        print(json.dumps({"round": r, **{g: {k: res[g][k] for k in ("steps_per_s", "p99_ms", "ratio_to_first")}
                                         for g in names}}), file=sys.stderr, flush=True)
    floor = [r["floor"] for r in rounds if "steps_per_s" in r.get("floor", {})]
    out = {"n": args.n, "games": args.games, "seed": args.seed, "model": str(model), "cpus": os.cpu_count(),
           "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()), "groupings": names,
           "summary": summary(rounds, names), "rounds": rounds}
    if floor:
        out["floor_summary"] = {"steps_per_s": [f["steps_per_s"] for f in floor],
                                "steps_per_s_median": statistics.median(f["steps_per_s"] for f in floor),
                                "p50_ms_median": statistics.median(f["p50_ms"] for f in floor),
                                "p99_ms_median": statistics.median(f["p99_ms"] for f in floor),
                                "agents_cpu_ms_per_step_median":
                                    statistics.median(f["cpu_ms_per_step"]["agents"] for f in floor)}
    print(json.dumps({**out, "provenance": provenance()}, indent=1))


if __name__ == "__main__":
    main()
