"""`trainer eval` on a local Ray cluster against local worker processes, in one run. Prints JSON.

    python benchmarks/bench_eval_ray.py --model models/fov360-w1 --n 30 --games 20 --rounds 3

Each round plays the same games three ways, in an order that rotates from round to round: `--jobs 1` (this
process), `--jobs 2` (two spawned worker processes, their start included) and Ray (tasks on a local cluster of
`--cpus` CPUs started once before the first round; its start-up is reported apart, and the first Ray round
includes its workers' first imports). The per-game results of the three must be equal; the figure is Ray's wall
time over `--jobs 2`'s, per round and its median.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import statistics
import time
from concurrent.futures import ProcessPoolExecutor

from sim.link import LinkSpec
from sim.report import provenance
from trainer.cluster import RayPool, connect
from trainer.evaluate import run_eval
from trainer.settings import EvalConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="models/fov360-w1")
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--games", type=int, default=20)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--cpus", type=int, default=2, help="the local Ray cluster's CPUs")
    a = ap.parse_args()
    cfg, link = EvalConfig(model=a.model, sizes=str(a.n), games=a.games, seed=a.seed), LinkSpec()
    t0 = time.monotonic()
    ray, stop = connect(None, num_cpus=a.cpus)
    start_s = time.monotonic() - t0

    def jobs1():
        return run_eval(cfg, link)

    def jobs2():
        with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
            return run_eval(cfg, link, pool=pool, jobs=2)

    def on_ray():
        pool = RayPool(ray, a.model, chunks=min(a.games, a.cpus))
        return run_eval(cfg, link, pool=pool, jobs=pool.chunks)

    ways = {"jobs 1": jobs1, "jobs 2": jobs2, "ray": on_ray}
    names = list(ways)
    rounds, games = [], {}
    try:
        for r in range(a.rounds):
            order = names[r % 3:] + names[:r % 3]
            row = {"order": order}
            for w in order:
                t = time.monotonic()
                res = ways[w]()
                row[w] = round(time.monotonic() - t, 2)
                games[w] = res["results"][0]["per_game"]
            row["ray / jobs 2"] = round(row["ray"] / row["jobs 2"], 3)
            rounds.append(row)
    finally:
        stop()
    assert games["ray"] == games["jobs 1"] == games["jobs 2"], "the three ways played different games"
    print(json.dumps({
        "model": a.model, "n": a.n, "games": a.games, "seed": a.seed, "cpus": a.cpus,
        "ray_cluster_start_s": round(start_s, 2), "rounds": rounds,
        "median_s": {w: statistics.median(r[w] for r in rounds) for w in names},
        "ray_over_jobs2_median": statistics.median(r["ray / jobs 2"] for r in rounds),
        "same_games": True, "loadavg_1m": os.getloadavg()[0], "provenance": provenance(),
    }, indent=1))


if __name__ == "__main__":
    main()
