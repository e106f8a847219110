"""Whether the compiled backend gives TorchScript's bytes and actions, on every agent of every step of real
games: psi's bytes and mu's actions, both backends on the same observations (the games TorchScript plays),
every teammate heard, or a random share of them. Counts the differences and shows each one with mu's logit
margin there (a flipped action sits where two logits nearly tie), as JSON.

    python scripts/backend_agreement.py models/fov360-w1 [--sizes 9,15] [--games 200] [--seed 2026]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from agentnet.model import load_model
from sim.observe import observe
from sim.report import provenance
from sim.rollout import rollout
from trainer.evaluate import parse_sizes, team_policy

CHUNK = 20_000  # rows per call: a whole evaluation's states at once took over 24 GB at n = 15


def chunked(f, *xs: torch.Tensor) -> torch.Tensor:
    """f over the rows of xs, CHUNK rows a call (each row's result does not depend on the others in its call)."""
    return torch.cat([f(*(x[i:i + CHUNK] for x in xs)) for i in range(0, xs[0].shape[0], CHUNK)])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", help="exported model folder with policy.pt2")
    ap.add_argument("--sizes", default="9,15", help="n vs n team sizes")
    ap.add_argument("--games", type=int, default=200)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--heard", type=float, default=0.7, help="share of teammates heard in the second check")
    ap.add_argument("--json", default=None, help="write the figures here too")
    a = ap.parse_args()
    torch.set_num_threads(1)
    ts, cm = load_model(a.model, backend="torchscript"), load_model(a.model, backend="compiled")
    out = {"model": a.model, "games": a.games, "seed": a.seed, "sizes": [],
           "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime())}
    logits = torch.jit.load(f"{a.model}/mu.pt").logits  # TorchScript's mu before its argmax
    for n in parse_sizes(a.sizes):
        cm.prepare(n)
        t = rollout(n, a.seed, indices=range(a.games), policy=team_policy(ts.psi, ts.mu), fov=ts.fov, record=True).traj
        T, G = t["phi"].shape[:2]
        o = observe(t["phi"].reshape(T * G, n), t["d_alive"].reshape(T * G, n), t["p"].reshape(T * G, n, 2),
                    t["i_alive"].reshape(T * G, n), ts.fov)
        live = t["d_alive"].reshape(T * G * n)
        K = T * G * n
        own = torch.from_numpy(o.own.astype(np.float32)).reshape(K, 2)
        intr = torch.from_numpy(o.intr.astype(np.float32)).reshape(K, n, 2)
        seen = torch.from_numpy(o.intr_mask).reshape(K, n)
        alive = torch.from_numpy(t["d_alive"].reshape(T * G, n)).repeat_interleave(n, 0)
        row = {"n": n, "agent_steps": int(live.sum())}
        with torch.inference_mode():
            said = [chunked(ts.psi, own, intr, seen), chunked(cm.psi, own, intr, seen)]
            diff = (said[0] != said[1]).any(-1) & torch.from_numpy(live)
            row["psi_bytes_that_differ"] = int(diff.sum())
            team = said[0].reshape(T * G, 1, n, -1).expand(-1, n, n, said[0].shape[-1]).reshape(K, n, -1).contiguous()
            for name, heard in (("all", alive), ("random", alive & (torch.rand(K, n, generator=torch.Generator()
                                                                                .manual_seed(a.seed)) < a.heard))):
                x, y = chunked(ts.mu, own, intr, seen, team, heard), chunked(cm.mu, own, intr, seen, team, heard)
                flip = (x != y) & torch.from_numpy(live)
                row[f"mu_actions_that_differ_heard_{name}"] = int(flip.sum())
                if logits is not None and flip.any():
                    lg = logits(own[flip], intr[flip], seen[flip], team[flip], heard[flip])
                    top = torch.topk(lg, 2, -1).values
                    row[f"margins_heard_{name}"] = [round(float(m), 6) for m in (top[:, 0] - top[:, 1])]
        out["sizes"].append(row)
        print(json.dumps(row), flush=True)
    out["provenance"] = provenance()
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
