"""Baseline defender policies on observations (docs/design.md, section 8).

Each is a team-level callable `policy(obs: Observation) -> actions (B, N)` in which agent
i uses only its own observation (and, for `engineered`, its teammates' 1-byte messages).
"""

from __future__ import annotations

import numpy as np

from sim.expert import expert_actions
from sim.observe import Observation
from sim.oneonone import EPS, chase, heading, solve

HOLD_TOL = 0.005


def greedy(obs: Observation, eps: float = EPS) -> np.ndarray:
    """No communication: chase the closest seen intruder this defender can beat; else hold."""
    phi = np.arctan2(obs.own[..., 1], obs.own[..., 0])  # (B, N)
    p = np.where(obs.intr_mask[..., None], obs.intr, 2.0)  # (B, N, M, 2)
    V, _ = solve(phi[..., None], p)  # (B, N, M)
    win = obs.intr_mask & (V < eps)
    d = np.linalg.norm(p - obs.own[..., None, :], axis=-1)
    j = np.where(win, d, np.inf).argmin(-1)
    pj = np.take_along_axis(p, j[..., None, None], -2)[..., 0, :]  # (B, N, 2)
    act = chase(phi, heading(phi, pj), HOLD_TOL)
    return np.where(win.any(-1) & obs.agent_mask, act, 0)


def quantize_angle(phi: np.ndarray) -> np.ndarray:
    """The engineered 1-byte message: own angle on 256 levels."""
    return np.round(np.mod(phi, 2 * np.pi) / (2 * np.pi) * 256).astype(np.int64) % 256


def engineered(obs: Observation, eps: float = EPS) -> np.ndarray:
    """Hand-designed messages: each defender broadcasts its angle in one byte; each agent
    rebuilds the team from what it heard and runs the expert on what it knows (its own
    exact position, the decoded teammates, the intruders it sees). The messages that arrive
    are the links' (obs.heard, from sim.link), all of them when it is None."""
    B, N, M, _ = obs.intr.shape
    phi = np.arctan2(obs.own[..., 1], obs.own[..., 0])
    heard_phi = quantize_angle(phi) * (2 * np.pi / 256)  # (B, N): what goes on the wire
    # Receiver i's picture of the team: (B, N_recv, N_send).
    team = np.broadcast_to(heard_phi[:, None, :], (B, N, N)).copy()
    eye = np.eye(N, dtype=bool)[None]
    team = np.where(eye, phi[:, :, None], team)  # its own angle is exact
    heard = np.broadcast_to(obs.agent_mask[:, None, :], (B, N, N))
    if obs.heard is not None:
        heard = heard & obs.heard
    act, _ = expert_actions(
        team.reshape(B * N, N), np.where(obs.intr_mask[..., None], obs.intr, 2.0).reshape(B * N, M, 2),
        heard.reshape(B * N, N), obs.intr_mask.reshape(B * N, M), eps=eps, hold_tol=HOLD_TOL,
        checked=False,
    )
    own_act = act.reshape(B, N, N)[:, np.arange(N), np.arange(N)]  # agent i's own row
    return np.where(obs.agent_mask, own_act, 0)
