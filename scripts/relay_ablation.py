"""Does a relay model pass news along? Play it as shipped, and with its psi cut off from what teammates said.

A relay's psi reads the messages the agent heard the step before (its own included). Cut to its own message
only, it can pass nothing beyond one hop; cut to nothing, it sees what it sees at a game's first step.
mu still reads every message that arrives, so the gap between "relay" and "own only" is what relayed news
is worth. Paired games: every variant plays the same seeded games through the same radio.

    python scripts/relay_ablation.py models/fov360-w2-relay --ranges 1.0,0.7 --seed 555 --games 100 \\
        --json results/docs/relay_ablation.json
"""

from __future__ import annotations

import argparse

import torch

from agentnet.model import load_model
from sim.radio import parse
from sim.report import write_results
from trainer.evaluate import evaluate, parse_sizes, team_policy


def own_only(heard: torch.Tensor) -> torch.Tensor:
    """heard (K = B * N, N) -> only each row's own slot kept (row k is agent k % N of its game)."""
    K, N = heard.shape
    return heard & (torch.arange(N).unsqueeze(0) == (torch.arange(K) % N).unsqueeze(1))


CUTS = {"relay": lambda h: h, "own only": own_only, "nothing": torch.zeros_like}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", help="exported relay model folder")
    ap.add_argument("--ranges", default="1.0,0.7", help="disc radio ranges R, comma-separated")
    ap.add_argument("--sizes", default="9,15", help="n vs n team sizes")
    ap.add_argument("--games", type=int, default=100, help="paired games per size")
    ap.add_argument("--seed", type=int, default=555, help="game seed (not a training seed)")
    ap.add_argument("--variants", default=",".join(CUTS), help=f"which of: {', '.join(CUTS)}")
    ap.add_argument("--json", help="write the ratios here")
    a = ap.parse_args()
    torch.set_num_threads(1)
    m = load_model(a.model)
    if not m.relay:
        ap.error(f"{a.model} is not a relay model")
    variants = a.variants.split(",")
    if bad := [v for v in variants if v not in CUTS]:
        ap.error(f"unknown variant(s) {bad}; use {', '.join(CUTS)}")
    sizes, ranges, w = parse_sizes(a.sizes), a.ranges.split(","), max(m.width, 1)
    out = {"model": a.model, "seed": a.seed, "games": a.games, "ratio": {}, "per_game": {}}
    print(f"| psi hears | {' | '.join(f'R = {r}, n = {n}' for r in ranges for n in sizes)} |")
    for v in variants:
        cut = CUTS[v]

        def psi(own, intr, seen, vals, heard, cut=cut):
            return m.psi(own, intr, seen, vals, cut(heard))

        cells = {}
        for r in ranges:
            res = evaluate(team_policy(psi, m.mu, True, w), m.fov, sizes, a.games, a.seed, radio=parse(f"disc:{r}"),
                           width=w)
            cells.update({f"{r}/{x['n']}": None if x["ratio"] is None else round(x["ratio"], 4) for x in res})
            # per game, so a variant pairs with any evaluation of the same games (trainer eval --seed --radio)
            out["per_game"].setdefault(v, {}).update({f"{r}/{x['n']}": x["per_game"] for x in res})
        out["ratio"][v] = cells
        print(f"| {v} | {' | '.join(f'{c:.3f}' for c in cells.values())} |", flush=True)
    if a.json:
        write_results(a.json, out, indent=1)


if __name__ == "__main__":
    main()
