"""The centralized expert (the paper's Phi_c): maximum matching on the win graph.

Edge (d, j) exists when defender d wins the 1-vs-1 game against intruder j (V < eps).
Among maximum-cardinality matchings we take the one with the largest total margin
sum(eps - V): a min-cost assignment with cost -(C + margin) on edges and 0 elsewhere,
where C exceeds any possible total margin, so cardinality always wins.

The assignment is a Hungarian algorithm (shortest augmenting paths, Jonker-Volgenant
potentials) run in lock step over a batch of states: every numpy call handles all
states at once, so there is no per-state Python loop. A big batch is solved CHUNK
states at a time, with C taken from the whole batch, so chunking never changes a label.
"""

from __future__ import annotations

import numpy as np

from sim.oneonone import EPS, HOLD_TOL, chase, heading, pair_values

CHUNK = 2048  # states per lock-step batch: bigger batches fall out of cache, smaller ones pay numpy's per-call cost


def _hungarian(cost: np.ndarray) -> np.ndarray:
    """Min-cost perfect assignment of square matrices. cost (B, K, K) -> col of each row (B, K).

    The expert's cost has many exactly tied optima (swapping two defenders that run the same way
    round leaves the total margin unchanged), so floating-point rounding picks the labels. Every
    state therefore goes through the same arithmetic as a plain e-maxx Hungarian, in the same order;
    what is fast here is only how numpy is driven: masks are applied by arithmetic (numpy's masked
    `where` mispredicts a branch per element on random masks), a state's searches are grouped by
    rank (its first free row, its second, ...) so each pass is dense, and the per-state search
    arrays are packed so dropping finished states is two gathers.
    """
    B, K, _ = cost.shape
    if K == 0:
        return np.zeros((B, 0), dtype=np.intp)
    K1 = K + 1
    a = np.zeros((B, K1, K1))
    a[:, 1:, 1:] = cost  # 1-based rows/cols; column 0 is the virtual start
    arows = a.reshape(B * K1, K1)
    u = np.zeros((B, K1))  # row potentials
    v = np.zeros((B, K1))  # column potentials
    p = np.zeros((B, K1), dtype=np.intp)  # p[:, j] = row matched to column j (0: none)
    # Column reduction (Jonker-Volgenant init): v_j = min_i c_ij keeps every reduced cost >= 0,
    # and each column's argmin row, if still free, is matched at reduced cost 0. Potentials
    # stay feasible and tight, so the result is still an optimum; only rows left free need
    # a shortest-path search. (A loop of minimums: numpy reduces a short middle axis slowly.)
    vmin = cost[:, 0].copy()
    for i in range(1, K):
        np.minimum(vmin, cost[:, i], out=vmin)
    v[:, 1:] = vmin
    arg = cost.argmin(1) + 1  # (B, K): 1-based row of each column's minimum
    bi = np.arange(B)
    taken = np.zeros((B, K1), dtype=bool)  # rows matched so far
    for j in range(1, K1):
        r = arg[:, j - 1]
        ok = ~taken[bi, r]
        p[ok, j] = r[ok]
        taken[bi[ok], r[ok]] = True
    # Each state searches from its free rows in row order; pass s runs every state's s-th one.
    st, row = np.nonzero(~taken[:, 1:])  # sorted by state, then row
    nfree = np.bincount(st, minlength=B)
    rank = np.arange(len(st)) - (np.cumsum(nfree) - nfree)[st]
    by_rank = np.argsort(rank, kind="stable")
    bounds = np.searchsorted(rank[by_rank], np.arange(int(nfree.max(initial=0)) + 1))
    for s in range(len(bounds) - 1):
        sel = by_rank[bounds[s]:bounds[s + 1]]
        start = st[sel]
        p[start, 0] = row[sel] + 1
        _search(arows, u, v, p, start, K1)
    # Invert p over the real columns only: p[:, 0] still holds the last searched row, and a
    # duplicate index in a fancy assignment leaves the winning write unspecified.
    col_of_row = np.zeros((B, K1), dtype=np.intp)
    col_of_row[np.arange(B)[:, None], p[:, 1:]] = np.arange(1, K1)[None, :]
    return col_of_row[:, 1:] - 1


def _search(arows: np.ndarray, u: np.ndarray, v: np.ndarray, p: np.ndarray, start: np.ndarray, K1: int) -> None:
    """Dijkstra from row p[b, 0] of each state b in `start`, then augment; updates u, v, p in place."""
    n = len(start)
    # Per-state planes, each contiguous (numpy is several times slower on strided views), stacked
    # so that dropping finished states is one take per stack. Floats: the potential of the row each
    # tree column brought in (column 0: the start row; a row joins the tree once, with the column
    # it is matched to), column potentials, 1 for the columns in the tree (else 0), minv, and inf
    # for the columns in the tree (else 0). Small ints: p and way (the predecessor column).
    F = np.zeros((5, n, K1))
    F[1], F[3] = v[start], np.inf
    small = np.int8 if K1 < 128 else np.intp
    I = np.zeros((2, n, K1), dtype=small)
    I[0] = p[start]
    finished: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []  # (states, F[:3], way, j_end)
    ids = start
    j0 = np.zeros(n, dtype=np.intp)
    uflat = u.reshape(-1)
    base = np.arange(n) * K1
    while True:
        plane = n * K1
        q = base + j0  # this column's slot in a plane
        flat = F.reshape(-1)
        flat[q + 2 * plane] = 1.0
        flat[q + 3 * plane] = np.inf  # minv
        flat[q + 4 * plane] = np.inf
        i0 = I.reshape(-1)[q].astype(np.intp)
        rows = ids * K1 + i0
        u0 = uflat[rows]  # row i0 joins the tree with its potential as it stands
        flat[q] = u0
        uc, wv, used, minv, used_inf = F
        cur = np.take(arows, rows, axis=0)  # reduced costs from row i0, (a - u) - v, as a plain Hungarian
        cur -= u0[:, None]
        cur -= wv
        cur += used_inf  # columns in the tree never improve
        better = cur < minv
        np.minimum(minv, cur, out=minv)
        wway = I[1]
        wway += (j0.astype(small)[:, None] - wway) * better
        j0 = minv.argmin(1)
        q = base + j0
        delta = flat[q + 3 * plane][:, None]
        step = delta * used  # delta on the tree, 0 elsewhere
        uc += step
        wv -= step
        minv -= delta  # in-tree columns stay inf
        done = I.reshape(-1)[q] == 0  # reached a free column
        if done.any():
            fin = np.flatnonzero(done)
            finished.append((ids[fin], np.take(F[:3], fin, axis=1), np.take(I[1], fin, axis=0), j0[fin]))
            if len(fin) == n:
                break
            keep = np.flatnonzero(~done)
            F, I = np.take(F, keep, axis=1), np.take(I, keep, axis=1)
            ids, j0 = ids[keep], j0[keep]
            n = len(ids)
            base = np.arange(n) * K1
    st = np.concatenate([f[0] for f in finished])
    uc, wv, used = np.concatenate([f[1] for f in finished], axis=1)
    way = np.concatenate([f[2] for f in finished])
    j = np.concatenate([f[3] for f in finished])
    # New potentials: the tree's rows (each column's row as matched before this search) and columns.
    k, c = np.nonzero(used)
    u[st[k], p[st[k], c]] = uc[k, c]
    v[st] = wv
    # Augment along the alternating path back to column 0.
    sp = p[st]
    act = np.arange(len(st))
    while act.size:
        j1 = way[act, j[act]].astype(np.intp)
        sp[act, j[act]] = sp[act, j1]
        j[act] = j1
        act = act[j1 != 0]
    p[st] = sp


def _margins(defender_angles, intruder_xy, defender_mask, intruder_mask, eps):
    """Pairwise values and the win graph, both (..., N, M), computed CHUNK states at a time (the
    (B, N, M) temporaries of a big batch would not stay in cache)."""
    phi, p = np.asarray(defender_angles), np.asarray(intruder_xy)
    lead, N, M = phi.shape[:-1], phi.shape[-1], p.shape[-2]
    B = int(np.prod(lead))
    phi_f, p_f = phi.reshape(B, N), p.reshape(B, M, 2)
    V = np.empty((B, N, M), dtype=np.result_type(phi, p, np.float16))  # the dtype pair_values would give
    for s in range(0, B, CHUNK):
        pair_values(phi_f[s:s + CHUNK], p_f[s:s + CHUNK], out=V[s:s + CHUNK])
    V = V.reshape(lead + (N, M))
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
    """Core matching on precomputed values. V, win (..., N, M) -> (..., N) intruder or -1.

    Solved CHUNK states at a time. `big` comes from the whole batch, as one unchunked solve would
    take it: it enters the rounding that breaks exact ties, so chunking must not change it.
    """
    lead, (N, M) = V.shape[:-2], V.shape[-2:]
    if N == 0 or M == 0:
        return np.full(lead + (N,), -1, dtype=np.int64)
    K = max(N, M)
    Vf = V.reshape(-1, N, M)
    wf = win.reshape(-1, N, M)
    B = Vf.shape[0]
    margin = np.where(wf, eps - Vf, 0.0)  # where, not a product: unchecked callers may leave NaN off the graph
    big = 1.0 + K * (margin.max() if margin.size else 0.0)
    out = np.empty((B, N), dtype=np.int64)
    for s in range(0, B, CHUNK):
        w = wf[s:s + CHUNK]
        cost = np.zeros((len(w), K, K))
        # np.where(w, -(big + margin), 0.0) by arithmetic (where is slow on random masks); the same
        # values, down to the sign of the zeros.
        cost[:, :N, :M] = 0.0 - (big + margin[s:s + CHUNK]) * w
        col = _hungarian(cost)[:, :N]  # (chunk, N)
        bi = np.arange(len(w))[:, None]
        matched = (col < M) & w[bi, np.arange(N)[None, :], np.minimum(col, M - 1)]
        out[s:s + CHUNK] = np.where(matched, col, -1)
    return out.reshape(lead + (N,))


def assign(defender_angles, intruder_xy, defender_mask=None, intruder_mask=None, eps: float = EPS):
    """Index of each defender's intruder under the expert matching, or -1 (not employed).

    defender_angles (..., N), intruder_xy (..., M, 2), masks (..., N) / (..., M) -> (..., N).
    """
    phi, p, dm, im = _check(defender_angles, intruder_xy, defender_mask, intruder_mask)
    V, win = _margins(phi, p, dm, im, eps)
    return _assign(V, win, eps)


def expert_actions(
    defender_angles, intruder_xy, defender_mask=None, intruder_mask=None,
    eps: float = EPS, hold_tol: float = HOLD_TOL, checked: bool = True,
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
    N, M = V.shape[-2:]
    B = int(np.prod(j.shape[:-1]))
    act = np.zeros((B, N), dtype=np.int64)
    if N and M:
        # Headings CHUNK states at a time too: one pass over a big batch falls out of cache.
        phi_f, p_f, j_f = phi.reshape(B, N), p.reshape(B, M, 2), j.reshape(B, N)
        for s in range(0, B, CHUNK):
            f, jc = phi_f[s:s + CHUNK], j_f[s:s + CHUNK]
            pj = np.take_along_axis(p_f[s:s + CHUNK], np.maximum(jc, 0)[..., None], axis=-2)  # (chunk, N, 2)
            act[s:s + CHUNK] = np.where(jc >= 0, chase(f, heading(f, pj), hold_tol), 0)
    return act.reshape(j.shape), employed
