"""The 1-vs-1 perimeter game with equal speeds (Shishika and Kumar, CDC 2018).

The intruder at polar (r, theta) can breach at any perimeter point beta with
|beta - theta| <= acos(1/r). The arrival margin of beta against a defender at phi is
    m(beta) = arc(phi, beta) - |p - (cos beta, sin beta)|
(defender time minus intruder time) and the game value is V = max_beta m(beta).
Inside the reachable interval |d dist / d beta| < 1 while arc has slope +-1, so m is
monotone between the kinks of arc: the maximum is at one of the two tangent points or
at the point opposite the defender. The defender wins iff V < eps.

Everything broadcasts: angles (...), positions (..., 2).
"""

from __future__ import annotations

import numpy as np

EPS = 0.1  # capture radius
HOLD_TOL = 0.005  # chase: the arc (rad) to its heading within which a defender holds (expert, baselines, labels)
_UNREACHABLE = np.array([0.0, -np.inf])  # indexed by "unreachable": a mask applied without np.where


def wrap(a: np.ndarray) -> np.ndarray:
    """Angle wrapped to [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def arc(phi: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """Shorter arc length between perimeter angles phi and beta."""
    return np.abs(wrap(beta - phi))


def check_inputs(defender_angle, intruder_xy) -> tuple[np.ndarray, np.ndarray]:
    """Validate and convert; raises ValueError with a plain message."""
    phi = np.asarray(defender_angle, dtype=np.float64)
    p = np.asarray(intruder_xy, dtype=np.float64)
    if p.ndim == 0 or p.shape[-1] != 2:
        raise ValueError(f"intruder_xy must have shape (..., 2), got {p.shape}")
    if not np.all(np.isfinite(phi)):
        raise ValueError("defender_angle contains NaN or inf")
    if not np.all(np.isfinite(p)):
        raise ValueError("intruder_xy contains NaN or inf")
    try:
        np.broadcast_shapes(phi.shape, p.shape[:-1])
    except ValueError:
        raise ValueError(
            f"shapes do not broadcast: defender_angle {phi.shape} vs intruder_xy {p.shape}"
        ) from None
    r = np.hypot(p[..., 0], p[..., 1])
    if np.any(r <= 1.0):
        raise ValueError("intruder positions must lie outside the unit disc (|p| > 1)")
    return phi, p


def solve(phi: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unchecked core: (V, beta_star), the value and the intruder's best breaching point."""
    V, beta, _, _ = _solve(phi, p)
    return V, beta


def heading(phi: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Unchecked: the perimeter angle the defender runs toward, along the shorter arc.

    That is the intruder's best breaching point, except when it is the point opposite the
    defender: both arcs are then pi long and the sign of wrap(beta - phi) is rounding noise
    that flips from step to step. There V = pi - |p + d| and dV/dphi = r sin(phi - theta) / |p + d|,
    so V falls fastest when the defender moves toward the intruder's own angle theta.
    """
    _, beta, anti, theta = _solve(phi, p)
    return np.where(anti, theta, beta)


def _solve(phi, p):
    """(V, beta_star, antipode is optimal, theta)."""
    px, py = p[..., 0], p[..., 1]
    r = np.maximum(np.hypot(px, py), 1.0 + 1e-12)
    theta = np.arctan2(py, px)
    half = np.arccos(1.0 / r)  # half-width of the reachable interval
    d_tan = np.sqrt(r * r - 1.0)  # distance to either tangent point
    b_lo, b_hi = theta - half, theta + half
    m_lo = arc(phi, b_lo) - d_tan
    m_hi = arc(phi, b_hi) - d_tan
    # The point opposite the defender, if the intruder can reach it.
    off = wrap(phi + np.pi - theta)
    m_anti = np.where(
        np.abs(off) <= half, np.pi - np.sqrt(np.maximum(r * r + 1 - 2 * r * np.cos(off), 0.0)), -np.inf
    )
    best_hi = m_hi >= m_lo
    V = np.where(best_hi, m_hi, m_lo)
    beta = np.where(best_hi, b_hi, b_lo)
    anti = m_anti > V
    V = np.where(anti, m_anti, V)
    beta = np.where(anti, theta + off, beta)
    return V, beta, anti, theta


def pair_values(phi: np.ndarray, p: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Unchecked fast path for all pairs: phi (..., N), p (..., M, 2) -> V (..., N, M).

    Same value as `solve`, with the per-intruder terms computed once and the pairwise
    part kept to cheap arithmetic (this labels the training data). The pairwise steps run
    in place and mask by arithmetic, not np.where (slow on random masks); `out`, if
    given, receives V.
    """
    px, py = p[..., None, :, 0], p[..., None, :, 1]  # (..., 1, M)
    r2 = px * px + py * py
    r = np.sqrt(r2)
    half = np.arccos(1.0 / np.maximum(r, 1.0 + 1e-12))
    d_tan = np.sqrt(np.maximum(r2 - 1.0, 0.0))
    f = phi[..., :, None]  # (..., N, 1)
    delta = np.subtract(np.arctan2(py, px), f, out=out)  # (..., N, M)
    t = delta / (2 * np.pi)
    np.rint(t, out=t)
    t *= 2 * np.pi
    delta -= t  # now in [-pi, pi]
    a1 = np.add(delta, half, out=t)
    np.abs(a1, out=a1)
    a2 = delta
    a2 -= half
    np.abs(a2, out=a2)
    w = 2 * np.pi - a1
    np.minimum(a1, w, out=a1)
    np.subtract(2 * np.pi, a2, out=w)
    np.minimum(a2, w, out=a2)
    m = np.maximum(a1, a2, out=a2)
    m -= d_tan
    # Opposite point reachable iff cos(angle to it) >= 1/r, i.e. d . p <= -1.
    dp = np.multiply(np.cos(f), px, out=a1)
    dp += np.sin(f) * py
    far = (dp > -1.0).view(np.int8)
    dp *= 2.0
    m_anti = np.add(r2 + 1.0, dp, out=dp)
    np.maximum(m_anti, 0.0, out=m_anti)
    np.sqrt(m_anti, out=m_anti)
    np.subtract(np.pi, m_anti, out=m_anti)
    m_anti += _UNREACHABLE.take(far)  # + 0 where the opposite point is reachable, else -inf
    return np.maximum(m, m_anti, out=m)


def value(defender_angle, intruder_xy) -> np.ndarray:
    """1-vs-1 game value V (defender arrival time minus intruder arrival time)."""
    phi, p = check_inputs(defender_angle, intruder_xy)
    return solve(phi, p)[0]


def best_breach(defender_angle, intruder_xy) -> np.ndarray:
    """The intruder's optimal breaching angle against this defender."""
    phi, p = check_inputs(defender_angle, intruder_xy)
    return solve(phi, p)[1]


def defender_wins(defender_angle, intruder_xy, eps: float = EPS) -> np.ndarray:
    """True where the defender captures the intruder under optimal play: V < eps."""
    if not (np.isfinite(eps) and eps >= 0):
        raise ValueError(f"eps must be a finite number >= 0, got {eps}")
    return value(defender_angle, intruder_xy) < eps


def chase(phi: np.ndarray, beta: np.ndarray, hold_tol: float) -> np.ndarray:
    """Defender action along the shorter arc toward beta: -1, 0 (on the spot) or +1.
    Pass beta = heading(phi, p) to play the 1-vs-1 strategy."""
    diff = wrap(beta - phi)
    act = np.where(diff >= 0, 1, -1)
    return np.where(np.abs(diff) <= hold_tol, 0, act).astype(np.int64)
