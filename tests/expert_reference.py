"""The expert's matching written plainly: the reference that sim.expert must match tie for tie.

Many expert states have several exactly tied optimal matchings, and floating-point rounding picks
the labels, so sim.expert's fast solver must repeat this arithmetic, not merely find an optimum.
This is the straightforward lock-step version (np.where masks, one search per row index, one
batch for the whole input).
"""

from __future__ import annotations

import numpy as np

from sim.expert import _check
from sim.oneonone import EPS


def pair_values(phi: np.ndarray, p: np.ndarray) -> np.ndarray:
    """V (..., N, M) for phi (..., N), p (..., M, 2)."""
    px, py = p[..., None, :, 0], p[..., None, :, 1]
    r2 = px * px + py * py
    r = np.sqrt(r2)
    half = np.arccos(1.0 / np.maximum(r, 1.0 + 1e-12))
    d_tan = np.sqrt(np.maximum(r2 - 1.0, 0.0))
    f = phi[..., :, None]
    delta = np.arctan2(py, px) - f
    delta -= (2 * np.pi) * np.rint(delta / (2 * np.pi))
    a1 = np.abs(delta + half)
    a2 = np.abs(delta - half)
    m = np.maximum(np.minimum(a1, 2 * np.pi - a1), np.minimum(a2, 2 * np.pi - a2)) - d_tan
    dp = np.cos(f) * px + np.sin(f) * py
    m_anti = np.pi - np.sqrt(np.maximum(r2 + 1.0 + 2.0 * dp, 0.0))
    return np.where(dp <= -1.0, np.maximum(m, m_anti), m)


def hungarian(cost: np.ndarray) -> np.ndarray:
    """Min-cost perfect assignment of square matrices (e-maxx potentials, column-reduction start).
    cost (B, K, K) -> col of each row (B, K)."""
    B, K, _ = cost.shape
    if K == 0:
        return np.zeros((B, 0), dtype=np.intp)
    K1 = K + 1
    a = np.zeros((B, K1, K1))
    a[:, 1:, 1:] = cost
    u = np.zeros((B, K1))
    v = np.zeros((B, K1))
    p = np.zeros((B, K1), dtype=np.intp)
    way = np.zeros((B, K1), dtype=np.intp)
    j_end = np.zeros(B, dtype=np.intp)
    v[:, 1:] = cost.min(1)
    arg = cost.argmin(1) + 1
    bi = np.arange(B)
    taken = np.zeros((B, K1), dtype=bool)
    for j in range(1, K1):
        r = arg[:, j - 1]
        ok = ~taken[bi, r]
        p[ok, j] = r[ok]
        taken[bi[ok], r[ok]] = True
    for i in range(1, K1):
        ids = np.flatnonzero(~taken[:, i])
        if ids.size == 0:
            continue
        p[ids, 0] = i
        wu, wv, wp, wway = u[ids], v[ids], p[ids], way[ids]
        j0 = np.zeros(len(ids), dtype=np.intp)
        minv = np.full((len(ids), K1), np.inf)
        used = np.zeros((len(ids), K1), dtype=bool)
        rused = np.zeros((len(ids), K1), dtype=bool)
        start = ids
        while True:
            bi = np.arange(len(ids))
            used[bi, j0] = True
            i0 = wp[bi, j0]
            rused[bi, i0] = True
            cur = a[ids, i0] - wu[bi, i0][:, None] - wv
            better = (cur < minv) & ~used
            minv = np.where(better, cur, minv)
            wway = np.where(better, j0[:, None], wway)
            masked = np.where(used, np.inf, minv)
            j0 = masked.argmin(1)
            delta = masked[bi, j0][:, None]
            wu = wu + np.where(rused, delta, 0.0)
            wv = wv - np.where(used, delta, 0.0)
            minv = minv - np.where(used, 0.0, delta)
            done = wp[bi, j0] == 0
            if done.any():
                d = ids[done]
                u[d], v[d], way[d], j_end[d] = wu[done], wv[done], wway[done], j0[done]
                if done.all():
                    break
                k = ~done
                ids, j0, minv, used, rused = ids[k], j0[k], minv[k], used[k], rused[k]
                wu, wv, wp, wway = wu[k], wv[k], wp[k], wway[k]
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
    col_of_row = np.zeros((B, K1), dtype=np.intp)
    col_of_row[np.arange(B)[:, None], p[:, 1:]] = np.arange(1, K1)[None, :]
    return col_of_row[:, 1:] - 1


def assign(defender_angles, intruder_xy, defender_mask=None, intruder_mask=None, eps: float = EPS) -> np.ndarray:
    """sim.expert.assign, in one batch: (..., N) intruder index or -1."""
    phi, p, dm, im = _check(defender_angles, intruder_xy, defender_mask, intruder_mask)
    V = pair_values(phi, p)
    win = (V < eps) & dm[..., :, None] & im[..., None, :]
    lead, (N, M) = V.shape[:-2], V.shape[-2:]
    if N == 0 or M == 0:
        return np.full(lead + (N,), -1, dtype=np.int64)
    K = max(N, M)
    Vf, wf = V.reshape(-1, N, M), win.reshape(-1, N, M)
    margin = np.where(wf, eps - Vf, 0.0)
    big = 1.0 + K * (margin.max() if margin.size else 0.0)
    cost = np.zeros((Vf.shape[0], K, K))
    cost[:, :N, :M] = np.where(wf, -(big + margin), 0.0)
    col = hungarian(cost)[:, :N]
    bi = np.arange(Vf.shape[0])[:, None]
    matched = (col < M) & wf[bi, np.arange(N)[None, :], np.minimum(col, M - 1)]
    return np.where(matched, col, -1).reshape(lead + (N,))
