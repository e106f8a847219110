"""Speed of the sim package; prints JSON.

(a) expert labels per second on random 9 vs 9 states: the batched sim.expert.expert_actions
    (chunks of --chunk states) next to a straightforward per-state loop (sim.oneonone.solve,
    the cost -(C + eps - V) on win edges, scipy.optimize.linear_sum_assignment, heading + chase), in the
    same run, with the median over --repeats;
(b) game steps per second of batched 9 vs 9 expert games (sim.rollout.rollout).

    .venv/bin/python benchmarks/bench_sim.py [--states 20000] [--chunk 4096] [--repeats 5] [--games 200]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import numpy as np
import scipy
from scipy.optimize import linear_sum_assignment

from sim.expert import expert_actions
from sim.oneonone import EPS, chase, heading, solve
from sim.rollout import HOLD_TOL, rollout


def random_states(rng: np.random.Generator, B: int, N: int, M: int) -> tuple[np.ndarray, np.ndarray]:
    phi = rng.uniform(0, 2 * np.pi, (B, N))
    theta = rng.uniform(0, 2 * np.pi, (B, M))
    r = rng.uniform(1.05, 3.0, (B, M))
    return phi, np.stack([r * np.cos(theta), r * np.sin(theta)], -1)


def batched_labels(phi: np.ndarray, p: np.ndarray, chunk: int) -> np.ndarray:
    out = np.empty(phi.shape, np.int64)
    for i in range(0, len(phi), chunk):
        out[i:i + chunk] = expert_actions(phi[i:i + chunk], p[i:i + chunk], hold_tol=HOLD_TOL)[0]
    return out


def loop_labels(phi: np.ndarray, p: np.ndarray) -> np.ndarray:
    """One state at a time: what a direct implementation with scipy would do."""
    out = np.zeros(phi.shape, np.int64)
    K = max(phi.shape[1], p.shape[1])
    for b in range(len(phi)):
        f = phi[b]
        V, _ = solve(f[:, None], p[b][None, :, :])  # (N, M)
        win = V < EPS
        margin = np.where(win, EPS - V, 0.0)
        big = 1.0 + K * margin.max()
        rows, cols = linear_sum_assignment(np.where(win, -(big + margin), 0.0))
        ok = win[rows, cols]
        rows, cols = rows[ok], cols[ok]
        out[b, rows] = chase(f[rows], heading(f[rows], p[b][cols]), HOLD_TOL)
    return out


def timed(fn, repeats: int) -> tuple[float, list[float], object]:
    times, res = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times, res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--states", type=int, default=20000, help="random 9 vs 9 states to label")
    ap.add_argument("--chunk", type=int, default=4096, help="states per batched call")
    ap.add_argument("--repeats", type=int, default=5, help="repeats; medians are reported")
    ap.add_argument("--games", type=int, default=200, help="9 vs 9 expert games for the rollout benchmark")
    ap.add_argument("--rollout-repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if min(args.states, args.chunk, args.repeats, args.games, args.rollout_repeats) < 1:
        ap.error("all counts must be >= 1")

    load0 = os.getloadavg()[0]  # the machine may be shared: report how busy it was
    phi, p = random_states(np.random.default_rng(args.seed), args.states, 9, 9)
    batched_labels(phi[:256], p[:256], args.chunk)  # warm up
    tb, tbs, lab_b = timed(lambda: batched_labels(phi, p, args.chunk), args.repeats)
    tl, tls, lab_l = timed(lambda: loop_labels(phi, p), args.repeats)
    # Exact ties between matchings could in principle pick different but equally good actions.
    agree = float((lab_b == lab_l).all(1).mean())

    rollout(9, args.seed, games=4)  # warm up
    tr, trs, res = timed(lambda: rollout(9, args.seed, games=args.games), args.rollout_repeats)
    game_steps = int(res.steps.sum())
    batch_steps = int(res.steps.max())

    print(json.dumps({
        "command": "python benchmarks/bench_sim.py " + " ".join(
            f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items()),
        "machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(),
                    "numpy": np.__version__, "scipy": scipy.__version__,
                    "loadavg_1m_start_end": [round(load0, 2), round(os.getloadavg()[0], 2)]},
        "expert_labels_9v9": {
            "states": args.states, "chunk": args.chunk, "repeats": args.repeats,
            # A label is one defender's action; a 9 vs 9 state carries nine.
            "batched_states_per_s": round(args.states / tb),
            "loop_states_per_s": round(args.states / tl),
            "batched_defender_labels_per_s": round(9 * args.states / tb),
            "loop_defender_labels_per_s": round(9 * args.states / tl),
            "batched_us_per_state": round(1e6 * tb / args.states, 2),
            "loop_us_per_state": round(1e6 * tl / args.states, 2),
            "speedup": round(tl / tb, 2),
            "batched_s": [round(t, 3) for t in tbs], "loop_s": [round(t, 3) for t in tls],
            "states_with_identical_actions": agree,
        },
        "rollout_9v9_expert": {
            "games": args.games, "repeats": args.rollout_repeats, "seconds": round(tr, 3),
            "game_steps": game_steps, "batch_steps": batch_steps,
            "game_steps_per_s": round(game_steps / tr), "batch_steps_per_s": round(batch_steps / tr, 1),
            "seconds_all": [round(t, 3) for t in trs], "mean_captures": float(res.captures.mean()),
        },
    }, indent=1))


if __name__ == "__main__":
    main()
