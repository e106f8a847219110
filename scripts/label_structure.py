"""How hard is the expert to imitate at large n? On random n vs n placements (the training
distribution), for the defenders the expert employs:

  - how often its matching gives a defender the intruder it beats by the largest margin (its
    "best-margin" target; the `greedy` baseline instead chases the closest winnable intruder), and
    how often the move toward that target is the expert's move;
  - how often the expert's target and move change when every agent is nudged by sigma (Gaussian,
    in radians for defenders and in position for intruders; one step moves an agent 0.01);
  - optionally, a model's agreement with the expert, split by whether the best-margin move is right.

    python scripts/label_structure.py [--model models/fov360-w1] [--sizes 3,6,9,15] [--states 4000]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from sim.expert import _margins, assign, expert_actions
from sim.observe import observe
from sim.oneonone import EPS, chase, heading
from trainer.data import HOLD_TOL, random_states
from trainer.evaluate import parse_sizes, team_policy

SIGMAS = (0.003, 0.01, 0.03)


def nudge(rng, phi, p, sigma: float):
    phi2 = phi + rng.normal(0, sigma, phi.shape)
    p2 = p + rng.normal(0, sigma, p.shape)
    inside = np.hypot(p2[..., 0], p2[..., 1]) < 1.01  # keep intruders outside the disc
    return phi2, np.where(inside[..., None], p, p2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="exported 360-degree model folder to split by case")
    ap.add_argument("--sizes", default="3,6,9,15")
    ap.add_argument("--states", type=int, default=4000, help="random placements per size")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(1)
    pol = None
    if args.model:
        from agentnet.model import load_model

        m = load_model(args.model)
        pol = team_policy(m.psi, m.mu)
    rng = np.random.default_rng(args.seed)
    head = "| n | target = best-margin | move = best-margin | " + " | ".join(
        f"target / move change, sigma {s}" for s in SIGMAS)
    if pol:
        head += " | model: all | best-margin move right | best-margin move wrong (share) |"
    print(head + ("" if pol else " |"))
    print("|" + "---:|" * (3 + len(SIGMAS) + (3 if pol else 0)))
    for n in parse_sizes(args.sizes):
        phi, da, p, ia = random_states(rng, args.states, n, n)
        act, emp = expert_actions(phi, p, da, ia, hold_tol=HOLD_TOL, checked=False)
        j = assign(phi, p, da, ia)
        V, win = _margins(phi, p, da, ia, EPS)
        best = np.where(win, EPS - V, -np.inf).argmax(-1)  # (B, N): the intruder I beat by the most
        best_act = chase(phi, heading(phi, np.take_along_axis(p, best[..., None], -2)), HOLD_TOL)
        row = [f"{(best == j)[emp].mean():.3f}", f"{(best_act == act)[emp].mean():.3f}"]
        for s in SIGMAS:
            phi2, p2 = nudge(rng, phi, p, s)
            act2, emp2 = expert_actions(phi2, p2, da, ia, hold_tol=HOLD_TOL, checked=False)
            both = emp & emp2
            row.append(f"{(assign(phi2, p2, da, ia) != j)[both].mean():.3f} / {(act2 != act)[both].mean():.3f}")
        if pol:
            ok = pol(observe(phi, da, p, ia, 360)) == act
            right = best_act == act
            row += [f"{ok[emp].mean():.3f}", f"{ok[emp & right].mean():.3f}",
                    f"{ok[emp & ~right].mean():.3f} ({(emp & ~right).sum() / emp.sum():.3f})"]
        print(f"| {n} | " + " | ".join(row) + " |", flush=True)


if __name__ == "__main__":
    main()
