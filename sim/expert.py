"""The centralized expert (the paper's Phi_c): maximum matching on the win graph.

Edge (d, j) exists when defender d wins the 1-vs-1 game against intruder j (V < eps).
Among maximum-cardinality matchings we take the one with the largest total margin
sum(eps - V): a min-cost assignment with cost -(C + margin) on edges and 0 elsewhere,
where C exceeds any possible total margin, so cardinality always wins.

The assignment is a Hungarian algorithm (shortest augmenting paths, Jonker-Volgenant
potentials) run in lock step over a batch of states: every numpy call handles all
states at once, so there is no per-state Python loop.
"""

from __future__ import annotations

import numpy as np

from sim.oneonone import EPS, chase, heading, pair_values


def _hungarian(cost: np.ndarray) -> np.ndarray:
    """Min-cost perfect assignment of square matrices. cost (B, K, K) -> col of each row (B, K)."""
    B, K, _ = cost.shape
    if K == 0:
        return np.zeros((B, 0), dtype=np.intp)
    K1 = K + 1
    a = np.zeros((B, K1, K1))
    a[:, 1:, 1:] = cost  # 1-based rows/cols; column 0 is the virtual start
    u = np.zeros((B, K1))  # row potentials
    v = np.zeros((B, K1))  # column potentials
    p = np.zeros((B, K1), dtype=np.intp)  # p[:, j] = row matched to column j (0: none)
    way = np.zeros((B, K1), dtype=np.intp)  # predecessor column on the shortest path
    j_end = np.zeros(B, dtype=np.intp)  # the free column each search ends at
    # Column reduction (Jonker-Volgenant init): v_j = min_i c_ij keeps every reduced cost >= 0,
    # and each column's argmin row, if still free, is matched at reduced cost 0. Potentials
    # stay feasible and tight, so the result is still an optimum; only rows left free need
    # a shortest-path search (in the expert's cost most rows are matched here).
    v[:, 1:] = cost.min(1)
    arg = cost.argmin(1) + 1  # (B, K): 1-based row of each column's minimum
    bi = np.arange(B)
    taken = np.zeros((B, K1), dtype=bool)  # rows matched so far
    for j in range(1, K1):
        r = arg[:, j - 1]
        ok = ~taken[bi, r]
        p[ok, j] = r[ok]
        taken[bi[ok], r[ok]] = True
    for i in range(1, K1):
        # Dijkstra from row i, on the states where row i is free and whose search still
        # runs. That set shrinks fast, so it is compacted as states finish (gathers beat
        # masked no-ops).
        ids = np.flatnonzero(~taken[:, i])
        if ids.size == 0:
            continue
        p[ids, 0] = i
        wu, wv, wp, wway = u[ids], v[ids], p[ids], way[ids]
        j0 = np.zeros(len(ids), dtype=np.intp)
        minv = np.full((len(ids), K1), np.inf)
        used = np.zeros((len(ids), K1), dtype=bool)  # columns in the tree
        rused = np.zeros((len(ids), K1), dtype=bool)  # rows in the tree
        start = ids
        while True:
            bi = np.arange(len(ids))
            used[bi, j0] = True
            i0 = wp[bi, j0]
            rused[bi, i0] = True
            cur = a[ids, i0] - wu[bi, i0][:, None] - wv  # reduced costs from row i0
            better = (cur < minv) & ~used
            minv = np.where(better, cur, minv)
            wway = np.where(better, j0[:, None], wway)
            masked = np.where(used, np.inf, minv)
            j0 = masked.argmin(1)
            delta = masked[bi, j0][:, None]
            wu = wu + np.where(rused, delta, 0.0)
            wv = wv - np.where(used, delta, 0.0)
            minv = minv - np.where(used, 0.0, delta)
            done = wp[bi, j0] == 0  # reached a free column
            if done.any():
                d = ids[done]
                u[d], v[d], way[d], j_end[d] = wu[done], wv[done], wway[done], j0[done]
                if done.all():
                    break
                k = ~done
                ids, j0, minv, used, rused = ids[k], j0[k], minv[k], used[k], rused[k]
                wu, wv, wp, wway = wu[k], wv[k], wp[k], wway[k]
        # Augment along the alternating path back to column 0.
        sb = np.arange(len(start))
        j0 = j_end[start]
        sp, sway = p[start], way[start]
        aug = np.ones(len(start), dtype=bool)
        while aug.any():
            j1 = sway[sb, j0]
            sp[sb, j0] = np.where(aug, sp[sb, j1], sp[sb, j0])
            j0 = np.where(aug, j1, j0)
            aug &= j0 != 0
        p[start] = sp
    # Invert p over the real columns only: p[:, 0] still holds the last searched row, and a
    # duplicate index in a fancy assignment leaves the winning write unspecified.
    col_of_row = np.zeros((B, K1), dtype=np.intp)
    col_of_row[np.arange(B)[:, None], p[:, 1:]] = np.arange(1, K1)[None, :]
    return col_of_row[:, 1:] - 1


def _margins(defender_angles, intruder_xy, defender_mask, intruder_mask, eps):
    """Pairwise values and the win graph, both (..., N, M)."""
    V = pair_values(defender_angles, intruder_xy)
    win = (V < eps) & defender_mask[..., :, None] & intruder_mask[..., None, :]
    return V, win


def _check(defender_angles, intruder_xy, defender_mask, intruder_mask):
    phi = np.asarray(defender_angles, dtype=np.float64)
    p = np.asarray(intruder_xy, dtype=np.float64)
    if phi.ndim < 1:
        raise ValueError("defender_angles must have shape (..., N)")
    if p.ndim < 2 or p.shape[-1] != 2:
        raise ValueError(f"intruder_xy must have shape (..., M, 2), got {p.shape}")
    if phi.shape[:-1] != p.shape[:-2]:
        raise ValueError(
            f"leading dimensions differ: defender_angles {phi.shape} vs intruder_xy {p.shape}"
        )
    dm = np.ones(phi.shape, bool) if defender_mask is None else np.asarray(defender_mask, bool)
    im = np.ones(p.shape[:-1], bool) if intruder_mask is None else np.asarray(intruder_mask, bool)
    if dm.shape != phi.shape:
        raise ValueError(f"defender_mask shape {dm.shape} != defender_angles shape {phi.shape}")
    if im.shape != p.shape[:-1]:
        raise ValueError(f"intruder_mask shape {im.shape} != intruder_xy shape {p.shape[:-1]}")
    if not np.all(np.isfinite(phi[dm])):
        raise ValueError("defender_angles contains NaN or inf")
    pv = p[im]
    if not np.all(np.isfinite(pv)):
        raise ValueError("intruder_xy contains NaN or inf")
    if np.any(np.hypot(pv[:, 0], pv[:, 1]) <= 1.0):
        raise ValueError("intruder positions must lie outside the unit disc (|p| > 1)")
    # Masked-out slots may hold anything; give them a harmless position.
    p = np.where(im[..., None], p, 2.0)
    phi = np.where(dm, phi, 0.0)
    return phi, p, dm, im


def _assign(V, win, eps) -> np.ndarray:
    """Core matching on precomputed values. V, win (..., N, M) -> (..., N) intruder or -1."""
    lead, (N, M) = V.shape[:-2], V.shape[-2:]
    if N == 0 or M == 0:
        return np.full(lead + (N,), -1, dtype=np.int64)
    K = max(N, M)
    Vf = V.reshape(-1, N, M)
    wf = win.reshape(-1, N, M)
    margin = np.where(wf, eps - Vf, 0.0)
    big = 1.0 + K * (margin.max() if margin.size else 0.0)
    cost = np.zeros((Vf.shape[0], K, K))
    cost[:, :N, :M] = np.where(wf, -(big + margin), 0.0)
    col = _hungarian(cost)[:, :N]  # (B, N)
    bi = np.arange(Vf.shape[0])[:, None]
    matched = (col < M) & wf[bi, np.arange(N)[None, :], np.minimum(col, M - 1)]
    return np.where(matched, col, -1).reshape(lead + (N,))


def assign(defender_angles, intruder_xy, defender_mask=None, intruder_mask=None, eps: float = EPS):
    """Index of each defender's intruder under the expert matching, or -1 (not employed).

    defender_angles (..., N), intruder_xy (..., M, 2), masks (..., N) / (..., M) -> (..., N).
    """
    phi, p, dm, im = _check(defender_angles, intruder_xy, defender_mask, intruder_mask)
    V, win = _margins(phi, p, dm, im, eps)
    return _assign(V, win, eps)


def expert_actions(
    defender_angles, intruder_xy, defender_mask=None, intruder_mask=None,
    eps: float = EPS, hold_tol: float = 0.005, checked: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Expert actions (..., N) in {-1, 0, +1} and the employed mask (..., N).

    Employed defenders play the 1-vs-1 strategy against their intruder (sim.oneonone.heading:
    its best breaching point, or its angle when that point is opposite); the others hold
    (their label is "don't care"). `hold_tol` is the arc below which a defender stays put.
    """
    if checked:
        phi, p, dm, im = _check(defender_angles, intruder_xy, defender_mask, intruder_mask)
    else:
        phi, p, dm, im = defender_angles, intruder_xy, defender_mask, intruder_mask
    V, win = _margins(phi, p, dm, im, eps)
    j = _assign(V, win, eps)
    employed = j >= 0
    pj = np.take_along_axis(p, np.maximum(j, 0)[..., None], axis=-2)  # (..., N, 2)
    act = np.where(employed, chase(phi, heading(phi, pj), hold_tol), 0)
    return act, employed
