"""The relays' development metric: on held-out single states under a disc radio, each policy's agreement
with the expert's labels and its accuracy on the *fixable* labels, those one radio hop gets wrong and two hops
or the whole radio component get right (trainer/labels.py). Standard errors count the states as clusters;
every policy is scored on the same labels, so differences between rows are paired.

    python scripts/fixable_labels.py models/fov360-w2-relay engineered flood --sizes 9,15 --ranges 1.0 \\
        --states 20000 --seed 2026 --json results/experiments/fixable_shipped.json
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from sim.report import write_results
from trainer.evaluate import load_policy, parse_sizes
from trainer.labels import LabelSet, label_set, play_static, summary


def fmt(x) -> str:
    return "-" if x[0] is None else f"{x[0]:.3f} ± {x[1]:.3f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policies", nargs="*", help="model folders or baselines (expert, greedy, engineered, flood)")
    ap.add_argument("--sizes", default="9,15", help="n vs n team sizes")
    ap.add_argument("--ranges", default="1.0", help="disc radio ranges R, comma-separated")
    ap.add_argument("--states", type=int, default=20000, help="random states per (n, R)")
    ap.add_argument("--seed", type=int, default=2026, help="seed of the states (held out: not a training seed)")
    ap.add_argument("--rounds", type=int, default=3, help="message exchanges on each state before mu's action")
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument("--cache", help="folder to keep the label sets in (labels_n{n}_R{R}_{states}_{seed}.npz), so "
                    "that another policy is scored on the same labels without labelling again")
    a = ap.parse_args()
    torch.set_num_threads(1)
    pols = {name: load_policy(name)[0] for name in a.policies}
    out = {"seed": a.seed, "states": a.states, "rounds": a.rounds, "rows": []}
    print("| policy | n | R | agreement | fixable (2 hops) | fixable (component) | = one-hop expert |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for n in parse_sizes(a.sizes):
        for R in (float(r) for r in a.ranges.split(",")):
            t = time.process_time()
            ls = cached(a.cache, n, R, a.states, a.seed)
            s = summary(ls)
            s["label_cpu_s"] = round(time.process_time() - t, 1)
            out["rows"].append({"policy": None, **s})
            lv = s["level_agreement"]
            print(f"| (labels: one hop wrong {fmt(s['one_hop_wrong'])}, fixable {fmt(s['fixable_two_hops'])} / "
                  f"{fmt(s['fixable_component'])}; agreement one hop {fmt(lv['one_hop'])}, two {fmt(lv['two_hops'])},"
                  f" component {fmt(lv['component'])}, items {fmt(lv['items'])}, everyone {fmt(lv['everyone'])}) "
                  f"| {n} | {R:g} | | | | |", flush=True)
            for name, pol in pols.items():
                t = time.process_time()
                s = summary(ls, play_static(pol if pol != "expert" else _expert, ls, a.rounds))
                s["play_cpu_s"] = round(time.process_time() - t, 1)
                out["rows"].append({"policy": name, **s})
                print(f"| {name} | {n} | {R:g} | {fmt(s['agreement'])} | {fmt(s['fixable_accuracy']['two_hops'])} | "
                      f"{fmt(s['fixable_accuracy']['component'])} | {fmt(s['one_hop_agreement'])} |", flush=True)
    if a.json:
        write_results(a.json, out, indent=1)


def cached(folder: str | None, n: int, R: float, states: int, seed: int) -> LabelSet:
    if folder is None:
        return label_set(n, R, states, seed)
    path = Path(folder) / f"labels_n{n}_R{R:g}_{states}_{seed}.npz"
    if path.exists():
        z = np.load(path)
        return LabelSet(n, R, seed, z["phi"], z["p"], z["act"], z["employed"],
                        {k[6:]: z[k] for k in z.files if k.startswith("level_")})
    ls = label_set(n, R, states, seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, phi=ls.phi, p=ls.p, act=ls.act, employed=ls.employed,
                        **{f"level_{k}": v for k, v in ls.levels.items()})
    return ls


def _expert(obs):
    raise ValueError("the expert is the reference here; name a model or another baseline")


if __name__ == "__main__":
    main()
