"""Observations, the paper's y_i (docs/design.md, section 4).

Defender i knows its own (x, y) and the (x, y) of the intruders it sees:
    360 deg: every intruder still in play;
    180 deg: intruders in its outward half-plane, (p - d_i) . d_i >= 0.
Batched layout: own (B, N, 2), intr (B, N, M, 2), intr_mask (B, N, M), agent_mask (B, N).
Slot j of `intr` is intruder j for every agent; `intr_mask` says who sees it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FOVS = (360, 180)


@dataclass
class Observation:
    own: np.ndarray  # (B, N, 2)
    intr: np.ndarray  # (B, N, M, 2)
    intr_mask: np.ndarray  # (B, N, M)
    agent_mask: np.ndarray  # (B, N)
    # (B, N_recv, N_send) bool: which teammates' messages of this step the links deliver (sim.link),
    # own always; None: every message arrives. Senders not in play send nothing, whatever it says.
    heard: np.ndarray | None = None
    # With latency in ticks (sim.link.Inbox): (B, N_recv, N_send) int, the step whose message each receiver
    # reads from each sender (-1: none; `heard` is heard_step >= 0). None: this step's own messages.
    heard_step: np.ndarray | None = None
    max_age: int = 0  # with heard_step: no receiver reads a message older than step - max_age
    # Set by sim.rollout.play for policies that remember (relays): the step, which of the play's games
    # these rows are (B,), and a scratch dict that lives as long as the play.
    step: int = 0
    rows: np.ndarray | None = None
    memory: dict | None = None


def check_fov(fov: int) -> int:
    if fov not in FOVS:
        raise ValueError(f"fov must be {' or '.join(map(str, FOVS))}, got {fov!r}")
    return int(fov)


def visible(own: np.ndarray, p: np.ndarray, fov: int) -> np.ndarray:
    """Who sees whom: own (..., N, 2), p (..., M, 2) -> (..., N, M) bool (ignores alive)."""
    check_fov(fov)
    shape = own.shape[:-1] + p.shape[-2:-1]
    if fov == 360:
        return np.ones(shape, bool)
    rel = p[..., None, :, :] - own[..., :, None, :]  # (..., N, M, 2)
    return (rel * own[..., :, None, :]).sum(-1) >= 0.0


def observe(phi, d_alive, p, i_alive, fov: int = 360) -> Observation:
    """Observations of every defender in B games. Dead agents see nothing."""
    own = np.stack([np.cos(phi), np.sin(phi)], -1)
    mask = visible(own, p, fov) & i_alive[:, None, :] & d_alive[:, :, None]
    intr = np.broadcast_to(p[:, None, :, :], mask.shape + (2,))
    return Observation(own, intr, mask, d_alive.copy())
