"""Cost of one agent's psi + mu call, one thread: each model on each backend (TorchScript, compiled) in the same
run (a relay's psi reads the n messages heard the step before).

    python benchmarks/bench_policy.py [--models models/fov360-w1-deepsets models/fov360-w1] [--n 15]
                                      [--backends torchscript compiled]
    python benchmarks/bench_policy.py --fresh   # untrained networks of each arch and scan core
    python benchmarks/bench_policy.py --n 60 --agents 15   # one container's call: 15 agents of a team of 60

One agent at n vs n (or --agents K of them in one call): it sees n intruders (360 deg) and hears n messages,
its own included. Rounds
alternate between the candidates so a busy machine slows them alike; prints medians and each
candidate's ratio to the first one, as JSON. A compiled candidate's programs are built (or loaded from the
cache) before the timing; a model that cannot run compiled here is timed on TorchScript only, with the reason.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from agentnet.model import ModelError, load_model
from sim.game import initial_states
from sim.observe import observe
from sim.report import provenance


def inputs(n: int, width: int, agents: int = 1, seed: int = 0):
    """The first `agents` defenders of a game's first state, as one call: each sees every intruder and hears n."""
    s = initial_states(n, seed, np.arange(1))
    o = observe(s.phi, s.d_alive, s.p, s.i_alive, 360)
    K = agents
    own = torch.from_numpy(o.own[0, :K].astype(np.float32))  # (K, 2)
    intr = torch.from_numpy(o.intr[0, :K].astype(np.float32))  # (K, M, 2)
    seen = torch.from_numpy(o.intr_mask[0, :K])
    msgs = torch.randint(0, 256, (K, n, width), dtype=torch.uint8)
    return own, intr, seen, msgs, torch.ones(K, n, dtype=torch.bool)


def call_us(m, args, calls: int) -> float:
    own, intr, seen, msgs, mm = args
    t = time.perf_counter()
    with torch.inference_mode():  # as the agents run them
        for _ in range(calls):
            if m.relay:  # it also reads what it heard the step before: as many messages again
                m.psi(own, intr, seen, msgs, mm)
            else:
                m.psi(own, intr, seen)
            m.mu(own, intr, seen, msgs, mm)
    return (time.perf_counter() - t) / calls * 1e6


FRESH = {"deepsets": dict(arch="deepsets"), "bigru-2": dict(arch="scan"),  # the shipped kinds
         "bigru-2-relay-w2": dict(arch="scan", relay=True, width=2)}
# The other scan cores (halves, mingru, context, conv, stride 2) were timed with this script up to commit a30951c.


def fresh_models(out: Path) -> list[Path]:
    """Untrained networks of every scan core at the default sizes (the cost does not depend on the weights)."""
    from trainer.export import export_model
    from trainer.model import Config, TeamNet

    return [export_model(TeamNet(Config(**opts)), out / name) for name, opts in FRESH.items()]


def core(manifest: dict) -> str:
    net = manifest.get("network", {})
    if manifest.get("arch", "deepsets") != "scan":
        return "deepsets"
    relay = " + relay" if manifest.get("relay") else ""
    return f"scan bigru {net.get('scan_layers', 1)}x{net.get('scan_dim', 64)}{relay}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", type=Path, default=[Path("models/fov360-w1-deepsets"),
                                                                Path("models/fov360-w1")])  # the first: the baseline
    ap.add_argument("--fresh", action="store_true", help="time untrained default networks instead")
    ap.add_argument("--n", type=int, default=15)
    ap.add_argument("--agents", type=int, default=1, help="agents per call (a container's batch), at most n")
    ap.add_argument("--calls", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--backends", nargs="+", default=["torchscript", "compiled"], choices=["torchscript", "compiled"])
    a = ap.parse_args()
    torch.set_num_threads(1)
    tmp = tempfile.TemporaryDirectory()
    folders = fresh_models(Path(tmp.name)) if a.fresh else a.models
    paths, models, skipped = [], [], {}
    for p in folders:
        for b in a.backends:
            try:
                m = load_model(p, backend=b)
            except ModelError as e:
                skipped[f"{p} {b}"] = str(e)
                continue
            m.prepare(a.n)
            paths.append(p)
            models.append(m)
    if not 1 <= a.agents <= a.n:
        raise SystemExit(f"--agents must be 1..n ({a.n}), got {a.agents}")
    args = [inputs(a.n, m.width, a.agents) for m in models]
    for m, x in zip(models, args, strict=True):
        call_us(m, x, 20)  # warm-up: TorchScript optimizes on the first calls
    times: list[list[float]] = [[] for _ in models]
    for _ in range(a.rounds):
        for i, (m, x) in enumerate(zip(models, args, strict=True)):
            times[i].append(call_us(m, x, a.calls))
    base = statistics.median(times[0])
    machine = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "cpu_count": os.cpu_count(),
               "loadavg_1m": os.getloadavg()[0], "torch": torch.__version__}
    print(json.dumps({"n": a.n, "agents_per_call": a.agents, "threads": 1, "rounds": a.rounds,
                      "calls_per_round": a.calls, "machine": machine,
                      "results": [
        {"model": p.name if a.fresh else str(p), "backend": m.backend, "arch": m.manifest.get("arch", "deepsets"),
         "core": core(m.manifest),
         "psi_mu_us_median": round(statistics.median(t), 1),
         "min": round(min(t), 1), "max": round(max(t), 1), "ratio_to_first": round(statistics.median(t) / base, 2)}
        for p, m, t in zip(paths, models, times, strict=True)], "not_run": skipped,
        "provenance": provenance()}, indent=2))


if __name__ == "__main__":
    main()
