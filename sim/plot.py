"""Pictures of simulated games, like the paper's simulated-games figure.

Figures are built on matplotlib's Agg canvas directly (no pyplot), so this works headless and
never touches the global backend of whoever imports it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from sim.oneonone import EPS

ARC_OFFSET = 0.015  # radial offset per defender, so overlapping defender arcs stay visible


def _events(traj: dict, g: int, eps: float) -> tuple[list, list]:
    """Captures [(t, d, j)] and breaches [(t, j)] of game g, from who left the game when.

    Defenders only leave by capture, so at each step the dying defenders pair up with the
    dying intruders closest pairs first (the rule in sim.game.step); the rest breached.
    """
    phi, da, p, ia = traj["phi"][:, g], traj["d_alive"][:, g], traj["p"][:, g], traj["i_alive"][:, g]
    captures, breaches = [], []
    for t in range(1, len(phi)):
        dd = np.flatnonzero(da[t - 1] & ~da[t])
        dj = np.flatnonzero(ia[t - 1] & ~ia[t])
        left = set(dj.tolist())
        if dd.size and dj.size:
            pos = np.stack([np.cos(phi[t, dd]), np.sin(phi[t, dd])], -1)
            gap = np.linalg.norm(pos[:, None] - p[t, dj][None], axis=-1)
            while np.isfinite(gap).any():
                a, b = np.unravel_index(np.argmin(gap), gap.shape)
                if gap[a, b] > eps + 1e-9:
                    break
                captures.append((t, int(dd[a]), int(dj[b])))
                left.discard(int(dj[b]))
                gap[a, :] = np.inf
                gap[:, b] = np.inf
        breaches += [(t, j) for j in sorted(left)]
    return captures, breaches


def plot_game(traj: dict, game: int = 0, ax: Axes | None = None, title: str | None = None,
              eps: float = EPS) -> Axes:
    """Draw one recorded game: the perimeter, defender arcs (offset outward per defender),
    intruder paths, start positions, captures (x) and breaches (red dot).

    traj is sim.rollout.rollout(..., record=True).traj: phi (T+1, G, N), d_alive (T+1, G, N),
    p (T+1, G, M, 2), i_alive (T+1, G, M).
    """
    for k in ("phi", "d_alive", "p", "i_alive"):
        if k not in traj:
            raise ValueError(f"traj lacks {k!r}; record the rollout with record=True")
    G = traj["phi"].shape[1]
    if not 0 <= game < G:
        raise ValueError(f"game must be in [0, {G}), got {game}")
    if ax is None:
        fig = Figure(figsize=(6, 6))
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
    phi, da = traj["phi"][:, game], traj["d_alive"][:, game]
    p, ia = traj["p"][:, game], traj["i_alive"][:, game]
    N, M = phi.shape[1], p.shape[1]
    captures, breaches = _events(traj, game, eps)
    colors = [f"C{k % 10}" for k in range(N)]

    t = np.linspace(0, 2 * np.pi, 721)
    ax.fill(np.cos(t), np.sin(t), color="0.94", zorder=0)
    ax.plot(np.cos(t), np.sin(t), color="0.4", lw=1.2, zorder=1)

    for d in range(N):
        # Steps while alive, plus the step it was consumed on.
        last = int(da[:, d].sum()) if not da[:, d].all() else len(phi) - 1
        a = phi[: last + 1, d]
        rad = 1.0 + ARC_OFFSET * (d + 1)
        ax.plot(rad * np.cos(a), rad * np.sin(a), color=colors[d], lw=2.0, solid_capstyle="round", zorder=3)
        ax.plot(rad * np.cos(a[0]), rad * np.sin(a[0]), "o", color=colors[d], ms=7, mec="k", mew=0.6, zorder=5)

    for j in range(M):
        last = int(ia[:, j].sum()) if not ia[:, j].all() else len(p) - 1
        q = p[: last + 1, j]
        ax.plot(q[:, 0], q[:, 1], color="0.25", lw=1.0, ls="--", zorder=2)
        ax.plot(q[0, 0], q[0, 1], "^", color="w", mec="0.15", ms=7, mew=1.0, zorder=5)

    for tc, d, j in captures:
        ax.plot(*p[tc, j], "x", color=colors[d], ms=10, mew=2.5, zorder=6)
    for tb, j in breaches:
        ax.plot(*p[tb, j], "o", color="red", ms=7, zorder=6)

    handles = [
        Line2D([], [], color="C0", lw=2, label="defender path"),
        Line2D([], [], color="0.25", lw=1, ls="--", label="intruder path"),
        Line2D([], [], ls="", marker="o", color="C0", mec="k", label="defender start"),
        Line2D([], [], ls="", marker="^", color="w", mec="0.15", label="intruder start"),
        Line2D([], [], ls="", marker="x", color="k", mew=2, label=f"capture ({len(captures)})"),
        Line2D([], [], ls="", marker="o", color="red", label=f"breach ({len(breaches)})"),
    ]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.01), ncol=3, fontsize=8,
              frameon=False)
    lim = max(1.0 + ARC_OFFSET * (N + 1), float(np.abs(p[0][ia[0]]).max()) if ia[0].any() else 1.0) + 0.15
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if title is not None:
        ax.set_title(title)
    return ax


def save_game_plot(path: str | Path, n: int, seed: int, index: int, policy="expert",
                   fov: int = 360) -> Path:
    """Play game `index` of size n under `seed` with `policy` ("expert", "greedy",
    "engineered" or a team policy callable) and save its picture to `path`."""
    from sim.baselines import engineered, greedy
    from sim.rollout import rollout

    named = {"expert": "expert", "greedy": greedy, "engineered": engineered}
    if isinstance(policy, str):
        if policy not in named:
            raise ValueError(f"unknown policy {policy!r}; choose from {sorted(named)} or pass a callable")
        pol, name = named[policy], policy
    else:
        pol, name = policy, getattr(policy, "__name__", "policy")
    res = rollout(n, seed, indices=[index], policy=pol, fov=fov, record=True)
    fig = Figure(figsize=(6, 6.6))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    title = (f"{n} vs {n}, seed {seed}, game {index}: {name} ({fov} deg), "
             f"{int(res.captures[0])} captures, {int(res.breaches[0])} breaches")
    plot_game(res.traj, 0, ax=ax, title=title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path
