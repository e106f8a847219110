"""Where does the fit stop? Train one variant of the team network on random expert-labelled states
(360 deg, teams of 1..9, no DAgger) and print its per-step agreement with the expert on held-out
random n vs n placements every 500 steps. Variants:

    learned  the shipped recipe's network, w = 1 (the baseline)
    w0       no communication
    oracle   the message is fixed to the sender's own angle (8 bits): every defender then knows every
             teammate's position, so at 360 deg it has full information
    aux      learned, plus training-only targets on nu's last hidden layer: "am I employed" and the
             body-frame position of my assigned intruder (dropped at export, so the contract holds)
    pairs    learned, plus a sum over (teammate message, intruder) pairs inside nu: a fifth module,
             outside docs/design.md, section 5, to test whether separate pooling is the limit
    scan-exact     arch "scan", message byte 0 fixed to the sender's angle (teammate bearings exact)
    scan-unshaped  arch "scan", learned message, no help to make it a bearing
    scan           arch "scan", learned message plus the training-only bearing loss (the shipped recipe)

    python scripts/fit_ceiling.py oracle [--steps 4000] [--seed 5] [--hidden 128] [--feat 128]
    python scripts/fit_ceiling.py scan [--scan-dim 64] [--scan-layers 2] [--bearing-loss 1.0]

The scan variants use the shipped core, two bidirectional GRU layers (the other cores of the cores table in
docs/training.md were removed from the code; last in commit a30951c).

One core, about 5 minutes per 4,000 steps for the first three (pairs: about 10).
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from sim.expert import assign
from sim.report import write_results
from trainer.data import label, random_states, size_weights
from trainer.model import Config, TeamNet, intruder_features, mlp, quantize

EVAL_SEED = 999  # the held-out placements (training draws from --seed)


def hear(net: TeamNet, msg: torch.Tensor, agent_mask: torch.Tensor) -> torch.Tensor:
    """sum_k sigma(msg_k) over every live teammate (own included), as TeamNet.forward: (B, N, F)."""
    B, N = agent_mask.shape
    sig = net.sigma(msg)  # (B, N_send, F)
    return torch.einsum("brs,bsf->brf", agent_mask.unsqueeze(1).expand(B, N, N).to(sig.dtype), sig)


def own_angle(own: torch.Tensor) -> torch.Tensor:
    """The agent's angle / 2 pi, in [0, 1): (..., 2) -> (..., 1)."""
    return ((torch.atan2(own[..., 1], own[..., 0]) / (2 * math.pi)) % 1.0).unsqueeze(-1)


class Oracle(TeamNet):
    """Message = own angle / 2 pi, quantized: a fixed protocol that carries the sender's position."""

    def forward(self, own, intr, intr_mask, agent_mask):
        rho = self.perceive(own, intr, intr_mask)[0]  # (B, N, 2F)
        msg = quantize(own_angle(own))  # (B, N, 1)
        return self.nu(torch.cat([rho, hear(self, msg, agent_mask)], -1))


class ScanExact(TeamNet):
    """arch "scan" with message byte 0 fixed to the sender's own angle / 2 pi, and sigma's bearing read
    from it: teammate bearings exact (an oracle protocol; once the option bearing "exact" of trainer.model,
    last in commit a30951c)."""

    def __init__(self, cfg: Config):
        super().__init__(cfg)
        self.scan.decode = self.decode_exact  # shadows Scan.decode, for this network only

    def decode_exact(self, vals):
        ang = vals[..., 0] * (2 * math.pi)
        return self.scan.sigma(vals)[..., :-2], torch.stack([torch.cos(ang), torch.sin(ang)], -1)

    def forward(self, own, intr, intr_mask, agent_mask, heard=None, aux=False):
        self.own = own  # (B, N, 2), for message()
        return super().forward(own, intr, intr_mask, agent_mask, heard, aux)

    def message(self, rho):
        return torch.cat([own_angle(self.own), super().message(rho)[..., 1:]], -1)


class Aux(TeamNet):
    """Extra head on nu's last hidden layer: (employed logit, assigned intruder's body-frame x, y)."""

    def __init__(self, cfg: Config):
        super().__init__(cfg)
        self.aux = nn.Linear(cfg.hidden, 3)

    def forward(self, own, intr, intr_mask, agent_mask):
        rho = self.perceive(own, intr, intr_mask)[0]
        h = self.nu[:-1](torch.cat([rho, hear(self, quantize(self.message(rho)), agent_mask)], -1))  # (B, N, H)
        return self.nu[-1](h), self.aux(h)


class Pairs(TeamNet):
    """nu also sees sum over (teammate k, intruder j) of LeakyReLU(P sigma_k + Q rho_a_j): the pairwise
    relations that separate sums over teammates and over intruders cannot keep."""

    def __init__(self, cfg: Config):
        super().__init__(cfg)
        H, Fd = cfg.hidden, cfg.feat
        self.pk, self.pj, self.po = nn.Linear(Fd, H), nn.Linear(Fd, H, bias=False), nn.Linear(H, Fd)
        self.nu = mlp(4 * Fd, H, 3, cfg.layers)

    def forward(self, own, intr, intr_mask, agent_mask):
        B, N = agent_mask.shape
        a = self.rho_a(intruder_features(own, intr, True))  # (B, N, M, F)
        m = intr_mask.unsqueeze(-1).to(a.dtype)
        rho = torch.cat([self.rho_d(own), (a * m).sum(-2)], -1)
        recv = agent_mask.unsqueeze(1).expand(B, N, N).to(a.dtype)  # (B, receiver, sender)
        sig = self.sigma(quantize(self.message(rho)))  # (B, N, F)
        heard = torch.einsum("brs,bsf->brf", recv, sig)  # as hear(), but sig and recv are reused below
        h = F.leaky_relu(self.pk(sig)[:, None, :, None, :] + self.pj(a)[:, :, None, :, :], 0.01)  # (B, N, N, M, H)
        h = (h * m[:, :, None] * recv[..., None, None]).sum((2, 3))  # (B, N, H)
        return self.nu(torch.cat([rho, heard, self.po(h)], -1))


def aux_targets(phi, d_alive, p, i_alive) -> torch.Tensor:
    """Body-frame (x, y) of each defender's assigned intruder (garbage where not employed): (B, N, 2)."""
    j = assign(phi, p, d_alive, i_alive)
    pj = np.take_along_axis(p, np.maximum(j, 0)[..., None], axis=-2)
    c, s = np.cos(phi), np.sin(phi)
    return torch.from_numpy(np.stack([c * pj[..., 0] + s * pj[..., 1], -s * pj[..., 0] + c * pj[..., 1]], -1)
                            .astype(np.float32))


@torch.no_grad()
def agreement(net: TeamNet, sizes=(3, 6, 9), states: int = 1000) -> list[float]:
    net.eval()
    rng, out = np.random.default_rng(EVAL_SEED), []
    for n in sizes:
        b = label(*random_states(rng, states, n, n), 360)
        lg = net(b.own, b.intr, b.intr_mask, b.agent_mask)
        lg = lg[0] if isinstance(lg, tuple) else lg
        out.append((lg.argmax(-1) == b.label)[b.employed].float().mean().item())
    net.train()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variant", choices=("learned", "w0", "oracle", "aux", "pairs", "scan-exact", "scan-unshaped",
                                        "scan"))
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--hidden", type=int, default=128)
    ap.add_argument("--feat", type=int, default=128)
    ap.add_argument("--batch", type=int, default=256, help="states per step, split over 4 team sizes")
    ap.add_argument("--scan-dim", type=int, default=64)
    ap.add_argument("--scan-layers", type=int, default=2)
    ap.add_argument("--bearing-loss", type=float, default=1.0, help="weight of the bearing loss (variant scan)")
    ap.add_argument("--json", type=Path, help="also write the agreement curve here")
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    cls = {"oracle": Oracle, "aux": Aux, "pairs": Pairs, "scan-exact": ScanExact}.get(args.variant, TeamNet)
    scan = args.variant.startswith("scan")
    net = cls(Config(width=0 if args.variant == "w0" else 1, hidden=args.hidden, feat=args.feat,
                     arch="scan" if scan else "deepsets", scan_dim=args.scan_dim, scan_layers=args.scan_layers))
    shaped = args.bearing_loss if args.variant == "scan" else 0.0
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, args.steps, eta_min=5e-5)
    weights = size_weights(9, 1.5)
    t0, curve = time.time(), []
    print(f"{args.variant}: hidden {args.hidden}, feat {args.feat}, "
          f"scan bigru {args.scan_layers}x{args.scan_dim} "
          f"(if scan), seed {args.seed}; agreement on {EVAL_SEED}", flush=True)
    for it in range(args.steps):
        parts: dict[str, list[torch.Tensor]] = {k: [] for k in ("lg", "lb", "xy", "xy_t", "emp", "emp_t", "bear")}
        for _ in range(4):  # four team sizes per step, as trainer.train does
            N, M = rng.choice(9, 2, p=weights) + 1
            states = random_states(rng, args.batch // 4, N, M)
            b = label(*states, 360)
            out = net(b.own, b.intr, b.intr_mask, b.agent_mask, aux=True) if shaped else net(
                b.own, b.intr, b.intr_mask, b.agent_mask)
            if shaped:
                out, err = out
                parts["bear"].append(err[b.agent_mask])
            lg = out[0] if isinstance(out, tuple) else out
            parts["lg"].append(lg[b.employed])
            parts["lb"].append(b.label[b.employed])
            if isinstance(out, tuple):
                parts["xy"].append(out[1][..., 1:][b.employed])
                parts["xy_t"].append(aux_targets(*states)[b.employed])
                parts["emp"].append(out[1][..., 0][b.agent_mask])
                parts["emp_t"].append(b.employed[b.agent_mask].float())
        cat = {k: torch.cat(v) for k, v in parts.items() if v}
        loss = F.cross_entropy(cat["lg"], cat["lb"])
        if "xy" in cat:
            loss = loss + (F.mse_loss(cat["xy"], cat["xy_t"])
                           + F.binary_cross_entropy_with_logits(cat["emp"], cat["emp_t"]))
        if "bear" in cat:
            loss = loss + shaped * cat["bear"].mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if (it + 1) % 500 == 0:
            acc = agreement(net)
            curve.append({"step": it + 1, "cpu_s": round(time.process_time(), 1),
                          "agreement": dict(zip((3, 6, 9), (round(a, 4) for a in acc), strict=True))})
            if args.json:
                write_results(args.json, {"variant": args.variant, "command": shlex.join(sys.argv),
                                          "eval_seed": EVAL_SEED, "curve": curve}, indent=1)
            print(f"{args.variant} step {it + 1} {time.time() - t0:.0f}s agreement n=3/6/9 "
                  + " ".join(f"{a:.3f}" for a in acc), flush=True)


if __name__ == "__main__":
    main()
