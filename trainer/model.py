"""The team network Phi_d of the paper (section IV), with per-agent psi and mu.

Per agent, four MLP modules (Leaky ReLU):
    rho   = [rho_d(own), sum_j rho_a(intr_j)]      perception, masked sum over seen intruders
    msg   = quantize(tau(rho))                     w values in [0, 1] on 256 levels (w bytes)
    s     = sum_k sigma(msg_k)                     decoder, over received messages (own included)
    logit = nu([rho, s])                           over actions {-1, 0, +1}
psi = tau . rho and mu = nu . [rho, sum sigma]. The team network runs them for every agent
at once; comm-dropout drops each received message (not the agent's own) with prob. p.

Shapes: B states, N agent slots, M intruder slots, w message width.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn as nn

ACTIONS = (-1, 0, 1)  # logit index -> action: clockwise, hold, counter-clockwise
LEVELS = 255  # 8 bits: message value v in [0, 1] travels as round(v * 255)


@dataclass
class Config:
    width: int = 1  # message values per agent (0 = no communication)
    fov: int = 360
    hidden: int = 128  # hidden layer size of every module
    layers: int = 3  # layers per MLP
    feat: int = 128  # size of rho_d's and rho_a's outputs, and of sigma's
    body_frame: bool = True  # rho_a sees the intruder in the agent's frame (DESIGN.md section 5)
    msg_norm: bool = False  # batch-norm on the message pre-activation
    comm_dropout: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


def mlp(n_in: int, hidden: int, n_out: int, layers: int) -> nn.Sequential:
    dims = [n_in] + [hidden] * (layers - 1) + [n_out]
    mods: list[nn.Module] = []
    for i in range(layers):
        mods.append(nn.Linear(dims[i], dims[i + 1]))
        if i < layers - 1:
            mods.append(nn.LeakyReLU(0.01))
    return nn.Sequential(*mods)


def intruder_features(own: torch.Tensor, intr: torch.Tensor, body_frame: bool) -> torch.Tensor:
    """Per-intruder input of rho_a. own (..., 2), intr (..., M, 2) -> (..., M, F).

    Body frame: the intruder relative to the agent, rotated so the agent sits on +x, its polar
    offset (relative angle, radius), and its absolute position. The paper's form: (x, y) only.
    """
    if not body_frame:
        return intr
    c, s = own[..., 0:1], own[..., 1:2]  # (..., 1): the agent is at (cos phi, sin phi)
    rel = intr - own.unsqueeze(-2)
    rx = c * rel[..., 0] + s * rel[..., 1]
    ry = -s * rel[..., 0] + c * rel[..., 1]
    ix = c * intr[..., 0] + s * intr[..., 1]  # intruder in the rotated frame
    iy = -s * intr[..., 0] + c * intr[..., 1]
    ang = torch.atan2(iy, ix)  # angle of the intruder as seen from the agent's radius
    r = torch.sqrt(ix * ix + iy * iy)
    return torch.stack([rx, ry, ang, r, intr[..., 0], intr[..., 1]], -1)


def quantize(x: torch.Tensor) -> torch.Tensor:
    """Round to 256 levels; straight-through gradient."""
    return x + (torch.round(x * LEVELS) / LEVELS - x).detach()


class TeamNet(nn.Module):
    def __init__(self, cfg: Config):
        super().__init__()
        if not 0 <= cfg.width <= 7:
            raise ValueError(f"width must be in 0..7, got {cfg.width}")
        self.cfg = cfg
        H, F, L = cfg.hidden, cfg.feat, cfg.layers
        self.rho_d = mlp(2, H, F, L)
        self.rho_a = mlp(6 if cfg.body_frame else 2, H, F, L)
        w = max(cfg.width, 1)  # width 0 keeps dummy modules so export code has one shape
        self.tau = mlp(2 * F, H, w, L)
        self.msg_bn = nn.BatchNorm1d(w) if cfg.msg_norm else nn.Identity()
        self.sigma = mlp(w, H, F, L)
        self.nu = mlp(3 * F, H, 3, L)

    def perceive(self, own, intr, intr_mask):
        """rho: own (..., 2), intr (..., M, 2), intr_mask (..., M) -> (..., 2F)."""
        feats = self.rho_a(intruder_features(own, intr, self.cfg.body_frame))  # (..., M, F)
        seen = (feats * intr_mask.unsqueeze(-1).to(feats.dtype)).sum(-2)
        return torch.cat([self.rho_d(own), seen], -1)

    def encode(self, rho: torch.Tensor) -> torch.Tensor:
        """tau + quantization: (..., 2F) -> message values on the 256-level grid (..., w)."""
        z = self.tau(rho)
        if self.cfg.msg_norm:
            shape = z.shape
            z = self.msg_bn(z.reshape(-1, shape[-1])).reshape(shape)
        return quantize(torch.sigmoid(z))[..., : self.cfg.width]

    def decide(self, rho, msgs, msg_mask):
        """nu: rho (K, 2F), msgs (K, J, w) values, msg_mask (K, J) -> logits (K, 3)."""
        if self.cfg.width == 0:
            heard = rho.new_zeros(rho.shape[:-1] + (self.cfg.feat,))
        else:
            heard = (self.sigma(msgs) * msg_mask.unsqueeze(-1).to(rho.dtype)).sum(-2)
        return self.nu(torch.cat([rho, heard], -1))

    def forward(self, own, intr, intr_mask, agent_mask, comm_dropout: float = 0.0):
        """Team forward. own (B, N, 2), intr (B, N, M, 2), masks (B, N, M), (B, N) -> (B, N, 3)."""
        B, N = agent_mask.shape
        rho = self.perceive(own, intr, intr_mask)  # (B, N, 2F)
        msg = self.encode(rho)  # (B, N, w)
        eye = torch.eye(N, dtype=torch.bool, device=own.device).unsqueeze(0)
        recv = agent_mask.unsqueeze(1).expand(B, N, N)  # (B, receiver, sender)
        if comm_dropout > 0:
            recv = recv & (eye | (torch.rand(B, N, N, device=own.device) >= comm_dropout))
        if self.cfg.width == 0:
            heard = rho.new_zeros(B, N, self.cfg.feat)
        else:
            sig = self.sigma(msg)  # (B, N_send, F)
            heard = torch.einsum("brs,bsf->brf", recv.to(sig.dtype), sig)
        return self.nu(torch.cat([rho, heard], -1))


def param_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
