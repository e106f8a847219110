"""Baseline defender policies on observations (docs/design.md, section 8).

Each is a team-level callable `policy(obs: Observation) -> actions (B, N)` in which agent
i uses only its own observation (and, for `engineered`, its teammates' 1-byte messages).
"""

from __future__ import annotations

import numpy as np

from sim.expert import expert_actions
from sim.observe import Observation
from sim.oneonone import EPS, HOLD_TOL, chase, heading, solve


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


def _expert_on(team: np.ndarray, known: np.ndarray, obs: Observation, eps: float) -> np.ndarray:
    """Each agent i runs the expert on its picture of the team, team[:, i] (B, N_recv, N) at `known`, and
    the intruders it sees; its own row's action."""
    B, N, M, _ = obs.intr.shape
    act, _ = expert_actions(
        team.reshape(B * N, N), np.where(obs.intr_mask[..., None], obs.intr, 2.0).reshape(B * N, M, 2),
        known.reshape(B * N, N), obs.intr_mask.reshape(B * N, M), eps=eps, hold_tol=HOLD_TOL, checked=False,
    )
    own_act = act.reshape(B, N, N)[:, np.arange(N), np.arange(N)]  # agent i's own row
    return np.where(obs.agent_mask, own_act, 0)


def engineered(obs: Observation, eps: float = EPS) -> np.ndarray:
    """Hand-designed messages: each defender broadcasts its angle in one byte; each agent
    rebuilds the team from what it heard and runs the expert on what it knows (its own
    exact position, the decoded teammates, the intruders it sees). The messages that arrive
    are the links' and the radio's (obs.heard), all of them when it is None."""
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
    return _expert_on(team, heard, obs, eps)


def flood(obs: Observation, eps: float = EPS) -> np.ndarray:
    """The engineered relay: each defender broadcasts every teammate's angle it knows (1 byte each) with
    the step it dates from, and keeps, per teammate, the freshest it has heard; then it runs the expert on
    what it knows, as `engineered` does. News travels one hop per step, as a relay in the runtime would:
    a teammate k hops away is known as it was k - 1 steps ago. Up to 2N bytes a message."""
    B, N, M, _ = obs.intr.shape
    phi = np.arctan2(obs.own[..., 1], obs.own[..., 0])
    mem = obs.memory if obs.memory is not None else {}
    rows = np.arange(B) if obs.rows is None else obs.rows
    if obs.step == 0 or "flood_phi" not in mem:  # a new play: nothing known yet
        G = int(rows.max()) + 1 if obs.rows is not None else B
        mem["flood_phi"], mem["flood_t"] = np.zeros((G, N, N)), np.full((G, N, N), -1)
    k_phi, k_t = mem["flood_phi"][rows], mem["flood_t"][rows]  # (B, N_agent, N_about): the last step's tables
    eye = np.eye(N, dtype=bool)[None]
    sent_phi = np.where(eye, quantize_angle(phi)[:, :, None] * (2 * np.pi / 256), k_phi)  # own angle, fresh
    sent_t = np.where(eye, obs.step, k_t)
    heard = np.broadcast_to(obs.agent_mask[:, None, :], (B, N, N))
    if obs.heard is not None:
        heard = heard & obs.heard
    heard = heard | eye  # (B, recv, send): its own table, always
    cand = np.where(heard[..., None], sent_t[:, None, :, :], -1)  # (B, recv, send, about)
    best = cand.argmax(2)  # the freshest sender per (receiver, about)
    new_t = np.take_along_axis(cand, best[:, :, None, :], 2)[:, :, 0]
    new_phi = np.take_along_axis(np.broadcast_to(sent_phi[:, None], cand.shape), best[:, :, None, :], 2)[:, :, 0]
    new_phi = np.where(eye, phi[:, :, None], new_phi)  # its own angle is exact
    mem["flood_phi"][rows], mem["flood_t"][rows] = new_phi, new_t
    known = (new_t >= 0) & obs.agent_mask[:, None, :]
    return _expert_on(new_phi, known, obs, eps)
