"""Runtime speed: N agent processes + the simulator in lockstep on this machine. Prints JSON.

    python benchmarks/bench_runtime.py                 # 15 agents, 3 games, models/fov180-w2 or a stand-in
    python benchmarks/bench_runtime.py --n 7 --games 5 --model models/fov360-w1

steps_per_s counts game steps over the time spent playing (start-up excluded); p50/p99 are the
step latency (observations out -> every live agent's action in). The machine's load average is
printed too: other work on the same cores moves these figures a lot.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from agentnet.launcher import launch
from agentnet.scenario import parse

ROOT = Path(__file__).resolve().parents[1]


def stand_in_model() -> Path:
    """A default-size (untrained) model, for the compute cost only."""
    import torch

    from trainer.export import export_model
    from trainer.model import Config, TeamNet

    torch.manual_seed(0)
    return export_model(TeamNet(Config(width=2, fov=180)), Path(tempfile.mkdtemp(prefix="bench-model-")))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=15)
    ap.add_argument("--games", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", default=None, help="default: models/fov180-w2, else an untrained stand-in")
    ap.add_argument("--drop", type=float, default=0.0)
    ap.add_argument("--compare", action="store_true",
                    help="also play the same games in-process as trainer eval does and report the agreement")
    args = ap.parse_args()
    model = Path(args.model) if args.model else ROOT / "models" / "fov180-w2"
    if not (model / "manifest.json").is_file():
        model = stand_in_model()
    sc = parse({"model": str(model), "n": args.n, "games": args.games, "seed": args.seed,
                "team": f"bench-{os.getpid()}", "link": {"drop": args.drop}}, "bench")
    load0 = os.getloadavg()
    t0 = time.monotonic()
    rep = launch(sc)
    wall = time.monotonic() - t0
    comp50 = [a["compute_ms_p50"] for a in rep["agents"].values() if "compute_ms_p50" in a]
    comp99 = [a["compute_ms_p99"] for a in rep["agents"].values() if "compute_ms_p99" in a]
    out = {
        "n": args.n, "games": args.games, "model": str(model), "steps": rep["steps"],
        "steps_per_s": round(rep["steps_per_s"], 1), "p50_ms": round(rep["p50_ms"], 2),
        "p99_ms": round(rep["p99_ms"], 2), "width": rep["width"], "bytes_per_msg": rep["bytes_per_msg"],
        "msgs_sent": rep["msgs_sent"], "msgs_delivered": rep["msgs_delivered"],
        "deliveries_per_step": round(rep["link"]["offered"] / rep["steps"], 1),
        "agent_compute_ms_p50": round(float(np.mean(comp50)), 3) if comp50 else None,
        "agent_compute_ms_p99": round(float(np.mean(comp99)), 3) if comp99 else None,
        "cpu_ms_per_step": {**{k: round(v, 2) for k, v in rep["cpu_ms_per_step"].items()},
                            "router (whole launch)": round(1000 * (rep["router_cpu_s"] or 0) / rep["steps"], 2)},
        "drops": rep["drops"], "missing_acts": rep["missing_acts"], "startup_s": round(rep["startup_s"], 2),
        "wall_s": round(wall, 2), "cpus": os.cpu_count(), "loadavg_before": [round(x, 2) for x in load0],
        "loadavg_after": [round(x, 2) for x in os.getloadavg()],
    }
    if args.compare:
        out["trainer_eval_agreement"] = agreement(model, rep, args)
    print(json.dumps(out, indent=1))


def agreement(model: Path, rep: dict, args) -> dict:
    """Per-game captures of the launch against trainer eval's batched psi/mu on the same games."""
    from agentnet.model import load_model
    from sim.rollout import rollout
    from trainer.evaluate import team_policy

    m = load_model(model)
    per = rep["results"][0]["per_game"]
    ref = rollout(args.n, args.seed, indices=[g["index"] for g in per], policy=team_policy(m.psi, m.mu), fov=m.fov)
    same = [int(g["policy"]) == int(c) for g, c in zip(per, ref.captures, strict=True)]
    return {"games": len(same), "same_captures": sum(same), "fraction": sum(same) / len(same),
            "runtime_mean": float(np.mean([g["policy"] for g in per])), "eval_mean": float(ref.captures.mean())}


if __name__ == "__main__":
    main()
