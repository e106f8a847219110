"""Robot I/O on ROS 2 against Zenoh I/O: the same lockstep launch, agents on `--io ros2` (the simulator standing in
for the robots on ROS 2 topics) and on `--io zenoh` (obs/act on Zenoh). Prints JSON and writes it with provenance.

    python benchmarks/bench_ros2_io.py --model models/fov360-w1
    python benchmarks/bench_ros2_io.py --model models/fov360-w1 --n 7 --games 3 --repeats 5 \\
        --out results/benchmarks/bench_ros2_io.json

Each repeat runs both, in an order that alternates from repeat to repeat, so load that drifts weighs on both
alike: compare them through `ratio` (ROS 2 steps/s over Zenoh steps/s within the same repeat) more than through
absolute figures. steps_per_s counts game steps over the time spent playing (start-up excluded); p50/p99 are the
step latency (observations out -> every awaited action in). ROS 2 runs in a domain of its own (ROS_DOMAIN_ID, 42
unless set) with discovery on this host only.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("ROS_DOMAIN_ID", "42")
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from agentnet.launcher import launch  # noqa: E402 - after the environment the children inherit
from agentnet.ros_io import RosSpec  # noqa: E402
from agentnet.scenario import parse  # noqa: E402
from sim.report import write_results  # noqa: E402


def one(model: str, n: int, games: int, seed: int, io: str, drop: float, k: int) -> dict:
    sc = parse({"model": model, "n": n, "games": games, "seed": seed, "team": f"bench-ros-{os.getpid()}-{k}-{io}",
                "link": {"drop": drop}, "agents_per_process": 1}, "bench_ros2_io.toml")
    t0 = time.monotonic()
    rep = launch(sc, ros=RosSpec() if io == "ros2" else None,
                 logs=Path(tempfile.mkdtemp(prefix=f"bench-ros2-{io}-")))
    return {"io": io, "steps_per_s": rep["steps_per_s"], "p50_ms": rep["p50_ms"], "p99_ms": rep["p99_ms"],
            "steps": rep["steps"], "captures": [g["policy"] for g in rep["results"][0]["per_game"]],
            "missing_acts": sum(rep["missing_acts"].values()), "cpu_ms_per_step": rep["cpu_ms_per_step"],
            "wall_s": round(time.monotonic() - t0, 2)}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=str(ROOT / "models" / "fov360-w1"))
    ap.add_argument("--n", type=int, default=4)
    ap.add_argument("--games", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--drop", type=float, default=0.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None, help="write the results JSON (with provenance) here")
    a = ap.parse_args(argv)
    rounds = []
    for k in range(a.repeats):
        order = ("zenoh", "ros2") if k % 2 == 0 else ("ros2", "zenoh")
        got = {io: one(a.model, a.n, a.games, a.seed, io, a.drop, k) for io in order}
        got["ratio"] = got["ros2"]["steps_per_s"] / got["zenoh"]["steps_per_s"]
        rounds.append(got)
        print(f"repeat {k}: zenoh {got['zenoh']['steps_per_s']:.1f} steps/s, ros2 {got['ros2']['steps_per_s']:.1f} "
              f"steps/s, ratio {got['ratio']:.3f}", file=sys.stderr)
    med = {io: {key: statistics.median(r[io][key] for r in rounds) for key in ("steps_per_s", "p50_ms", "p99_ms")}
           for io in ("zenoh", "ros2")}
    for io in med:  # CPU per step: moves far less with other load on the machine than steps/s
        for who in ("simulator", "agents"):
            med[io][f"cpu_ms_per_step_{who}"] = statistics.median(r[io]["cpu_ms_per_step"][who] for r in rounds)
    same = all(r["zenoh"]["captures"] == r["ros2"]["captures"] for r in rounds)
    res = {"benchmark": "bench_ros2_io", "model": a.model, "n": a.n, "games": a.games, "seed": a.seed,
           "drop": a.drop, "repeats": a.repeats, "median": med,
           "ratio_median": statistics.median(r["ratio"] for r in rounds), "same_captures": same,
           "load_avg": os.getloadavg(), "rounds": rounds}
    print(json.dumps(res, indent=1))
    if a.out:
        write_results(a.out, res, indent=1, command=[sys.executable, *sys.argv])
    return res


if __name__ == "__main__":
    main()
