"""The perimeter-defense game, batched over B games (docs/design.md, section 2).

State of B games with N defender slots and M intruder slots:
    phi (B, N) defender angles, d_alive (B, N)
    p (B, M, 2) intruder positions, i_alive (B, M)
Consumed agents stay in their slots with alive = False, so shapes never change.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from sim.oneonone import EPS, wrap

DT = 0.01
MAX_TIME = 10.0  # time units; intruders from r <= 3 land long before this


@dataclass
class State:
    phi: np.ndarray  # (B, N) float64
    d_alive: np.ndarray  # (B, N) bool
    p: np.ndarray  # (B, M, 2) float64
    i_alive: np.ndarray  # (B, M) bool
    captures: np.ndarray = field(default=None)  # (B,) int64
    breaches: np.ndarray = field(default=None)  # (B,) int64
    t: int = 0  # steps taken

    def __post_init__(self):
        B = self.phi.shape[0]
        if self.captures is None:
            self.captures = np.zeros(B, dtype=np.int64)
        if self.breaches is None:
            self.breaches = np.zeros(B, dtype=np.int64)

    @property
    def done(self) -> np.ndarray:
        """(B,) True where no intruder is left."""
        return ~self.i_alive.any(1)

    def take(self, idx: np.ndarray) -> State:
        """The sub-batch of games idx."""
        return replace(
            self, phi=self.phi[idx], d_alive=self.d_alive[idx], p=self.p[idx],
            i_alive=self.i_alive[idx], captures=self.captures[idx], breaches=self.breaches[idx],
        )


def _check_size(n: int, name: str = "n") -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {n!r}")
    if n < 0:
        raise ValueError(f"{name} must be >= 0, got {n}")
    return int(n)


def initial_state(n: int, seed: int, index: int) -> tuple[np.ndarray, np.ndarray]:
    """Game `index` of size n vs n under `seed`: (defender_angles (n,), intruder_xy (n, 2)).

    The one definition of "the same game": a pure function of (seed, n, index).
    Defender angles uniform on the circle; intruder angle uniform, radius uniform in [1.5, 3].
    """
    n = _check_size(n)
    seed = _check_size(seed, "seed")
    index = _check_size(index, "index")
    rng = np.random.default_rng([seed, n, index])
    phi = rng.uniform(0.0, 2 * np.pi, n)
    theta = rng.uniform(0.0, 2 * np.pi, n)
    r = rng.uniform(1.5, 3.0, n)
    return phi, np.stack([r * np.cos(theta), r * np.sin(theta)], -1)


def initial_states(n: int, seed: int, indices) -> State:
    """Batched form of `initial_state`: games `indices` of size n under `seed`."""
    indices = np.atleast_1d(np.asarray(indices))
    if indices.ndim != 1 or (indices.size and indices.dtype.kind not in "iu"):
        raise ValueError("indices must be a 1-D sequence of integers")
    games = [initial_state(n, seed, int(i)) for i in indices]
    B = len(games)
    phi = np.array([g[0] for g in games]).reshape(B, n)
    p = np.array([g[1] for g in games]).reshape(B, n, 2)
    return State(phi, np.ones((B, n), bool), p, np.ones((B, n), bool))


def intruder_targets(phi: np.ndarray, d_alive: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Each intruder's breaching angle (B, M): the reachable point maximizing its margin
    against the fastest defender, max_beta min_d [arc(phi_d, beta) - |p - e(beta)|].

    min_d arc is piecewise linear with peaks midway between angularly adjacent defenders,
    so the candidates are the two tangent points and those midpoints, where reachable.
    """
    B, N = phi.shape
    px, py = p[..., 0], p[..., 1]
    r = np.maximum(np.hypot(px, py), 1.0 + 1e-12)
    theta = np.arctan2(py, px)
    half = np.arccos(1.0 / r)
    # Midpoints of the gaps between consecutive live defenders (dead ones sort last).
    a = np.where(d_alive, np.mod(phi, 2 * np.pi), 4 * np.pi)  # dead slots sort last
    a.sort(1)
    k = d_alive.sum(1)  # (B,)
    nxt_idx = np.where(np.arange(N)[None, :] + 1 < k[:, None], np.arange(N)[None, :] + 1, 0)
    nxt = np.take_along_axis(a, nxt_idx, 1)
    gap = np.where(np.arange(N)[None, :] + 1 < k[:, None], nxt - a, nxt + 2 * np.pi - a)
    mid = a + gap / 2  # (B, N); meaningless for dead slots
    mid_ok = np.arange(N)[None, :] < k[:, None]
    cand = np.concatenate(
        [(theta - half)[..., None], (theta + half)[..., None],
         np.broadcast_to(np.where(mid_ok, mid, 0.0)[:, None, :], (B, p.shape[1], N))], -1
    )  # (B, M, N + 2)
    ok = np.concatenate(
        [np.ones(theta.shape + (2,), bool),
         mid_ok[:, None, :] & (np.abs(wrap(cand[..., 2:] - theta[..., None])) <= half[..., None])], -1
    )
    dist = np.sqrt(np.maximum(
        r[..., None] ** 2 + 1 - 2 * r[..., None] * np.cos(cand - theta[..., None]), 0.0))
    arcs = np.abs(wrap(cand[..., :, None] - phi[:, None, None, :]))  # (B, M, N+2, N)
    nearest = np.where(d_alive[:, None, None, :], arcs, np.inf).min(-1)
    margin = np.where(ok, nearest - dist, -np.inf)
    best = np.take_along_axis(cand, margin.argmax(-1)[..., None], -1)[..., 0]
    return np.where(k[:, None] > 0, best, theta)  # no defender left: straight in


def step(s: State, actions: np.ndarray, dt: float = DT, eps: float = EPS) -> State:
    """Advance every game one step, in place: defenders move by `actions` (B, N) in
    {-1, 0, +1}, intruders move toward their targets, then captures (closest pairs first,
    at most one per defender and per intruder), then breaches."""
    a = np.clip(np.asarray(actions), -1, 1)
    s.phi = np.where(s.d_alive, s.phi + a * dt, s.phi)
    beta = intruder_targets(s.phi, s.d_alive, s.p)
    tgt = np.stack([np.cos(beta), np.sin(beta)], -1)
    to = tgt - s.p
    dist = np.linalg.norm(to, axis=-1)
    arrive = s.i_alive & (dist <= dt)
    move = np.where(arrive[..., None], to, to / np.maximum(dist, 1e-12)[..., None] * dt)
    s.p = np.where(s.i_alive[..., None], s.p + move, s.p)

    # Captures: repeatedly take each game's closest live pair while it is within eps.
    dpos = np.stack([np.cos(s.phi), np.sin(s.phi)], -1)  # (B, N, 2)
    gap = np.linalg.norm(dpos[:, :, None, :] - s.p[:, None, :, :], axis=-1)  # (B, N, M)
    gap = np.where(s.d_alive[:, :, None] & s.i_alive[:, None, :], gap, np.inf)
    B, N, M = gap.shape
    bi = np.arange(B)
    if M and N:
        while True:
            flat = gap.reshape(B, -1).argmin(1)
            d, j = flat // M, flat % M
            hit = gap[bi, d, j] <= eps
            if not hit.any():
                break
            b = bi[hit]
            s.d_alive[b, d[hit]] = False
            s.i_alive[b, j[hit]] = False
            s.captures[b] += 1
            gap[b, d[hit], :] = np.inf
            gap[b, :, j[hit]] = np.inf

    breach = s.i_alive & (arrive | (np.hypot(s.p[..., 0], s.p[..., 1]) <= 1.0))
    s.i_alive &= ~breach
    s.breaches += breach.sum(1)
    s.t += 1
    return s
