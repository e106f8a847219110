"""Per-step agreement of an exported model with the expert, by team size and by where the states
come from: random placements (the training distribution), the expert's own games, and the policy's
own games (what DAgger adds). Counts only the defenders the expert employs. Prints a markdown table.

    python scripts/fit_by_size.py models/fov360-w1 [--sizes 3,6,9,15] [--games 40] [--seed 4242]

An error is "wrong way" when the policy moves opposite to the expert (rather than holding or moving
where the expert holds).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from agentnet.model import load_model
from sim.expert import expert_actions
from sim.game import initial_states
from sim.observe import observe
from sim.rollout import play
from trainer.data import HOLD_TOL, random_states, visited
from trainer.evaluate import parse_sizes, team_policy


def agreement(policy, fov: int, phi, d_alive, p, i_alive) -> tuple[float, float]:
    """(share of employed defenders acting as the expert does, share moving the opposite way)."""
    act, employed = expert_actions(phi, p, d_alive, i_alive, hold_tol=HOLD_TOL, checked=False)
    employed &= d_alive
    ours = policy(observe(phi, d_alive, p, i_alive, fov))
    return float((ours == act)[employed].mean()), float((ours * act == -1)[employed].mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", help="exported model folder")
    ap.add_argument("--sizes", default="3,6,9,15", help="n vs n team sizes")
    ap.add_argument("--games", type=int, default=40, help="closed-loop games per size and source")
    ap.add_argument("--states", type=int, default=400, help="random placements per size")
    ap.add_argument("--seed", type=int, default=4242, help="games and placements (not a training seed)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    m = load_model(args.model)
    pol = team_policy(m.psi, m.mu)
    rng = np.random.default_rng(args.seed)
    print(f"{args.model} (fov {m.fov}, w {m.width}): agreement with the expert / wrong way\n")
    print("| n | random states | expert's games | policy's games |")
    print("|---:|---:|---:|---:|")
    for n in parse_sizes(args.sizes):
        cells = [agreement(pol, m.fov, *random_states(rng, args.states, n, n))]
        for who in ("expert", pol):
            games = play(initial_states(n, args.seed, np.arange(args.games)), who, fov=m.fov, record=True)
            cells.append(agreement(pol, m.fov, *visited(games.traj, every=5)))
        print(f"| {n} | " + " | ".join(f"{a:.3f} / {w:.3f}" for a, w in cells) + " |", flush=True)


if __name__ == "__main__":
    main()
