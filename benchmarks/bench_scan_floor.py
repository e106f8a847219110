"""How fast could a scan model's mu get on this CPU: its multiply-adds at torch's best GEMM rate, one thread.

In one run: the TorchScript mu's time and multiply-adds, against the fastest rate torch multiplies matrices here.

    python benchmarks/bench_scan_floor.py [--model models/fov360-w1] [--cases 15x1 15x15 15x600 60x15 128x32]

A case NxK is K agents of a team of N in one call (a container's batch, or trainer eval's every game at once); each
sees N intruders (360 deg) and hears N messages, so its scan runs 2N + 1 items. mu's multiply-adds: the BiGRU's
from its shapes, and its linear layers' (aten.addmm) counted by torch.utils.flop_counter (which splits the GRU
kernel's products differently at each batch size). The GEMM rate is the best of the products a GRU step makes,
(K, in) x (in, 3d), its input projection over all items, and a 1024 x 1024 square. peak_floor is mu's
multiply-adds at that rate, as a share of today's call: a backend that computes the same arithmetic with torch's
matrix kernels cannot go below it. Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import torch
from bench_policy import inputs
from torch.utils.flop_counter import FlopCounterMode

from agentnet.model import load_model
from sim.report import provenance


def median_s(f, reps: int) -> float:
    f()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def batch(n: int, width: int, k: int):
    """K agents of an n-team: the n defenders' rows repeated (the cost does not depend on which agent a row is)."""
    rows = inputs(n, width, n)
    reps = -(-k // n)
    return [x.repeat(reps, *([1] * (x.dim() - 1)))[:k] for x in rows]


def case(m, n: int, k: int, reps: int) -> dict:
    d, layers = m.manifest["network"]["scan_dim"], m.manifest["network"]["scan_layers"]
    own, intr, seen, msgs, mm = batch(n, m.width, k)
    mu = m.mu
    with torch.inference_mode():
        t_mu = median_s(lambda: mu(own, intr, seen, msgs, mm), reps)
        with FlopCounterMode(display=False) as fc:
            mu(own, intr, seen, msgs, mm)
        linear_mac = sum(v for op, v in fc.get_flop_counts()["Global"].items() if str(op) == "aten.addmm") / 2
    T = 2 * n + 1
    shapes = [(k, d, 3 * d), (k, 2 * d, 3 * d), (k * T, d, 3 * d), (k * T, 2 * d, 3 * d), (1024, 1024, 1024)]
    rates = {}
    for rows, n_in, n_out in shapes:
        x, w = torch.randn(rows, n_in), torch.randn(n_in, n_out)
        rates[f"{rows}x{n_in}x{n_out}"] = rows * n_in * n_out / median_s(lambda x=x, w=w: x @ w, max(reps, 30)) / 1e9
    gru_mac = k * T * 2 * sum(3 * d * ((d if i == 0 else 2 * d) + d) for i in range(layers))
    mac = gru_mac + linear_mac
    best = max(rates.values())
    return {"n": n, "agents": k, "items": T, "mu_ms": round(t_mu * 1e3, 3), "mac_per_agent_M": round(mac / k / 1e6, 2),
            "bigru_mac_share": round(gru_mac / mac, 3), "mu_gmac_s": round(mac / t_mu / 1e9, 1),
            "gemm_gmac_s": {s: round(r, 1) for s, r in rates.items()}, "gemm_best_gmac_s": round(best, 1),
            "peak_floor": round(mac / 1e9 / best / t_mu, 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=Path("models/fov360-w1"))
    ap.add_argument("--cases", nargs="+", default=["15x1", "15x15", "15x600", "60x15", "128x32"],
                    help="NxK: K agents of a team of N in one call")
    ap.add_argument("--reps", type=int, default=7)
    a = ap.parse_args()
    torch.set_num_threads(1)
    m = load_model(a.model, backend="torchscript")
    if m.manifest.get("arch") != "scan":
        raise SystemExit(f"{a.model}: not a scan model")
    cases = []
    for c in a.cases:
        try:
            n, k = (int(v) for v in c.split("x"))
        except ValueError:
            raise SystemExit(f"--cases: {c!r} is not NxK (e.g. 15x600)") from None
        if n < 1 or k < 1:
            raise SystemExit(f"--cases: {c!r} needs N >= 1 and K >= 1")
        m.prepare(n)
        cases.append(case(m, n, k, a.reps))
        print(json.dumps(cases[-1]), flush=True, file=sys.stderr)
    machine = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "cpu_count": os.cpu_count(),
               "loadavg_1m": os.getloadavg()[0], "torch": torch.__version__}
    print(json.dumps({"model": str(a.model), "threads": 1, "machine": machine, "cases": cases,
                      "provenance": provenance()}, indent=2))


if __name__ == "__main__":
    main()
