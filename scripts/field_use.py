"""Does a distributed-scan relay (--relay-fields) pass its fields on, and does mu read them? On still random states
under a disc radio, after `rounds` exchanges:

- psi: how far each field byte moves when psi hears only itself (every field then starts afresh at its sender);
- mu: the share of actions that change when every teammate's fields and arcs are zeroed.

    python scripts/field_use.py ~/runs/relay/f1000 --n 15 --radius 1.0 --states 200 --rounds 4 --seed 2026
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from sim.report import provenance
from trainer.data import label, random_states
from trainer.export import load_shipped
from trainer.labels import hears


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", help="a trained --relay-fields model folder")
    ap.add_argument("--n", type=int, default=15)
    ap.add_argument("--radius", type=float, default=1.0, help="disc radio range R")
    ap.add_argument("--states", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--json", help="write the figures here")
    a = ap.parse_args()
    net = load_shipped(a.model).eval()
    if not net.cfg.relay_fields:
        raise SystemExit(f"{a.model}: not a --relay-fields model")
    phi, da, p, ia = random_states(np.random.default_rng(a.seed), a.states, a.n, a.n)
    b = label(phi, da, p, ia, 360)
    A = torch.from_numpy(hears(phi, a.radius))  # (B, N, N) [receiver, sender]
    B, N = phi.shape
    with torch.no_grad():
        rho, per_intr = net.perceive(b.own, b.intr, b.intr_mask)

        def exchange(cut: bool) -> torch.Tensor:
            msg = net.fields(b.own, rho, b.own.new_zeros(B, N, 1, 4), A.new_zeros(B, N, 1))
            heard = A & torch.eye(N, dtype=torch.bool) if cut else A
            for _ in range(a.rounds):
                msg = net.fields(b.own, rho, msg.unsqueeze(1).expand(B, N, N, 4), heard)
            return msg

        full, alone = exchange(False), exchange(True)
        out = {"model": a.model, "n": a.n, "radius": a.radius, "states": a.states, "rounds": a.rounds,
               "seed": a.seed}
        for i, name in ((1, "L"), (2, "R")):
            d = (torch.round(full[..., i] * 255) - torch.round(alone[..., i] * 255)).abs()
            out[name] = {"mean_abs_levels": round(d.mean().item(), 2), "share_over_2_levels": round(
                (d > 2).float().mean().item(), 3), "std_levels": round((full[..., i] * 255).std().item(), 1)}
        K = B * N
        team = full.unsqueeze(1).expand(B, N, N, 4).reshape(K, N, 4)
        blank = team.clone()
        blank[..., 1:] = 0  # fields and arcs zeroed, the angle byte kept
        args = (b.own.reshape(K, 2), rho.reshape(K, -1), per_intr.reshape(K, N, -1), b.intr.reshape(K, N, 2),
                b.intr_mask.reshape(K, N))
        act = net.scan(*args, team, A.reshape(K, N)).argmax(-1)
        act0 = net.scan(*args, blank, A.reshape(K, N)).argmax(-1)
        live = b.agent_mask.reshape(K)
        out["mu_actions_changed"] = round((act != act0)[live].float().mean().item(), 4)
    print(json.dumps(out, indent=1))
    if a.json:
        out["provenance"] = provenance()
        json.dump(out, open(a.json, "w"), indent=1)


if __name__ == "__main__":
    main()
