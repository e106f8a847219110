"""What security costs: the same launch on plain TCP and secured (TLS with mutual authentication,
user/password, the router's ACL: `agentnet launch --secure`). Prints JSON.

    python benchmarks/bench_secure.py                                    # 7 agents, models/fov180-w2, 3 rounds
    python benchmarks/bench_secure.py --n 5 --games 2 --rounds 5 --json results/benchmarks/bench_secure.json

Each round runs both, in an order that alternates from round to round, so load that drifts during a
run weighs on both alike. Per mode: steps/s (game steps over the time spent playing), p50/p99 step
latency, and CPU ms per step of the simulator, the agents and the router (the router over the whole
launch, start-up included). The summary gives medians over rounds and the secured/plain ratios, both
of the medians and as the median of each round's ratio. Both modes must play the same games.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

from agentnet import secure
from agentnet.launcher import launch
from agentnet.scenario import parse
from sim.report import provenance

ROOT = Path(__file__).resolve().parents[1]
MODES = ("plain", "secure")


def run_once(model: Path, team: str, folder: Path | None, args) -> dict:
    sc = parse({"model": str(model), "n": args.n, "games": args.games, "seed": args.seed, "team": team,
                "start_timeout_s": 120.0}, "bench-secure")
    load0 = os.getloadavg()[0]
    rep = launch(sc, secure=folder)
    cpu = rep["cpu_ms_per_step"]
    router = 1000 * (rep["router_cpu_s"] or 0) / rep["steps"]
    return {"steps": rep["steps"], "steps_per_s": round(rep["steps_per_s"], 1), "p50_ms": round(rep["p50_ms"], 2),
            "p99_ms": round(rep["p99_ms"], 2),
            "cpu_ms_per_step": {"simulator": round(cpu["simulator"], 2), "agents": round(cpu["agents"], 2),
                                "router": round(router, 2),
                                "total": round(cpu["simulator"] + cpu["agents"] + router, 2)},
            "per_game": [g["policy"] for g in rep["results"][0]["per_game"]], "drops": rep["drops"],
            "loadavg_1min": [round(load0, 2), round(os.getloadavg()[0], 2)], "wall_s": rep["wall_s"]}


def summarize(rounds: list[dict]) -> dict:
    def med(xs):
        return round(statistics.median(xs), 3)

    keys = {"steps_per_s": lambda r: r["steps_per_s"], "p50_ms": lambda r: r["p50_ms"],
            "p99_ms": lambda r: r["p99_ms"], "cpu_ms_per_step": lambda r: r["cpu_ms_per_step"]["total"],
            "router_cpu_ms_per_step": lambda r: r["cpu_ms_per_step"]["router"],
            "agents_cpu_ms_per_step": lambda r: r["cpu_ms_per_step"]["agents"]}
    out: dict = {m: {f"{k}_median": med([get(r[m]) for r in rounds]) for k, get in keys.items()} for m in MODES}
    out["ratio_secure_to_plain"] = {
        k: {"of_medians": round(out["secure"][f"{k}_median"] / out["plain"][f"{k}_median"], 3),
            "median_of_rounds": med([get(r["secure"]) / get(r["plain"]) for r in rounds])}
        for k, get in keys.items() if k != "router_cpu_ms_per_step"}
    out["same_games"] = all(r["plain"]["per_game"] == r["secure"]["per_game"] for r in rounds)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=7)
    ap.add_argument("--games", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--model", default=str(ROOT / "models" / "fov180-w2"))
    ap.add_argument("--json", default=None, help="also write the result here")
    args = ap.parse_args()
    model = Path(args.model)
    team = f"bench-secure-{os.getpid()}"
    folder = Path(tempfile.mkdtemp(prefix="bench-secure-")) / "team"
    secure.init(folder, team, args.n)
    rounds = []
    for r in range(args.rounds):
        order = MODES if r % 2 == 0 else MODES[::-1]
        res: dict = {"order": list(order)}
        for m in order:
            res[m] = run_once(model, team, folder if m == "secure" else None, args)
        rounds.append(res)
        print(json.dumps({"round": r, **{m: {k: res[m][k] for k in ("steps_per_s", "p99_ms")} for m in MODES}}),
              file=sys.stderr, flush=True)
    out = {"n": args.n, "games": args.games, "seed": args.seed, "model": str(model), "cpus": os.cpu_count(),
           "machine": f"{platform.machine()} {platform.system()} {platform.release()}",
           "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
           "command": "python benchmarks/bench_secure.py " + " ".join(sys.argv[1:]),
           "summary": summarize(rounds), "rounds": rounds, "provenance": provenance()}
    text = json.dumps(out, indent=1)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
