"""Speed of the sim package; prints JSON.

(a) the matching alone, on --states random 9 vs 9 states: one sim.expert.assign call (it chunks
    itself) next to a plain per-state loop (the closed-form value matrix sim.oneonone.pair_values,
    the cost -(C + eps - V) on win edges, scipy.optimize.linear_sum_assignment; no heading) and next
    to the previous solver (tests/expert_reference.py: the same arithmetic, written plainly) in one
    call and in caller-side chunks of --chunk states;
(b) expert labels (actions) on the same states: one sim.expert.expert_actions call next to a
    straightforward per-state loop (sim.oneonone.solve, linear_sum_assignment, heading + chase);
(c) game steps per second of batched 9 vs 9 expert games (sim.rollout.rollout).
The machine may be shared: within (a) and (b) the contenders take turns, repeat after repeat, and
medians over --repeats are reported, of wall time and of this process's CPU time.

    .venv/bin/python benchmarks/bench_sim.py [--states 20000] [--chunk 4096] [--repeats 5] [--games 200]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import scipy
from scipy.optimize import linear_sum_assignment

from sim.expert import assign, expert_actions
from sim.oneonone import EPS, chase, heading, pair_values, solve
from sim.report import provenance
from sim.rollout import HOLD_TOL, rollout

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import expert_reference  # noqa: E402  (the previous solver, kept as the tests' tie-for-tie reference)


def random_states(rng: np.random.Generator, B: int, N: int, M: int) -> tuple[np.ndarray, np.ndarray]:
    phi = rng.uniform(0, 2 * np.pi, (B, N))
    theta = rng.uniform(0, 2 * np.pi, (B, M))
    r = rng.uniform(1.05, 3.0, (B, M))
    return phi, np.stack([r * np.cos(theta), r * np.sin(theta)], -1)


def reference_chunked(phi: np.ndarray, p: np.ndarray, chunk: int) -> np.ndarray:
    """The previous solver fed --chunk states per call (its best use; C then comes from each chunk)."""
    return np.concatenate([expert_reference.assign(phi[i:i + chunk], p[i:i + chunk])
                           for i in range(0, len(phi), chunk)])


def loop_assign(phi: np.ndarray, p: np.ndarray) -> np.ndarray:
    """One state at a time, the matching only: closed-form values, then scipy's assignment."""
    out = np.full(phi.shape, -1, np.int64)
    K = max(phi.shape[1], p.shape[1])
    for b in range(len(phi)):
        V = pair_values(phi[b], p[b])  # (N, M)
        win = V < EPS
        margin = np.where(win, EPS - V, 0.0)
        big = 1.0 + K * margin.max()
        rows, cols = linear_sum_assignment(np.where(win, -(big + margin), 0.0))
        ok = win[rows, cols]
        out[b, rows[ok]] = cols[ok]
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


def race(fns: dict[str, Callable[[], object]], repeats: int) -> tuple[dict, dict]:
    """Each contender once per repeat, in turn, so a busy machine slows them alike.
    -> ({name: {wall_s: [...], cpu_s: [...]}}, {name: last result})."""
    times = {k: {"wall_s": [], "cpu_s": []} for k in fns}
    out = {}
    for _ in range(repeats):
        for k, fn in fns.items():
            w0, c0 = time.perf_counter(), time.process_time()
            out[k] = fn()
            times[k]["cpu_s"].append(time.process_time() - c0)
            times[k]["wall_s"].append(time.perf_counter() - w0)
    return times, out


def summary(times: dict, states: int, base: str) -> dict:
    """Medians (us/state, states/s) per contender, and each one's median time over `base`'s."""
    med = {k: {m: statistics.median(v) for m, v in t.items()} for k, t in times.items()}
    res = {}
    for k, t in times.items():
        res[k] = {"us_per_state": round(1e6 * med[k]["wall_s"] / states, 2),
                  "cpu_us_per_state": round(1e6 * med[k]["cpu_s"] / states, 2),
                  "states_per_s": round(states / med[k]["wall_s"]),
                  f"time_over_{base}": round(med[k]["wall_s"] / med[base]["wall_s"], 2),
                  f"cpu_time_over_{base}": round(med[k]["cpu_s"] / med[base]["cpu_s"], 2),
                  "wall_s": [round(x, 3) for x in t["wall_s"]], "cpu_s": [round(x, 3) for x in t["cpu_s"]]}
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--states", type=int, default=20000, help="random 9 vs 9 states to label")
    ap.add_argument("--chunk", type=int, default=4096, help="states per call to the previous solver, fed in chunks")
    ap.add_argument("--repeats", type=int, default=5, help="repeats; medians are reported")
    ap.add_argument("--games", type=int, default=200, help="9 vs 9 expert games for the rollout benchmark")
    ap.add_argument("--rollout-repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if min(args.states, args.chunk, args.repeats, args.games, args.rollout_repeats) < 1:
        ap.error("all counts must be >= 1")

    load0 = os.getloadavg()[0]  # the machine may be shared: report how busy it was
    phi, p = random_states(np.random.default_rng(args.seed), args.states, 9, 9)
    assign(phi[:256], p[:256]), expert_actions(phi[:256], p[:256])  # warm up
    at, ar = race({"assign": lambda: assign(phi, p),
                   "plain_loop": lambda: loop_assign(phi, p),
                   "previous_one_call": lambda: expert_reference.assign(phi, p),
                   f"previous_chunks_{args.chunk}": lambda: reference_chunked(phi, p, args.chunk)}, args.repeats)
    a_sum = summary(at, args.states, "assign")
    # Exactly tied optima are common (see sim.expert), so other solvers pick other, equally good
    # matchings; the previous solver in one call must agree on every state.
    for k, lab in ar.items():
        a_sum[k]["states_with_identical_matching"] = float((lab == ar["assign"]).all(1).mean())
    lt, lr = race({"expert_actions": lambda: expert_actions(phi, p, hold_tol=HOLD_TOL)[0],
                   "loop": lambda: loop_labels(phi, p)}, args.repeats)
    l_sum = summary(lt, args.states, "expert_actions")
    l_sum["loop"]["states_with_identical_actions"] = float((lr["loop"] == lr["expert_actions"]).all(1).mean())

    rollout(9, args.seed, games=4)  # warm up
    tr, trs, res = timed(lambda: rollout(9, args.seed, games=args.games), args.rollout_repeats)
    game_steps = int(res.steps.sum())
    batch_steps = int(res.steps.max())

    print(json.dumps({
        "provenance": provenance(),
        "command": "python benchmarks/bench_sim.py " + " ".join(
            f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items()),
        "machine": {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                    "cpu_count": os.cpu_count(), "python": platform.python_version(),
                    "numpy": np.__version__, "scipy": scipy.__version__,
                    "loadavg_1m_start_end": [round(load0, 2), round(os.getloadavg()[0], 2)]},
        # A label is one defender's: a 9 vs 9 state carries nine.
        "assign_9v9": {"states": args.states, "repeats": args.repeats, **a_sum,
                       "speedup_over_plain_loop": a_sum["plain_loop"]["time_over_assign"],
                       "cpu_speedup_over_plain_loop": a_sum["plain_loop"]["cpu_time_over_assign"],
                       "defender_labels_per_s": round(9 * a_sum["assign"]["states_per_s"])},
        "expert_labels_9v9": {"states": args.states, "repeats": args.repeats, **l_sum,
                              "speedup_over_loop": l_sum["loop"]["time_over_expert_actions"],
                              "defender_labels_per_s": round(9 * l_sum["expert_actions"]["states_per_s"])},
        "rollout_9v9_expert": {
            "games": args.games, "repeats": args.rollout_repeats, "seconds": round(tr, 3),
            "game_steps": game_steps, "batch_steps": batch_steps,
            "game_steps_per_s": round(game_steps / tr), "batch_steps_per_s": round(batch_steps / tr, 1),
            "seconds_all": [round(t, 3) for t in trs], "mean_captures": float(res.captures.mean()),
        },
    }, indent=1))


if __name__ == "__main__":
    main()
