"""Shatter the team network into per-agent TorchScript `psi.pt` and `mu.pt` (DESIGN.md section 5).

    psi.forward(own f32 (K,2), intr f32 (K,M,2), intr_mask bool (K,M)) -> uint8 (K,w)
    mu.forward(own, intr, intr_mask, msgs uint8 (K,J,w), msg_mask bool (K,J)) -> int64 (K,)
`msgs` holds every message the agent received this step, its own included. The scripted
files carry their own code, so loading them needs torch alone (see agentnet's loader).
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import torch
import torch.nn as nn

from trainer.model import ACTIONS, LEVELS, Config, TeamNet, intruder_features

FORMAT_VERSION = 1


class Rho(nn.Module):
    """Perception, as TeamNet.perceive: rho (K, 2F) and the masked rho_a per intruder (K, M, F)."""

    def __init__(self, net: TeamNet):
        super().__init__()
        self.rho_d, self.rho_a = net.rho_d, net.rho_a
        self.body_frame = net.cfg.body_frame

    def forward(self, own: torch.Tensor, intr: torch.Tensor, intr_mask: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        feats = self.rho_a(intruder_features(own, intr, self.body_frame)) * intr_mask.unsqueeze(-1).float()
        return torch.cat([self.rho_d(own), feats.sum(-2)], -1), feats


class Psi(nn.Module):
    def __init__(self, net: TeamNet):
        super().__init__()
        self.rho, self.tau, self.msg_bn = Rho(net), net.tau, net.msg_bn
        self.width = net.cfg.width
        self.exact = net.cfg.bearing == "exact"

    def forward(self, own: torch.Tensor, intr: torch.Tensor, intr_mask: torch.Tensor) -> torch.Tensor:
        v = torch.sigmoid(self.msg_bn(self.tau(self.rho(own, intr, intr_mask)[0])))
        if self.exact:  # byte 0 is the sender's own angle (the oracle protocol of bearing "exact")
            ang = torch.remainder(torch.atan2(own[:, 1], own[:, 0]) / (2 * math.pi), 1.0)
            v = torch.cat([ang.unsqueeze(-1), v[:, 1:]], -1)
        return torch.round(v * 255.0)[:, : self.width].to(torch.uint8)


class ScanMu(nn.Module):
    """mu of arch "scan": the same Scan module the team network trains."""

    def __init__(self, net: TeamNet):
        super().__init__()
        self.rho, self.scan = Rho(net), net.scan

    def forward(self, own: torch.Tensor, intr: torch.Tensor, intr_mask: torch.Tensor,
                msgs: torch.Tensor, msg_mask: torch.Tensor) -> torch.Tensor:
        return torch.argmax(self.logits(own, intr, intr_mask, msgs, msg_mask), -1) - 1

    def logits(self, own: torch.Tensor, intr: torch.Tensor, intr_mask: torch.Tensor,
               msgs: torch.Tensor, msg_mask: torch.Tensor) -> torch.Tensor:
        rho, feats = self.rho(own, intr, intr_mask)
        return self.scan(own, rho, feats, intr, intr_mask, msgs.float() / 255.0, msg_mask)


def make_mu(net: TeamNet) -> nn.Module:
    """The per-agent mu of either architecture."""
    return ScanMu(net) if net.cfg.arch == "scan" else Mu(net)


class Mu(nn.Module):
    def __init__(self, net: TeamNet):
        super().__init__()
        self.rho, self.sigma, self.nu = Rho(net), net.sigma, net.nu
        self.width = net.cfg.width
        self.feat = net.cfg.feat

    def forward(self, own: torch.Tensor, intr: torch.Tensor, intr_mask: torch.Tensor,
                msgs: torch.Tensor, msg_mask: torch.Tensor) -> torch.Tensor:
        return torch.argmax(self.logits(own, intr, intr_mask, msgs, msg_mask), -1) - 1

    def logits(self, own: torch.Tensor, intr: torch.Tensor, intr_mask: torch.Tensor,
               msgs: torch.Tensor, msg_mask: torch.Tensor) -> torch.Tensor:
        rho = self.rho(own, intr, intr_mask)[0]
        if self.width == 0:
            heard = torch.zeros(rho.shape[0], self.feat)
        else:
            vals = msgs.float() / 255.0  # LEVELS
            heard = (self.sigma(vals) * msg_mask.unsqueeze(-1).float()).sum(-2)
        return self.nu(torch.cat([rho, heard], -1))


def export_model(net: TeamNet, out: str | Path, extra: dict | None = None) -> Path:
    """Write psi.pt, mu.pt and manifest.json into `out`. `extra` lands in the manifest
    (training command, seed, evaluation figures)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    net = copy.deepcopy(net).cpu().eval()
    for p in net.parameters():
        p.requires_grad_(False)
    torch.jit.script(Psi(net)).save(str(out / "psi.pt"))
    torch.jit.script(make_mu(net)).save(str(out / "mu.pt"))
    cfg: Config = net.cfg
    manifest = {
        "format_version": FORMAT_VERSION,
        "arch": cfg.arch,
        "width": cfg.width,
        "bits": 8,
        "fov": cfg.fov,
        "comm_dropout": cfg.comm_dropout,
        "actions": {"index_to_action": list(ACTIONS),
                    "meaning": {"-1": "clockwise", "0": "hold", "1": "counter-clockwise"}},
        "message": {"levels": LEVELS + 1, "decode": "value = byte / 255",
                    "mu_msgs": "all messages received this step, the agent's own included"},
        "network": cfg.to_dict(),
    }
    manifest.update(extra or {})
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return out
