"""Expert-labelled states, generated on the fly (no data files).

A batch holds B states of one size (N defenders, M intruders), so nothing is padded and the
cost of a batch follows its size. Sizes are drawn with a bias toward large, contested teams;
states come from random placements or from the policy's own closed-loop games (DAgger).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from sim.expert import expert_actions
from sim.observe import observe
from sim.oneonone import HOLD_TOL


@dataclass
class Batch:
    own: torch.Tensor  # (B, N, 2)
    intr: torch.Tensor  # (B, N, M, 2)
    intr_mask: torch.Tensor  # (B, N, M)
    agent_mask: torch.Tensor  # (B, N)
    label: torch.Tensor  # (B, N) action index 0..2
    employed: torch.Tensor  # (B, N) expert uses this defender (others: don't care)


def size_weights(n_max: int, bias: float) -> np.ndarray:
    """P(size = k) for k = 1..n_max: a mix of uniform and proportional to k**bias."""
    k = np.arange(1, n_max + 1, dtype=float)
    w = k**bias
    return 0.5 / n_max + 0.5 * w / w.sum()


def random_states(rng: np.random.Generator, B: int, N: int, M: int):
    """Random placements: defenders uniform; intruders uniform in angle, radius in (1.02, 3]
    with extra density near the perimeter, where the decisions are made."""
    phi = rng.uniform(0, 2 * np.pi, (B, N))
    theta = rng.uniform(0, 2 * np.pi, (B, M))
    r = 1.02 + 1.98 * rng.random((B, M)) ** 1.5
    p = np.stack([r * np.cos(theta), r * np.sin(theta)], -1)
    return phi, np.ones((B, N), bool), p, np.ones((B, M), bool)


def observed(phi, d_alive, p, i_alive, fov: int) -> tuple[torch.Tensor, ...]:
    """Raw states (numpy) -> what psi and mu read, as tensors: own, intr, intr_mask, agent_mask."""
    obs = observe(phi, d_alive, p, i_alive, fov)
    f = torch.from_numpy
    return (f(obs.own.astype(np.float32)), f(np.ascontiguousarray(obs.intr, dtype=np.float32)),
            f(obs.intr_mask), f(obs.agent_mask))


def label(phi, d_alive, p, i_alive, fov: int) -> Batch:
    """Observations and expert labels for raw states (numpy) -> torch Batch."""
    act, employed = expert_actions(phi, p, d_alive, i_alive, hold_tol=HOLD_TOL, checked=False)
    f = torch.from_numpy
    return Batch(*observed(phi, d_alive, p, i_alive, fov), f(act + 1), f(employed & d_alive))


def past_obs(phi, d_alive, p, i_alive, fov: int) -> tuple[torch.Tensor, ...]:
    """The observations of a state's history (visited(history=A)): phi (B, A+1, N), d_alive, p (B, A+1, M, 2),
    i_alive -> own (B, A+1, N, 2), intr (B, A+1, N, M, 2), intr_mask (B, A+1, N, M) as tensors."""
    B, A1 = phi.shape[:2]
    flat = (x.reshape((B * A1,) + x.shape[2:]) for x in (phi, d_alive, p, i_alive))
    own, intr, intr_mask, _ = observed(*flat, fov)
    return tuple(x.reshape((B, A1) + x.shape[1:]) for x in (own, intr, intr_mask))


def visited(traj: dict, every: int, history: int = 0) -> tuple[np.ndarray, ...]:
    """Every `every`-th state of recorded games (sim.rollout.play(record=True).traj) that still has agents
    on both sides: (phi, d_alive, p, i_alive), stacked over (time, game). With `history` = A > 0, also the
    same game's A + 1 latest states, now first (a = 0..A steps ago), for training on stale messages:
    phi (S, A+1, N), d_alive (S, A+1, N), p (S, A+1, M, 2), i_alive (S, A+1, M), and played (S, A+1), False
    where the step a ago is before the game's start."""
    live = traj["i_alive"].any(-1) & traj["d_alive"].any(-1)  # (T+1, G)
    t, g = np.nonzero(live[::every])
    t *= every
    now = (traj["phi"][t, g], traj["d_alive"][t, g], traj["p"][t, g], traj["i_alive"][t, g])
    if not history:
        return now
    ta = t[:, None] - np.arange(history + 1)  # (S, A+1)
    played = ta >= 0
    ta, ga = np.maximum(ta, 0), g[:, None]
    return now + tuple(traj[k][ta, ga] for k in ("phi", "d_alive", "p", "i_alive")) + (played,)


class Pool:
    """On-policy states from closed-loop games, grouped by game size n (DAgger): per state, the arrays
    visited() gives (the same number for every state)."""

    def __init__(self, cap_per_size: int = 60_000):
        self.cap = cap_per_size
        self.by_n: dict[int, list[np.ndarray]] = {}

    def add(self, *arrays: np.ndarray) -> None:
        n = arrays[0].shape[1]
        new = list(arrays)
        if n in self.by_n:
            new = [np.concatenate([a, b])[-self.cap:] for a, b in zip(self.by_n[n], new, strict=True)]
        self.by_n[n] = new

    def __len__(self) -> int:
        return sum(v[0].shape[0] for v in self.by_n.values())

    def sample(self, rng: np.random.Generator, size: Callable[[int], int], weights: dict[int, float]):
        """size(n) states of one team size n, n drawn ~ weights."""
        sizes = sorted(self.by_n)
        w = np.array([weights.get(n, 0.0) for n in sizes])
        n = sizes[rng.choice(len(sizes), p=w / w.sum())]
        arrs = self.by_n[n]
        idx = rng.integers(0, arrs[0].shape[0], size(n))
        return [a[idx] for a in arrs]

    def state_dict(self) -> dict:
        return {n: v for n, v in self.by_n.items()}

    def load_state_dict(self, d: dict) -> None:
        self.by_n = {int(n): v for n, v in d.items()}
