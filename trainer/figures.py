"""The paper's figures, drawn from real `trainer eval` results and exported models.

Results are the JSON files `trainer eval --json` writes; each figure picks the files it needs
by their fields (model, fov, width, drop), so the folder can hold any mix of runs.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from sim.expert import expert_actions  # noqa: E402
from sim.link import TICK_MS  # noqa: E402
from sim.observe import visible  # noqa: E402
from trainer.evaluate import BASELINES  # noqa: E402


def load_results(folder: Path) -> list[dict]:
    out = []
    for f in sorted(Path(folder).glob("*.json")):
        try:
            r = json.loads(f.read_text())
        except json.JSONDecodeError:
            continue
        if isinstance(r, dict) and "results" in r:
            r["_file"] = f.name
            out.append(r)
    return out


def _label(r: dict) -> str:
    m = str(r["model"]).rstrip("/").split("/")[-1]
    return m if m in BASELINES else f"learned {m}"


def mean_ratio(r: dict, max_n: int = 9) -> float:
    rows = [x for x in r["results"] if x["n"] <= max_n]
    e = sum(x["expert_captures"] for x in rows)
    return sum(x["policy_captures"] for x in rows) / e if e else float("nan")


def size_lines(results: list[dict], models_dir: Path) -> list[dict]:
    """The results the team-size figure draws: sizes_<baseline>.json, and sizes_<model>.json for each model
    folder in models_dir, named by that folder (the file holds the shipped weights' figures, whatever path they
    were evaluated from). Other sizes_* files (sizes_fov360-w1-n9.json: fov360-w1 before its fine-tune) are left
    out."""
    out = []
    for r in results:
        if not r["_file"].startswith("sizes_"):
            continue
        name = r["_file"].removeprefix("sizes_").removesuffix(".json")
        if r["model"] in BASELINES:
            out.append(r)
        elif (models_dir / name).is_dir():
            out.append({**r, "model": name})
    return out


def plot_sizes(results: list[dict], path: Path) -> Path:
    """Average captures in n vs n games, every policy beside the expert."""
    fig, ax = plt.subplots(figsize=(6, 4))
    expert_drawn = False
    for r in results:
        ns = [x["n"] for x in r["results"]]
        if not expert_drawn:
            ax.plot(ns, [x["expert_captures"] for x in r["results"]], "k-", lw=2, label="expert")
            expert_drawn = True
        if r["model"] != "expert":
            ax.plot(ns, [x["policy_captures"] for x in r["results"]], "o-", ms=3,
                    label=f"{_label(r)} ({r['fov']} deg)")
    ax.plot([], [])
    ax.set_xlabel("team size n (n vs n)")
    ax.set_ylabel("mean captures")
    ax.axvline(9.5, color="grey", ls=":", lw=1)
    ax.text(9.6, ax.get_ylim()[0] + 0.3, "most models trained on n <= 9", color="grey", fontsize=8)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def plot_widths(results: list[dict], path: Path) -> Path:
    """Capture ratio (n <= 9) against message width, one line per network and field of view. A file named
    width_scan_* holds the scan network's sweep; other width_* files the Deep-Sets network's."""
    fig, ax = plt.subplots(figsize=(5.6, 3.8))
    colors = {360: "C0", 180: "C1"}
    for net, scan, style in (("scan", True, "o-"), ("Deep-Sets", False, "s--")):
        for fov in (360, 180):
            pts = sorted((r["width"], mean_ratio(r)) for r in results
                         if r["fov"] == fov and r["width"] is not None and r["_file"].startswith("width_scan_") == scan)
            if pts:
                ax.plot(*zip(*pts, strict=True), style, color=colors[fov], label=f"{net}, {fov} deg")
    ax.axhline(1.0, color="k", lw=1, label="expert")
    ax.set_xlabel("message width w (8-bit values)")
    ax.set_ylabel("captures / expert (n = 3, 6, 9)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def plot_drop(results: list[dict], path: Path) -> Path:
    """Capture ratio (n <= 9) against message drop rate, one line per model."""
    fig, ax = plt.subplots(figsize=(5, 3.6))
    by_model: dict[str, list] = {}
    for r in results:
        by_model.setdefault(_label(r) + (f" (trained p={r['comm_dropout']})" if r.get("comm_dropout") else ""),
                            []).append((r["drop"], mean_ratio(r)))
    for name, pts in sorted(by_model.items()):
        ax.plot(*zip(*sorted(pts), strict=True), "o-", label=name)
    ax.set_xlabel("message drop probability")
    ax.set_ylabel("captures / expert (n = 1..9)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def plot_radio(results: list[dict], path: Path) -> Path:
    """Captures / expert against the radio's range, one panel per team size, one line per policy."""
    lines: dict[str, dict[int, list]] = {}
    for r in results:
        name = r["_file"][len("radio_"):].rsplit("_", 1)[0] if r.get("radio") else "greedy"
        for row in r["results"]:
            R = r["radio"]["range"] if r.get("radio") else None
            lines.setdefault(name, {}).setdefault(row["n"], []).append((R, row["ratio"]))
    fig, panels = _size_panels(lines)
    for ax, n in panels:
        for name, by in sorted(lines.items()):
            pts = by.get(n, [])
            if name == "greedy" and pts:
                ax.axhline(pts[0][1], color="grey", ls=":", label="greedy (no messages)")
            elif pts:
                ax.plot(*zip(*sorted(pts), strict=True), "o-", label=name, ms=4)
        ax.set_xlabel("radio range R (chord distance; 2 = everyone)")
        ax.invert_xaxis()
    return _save_panels(fig, panels, path)


def _size_panels(lines: dict[str, dict[int, list]]):
    """One panel per team size that `lines` ({name: {n: points}}) holds: the figure and [(axes, n)]."""
    sizes = sorted({n for by in lines.values() for n in by})
    fig, axes = plt.subplots(1, len(sizes), figsize=(4.5 * len(sizes), 3.8), sharey=True, squeeze=False)
    for ax, n in zip(axes[0], sizes, strict=True):
        ax.set_title(f"n = {n}")
        ax.grid(alpha=0.3)
    return fig, list(zip(axes[0], sizes, strict=True))


def _save_panels(fig, panels: list, path: Path) -> Path:
    panels[0][0].set_ylabel("captures / expert")
    panels[-1][0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def plot_latency(results: list[dict], path: Path) -> Path:
    """Captures / expert against message latency (in ms and ticks), one panel per team size, one line per model."""
    lines: dict[str, dict[int, list]] = {}
    tick = TICK_MS  # a results file without tick_ms played the default
    for r in results:
        name = r["_file"][len("latency_"):].rsplit("_", 1)[0]
        tick = r.get("tick_ms") or tick
        for row in r["results"]:
            lines.setdefault(name, {}).setdefault(row["n"], []).append((r["link"]["latency_ms"], row["ratio"]))
    fig, panels = _size_panels(lines)
    for ax, n in panels:
        for name, by in sorted(lines.items()):
            if by.get(n):
                ax.plot(*zip(*sorted(by[n]), strict=True), "o-", label=name, ms=4)
        ax.set_xlabel(f"message latency (ms; one tick = {tick:g} ms)")
        top = ax.secondary_xaxis("top", functions=(lambda x: x / tick, lambda t: t * tick))
        top.set_xlabel("ticks")
    return _save_panels(fig, panels, path)


def probes_of(man: dict) -> list[dict]:
    """A manifest's training probes; a fine-tuned model's (--init) start with those of the run it started from."""
    before = (man.get("training", {}).get("init") or {}).get("evaluation") or {}
    return before.get("probes", []) + man.get("evaluation", {}).get("probes", [])


def plot_training(models: dict[str, dict], path: Path) -> Path:
    """Closed-loop probe ratio (paired with the expert) against training wall time, from the manifests."""
    fig, ax = plt.subplots(figsize=(6, 3.8))
    for (name, man), color in zip(sorted(models.items()), plt.rcParams["axes.prop_cycle"].by_key()["color"],
                                  strict=False):
        probes = probes_of(man)
        t = [p["wall_s"] / 60 for p in probes]
        for n, style in (("9", "o-"), ("15", "s:")):
            ax.plot(t, [p["ratio"][n] for p in probes], style, color=color, ms=4, label=f"{name}, n = {n}")
    ax.set_xlabel("training wall time (min, 2 shared CPU cores)")
    ax.set_ylabel("captures / expert (probe games)")
    ax.axhline(0.9, color="grey", ls="--", lw=1)
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def _grid(res: int = 121, extent: float = 3.0):
    xs = np.linspace(-extent, extent, res)
    X, Y = np.meshgrid(xs, xs)
    pts = np.stack([X.ravel(), Y.ravel()], -1)
    return X, Y, pts, np.hypot(pts[:, 0], pts[:, 1]) > 1.05


def message_maps(model, path: Path, seed: int = 0) -> Path:
    """One defender's first message value in a 7 vs 3 game: left, as one intruder roams the
    field; right, as the defender's own position moves round the circle."""
    rng = np.random.default_rng(seed)
    phi = np.sort(rng.uniform(0, 2 * np.pi, 7))
    th = rng.uniform(0, 2 * np.pi, 3)
    intr = np.stack([2.2 * np.cos(th), 2.2 * np.sin(th)], -1)
    own = np.array([np.cos(phi[0]), np.sin(phi[0])])
    X, Y, pts, ok = _grid()
    fov = model.fov
    P = np.concatenate([np.broadcast_to(intr[1:], (len(pts), 2, 2)), pts[:, None]], 1)  # roaming one last
    seen = visible(np.broadcast_to(own, (len(pts), 1, 2)), P, fov)[:, 0]
    with torch.no_grad():
        m = model.psi(torch.tensor(np.broadcast_to(own, (len(pts), 2)), dtype=torch.float32),
                      torch.tensor(P, dtype=torch.float32), torch.tensor(seen))[:, 0].float().numpy()
    m = np.where(ok, m, np.nan)
    grey = np.where(ok & ~seen[:, -1], 1.0, np.nan)
    angs = np.linspace(0, 2 * np.pi, 361)
    owns = np.stack([np.cos(angs), np.sin(angs)], -1)
    P2 = np.broadcast_to(intr, (len(angs), 3, 2))
    seen2 = visible(owns[:, None], P2, fov)[:, 0]
    with torch.no_grad():
        m2 = model.psi(torch.tensor(owns, dtype=torch.float32), torch.tensor(P2, dtype=torch.float32),
                       torch.tensor(seen2))[:, 0].float().numpy()
    fig, axs = plt.subplots(1, 2, figsize=(9, 4))
    im = axs[0].pcolormesh(X, Y, m.reshape(X.shape), cmap="viridis", vmin=0, vmax=255, shading="auto")
    axs[0].pcolormesh(X, Y, grey.reshape(X.shape), cmap="Greys", vmin=0, vmax=2, shading="auto", alpha=0.6)
    axs[0].add_patch(plt.Circle((0, 0), 1, fill=False))
    axs[0].plot(np.cos(phi), np.sin(phi), "bs", ms=5)
    axs[0].plot(*own, "ms", ms=8)
    axs[0].plot(intr[1:, 0], intr[1:, 1], "r^")
    axs[0].set_title("message vs roaming intruder (grey: unseen)", fontsize=9)
    axs[0].set_aspect("equal")
    fig.colorbar(im, ax=axs[0], fraction=0.046)
    sc = axs[1].scatter(owns[:, 0], owns[:, 1], c=m2, cmap="viridis", vmin=0, vmax=255, s=12)
    axs[1].plot(intr[:, 0], intr[:, 1], "r^")
    axs[1].set_xlim(-3, 3)
    axs[1].set_ylim(-3, 3)
    axs[1].set_aspect("equal")
    axs[1].set_title("message vs the defender's own position", fontsize=9)
    fig.colorbar(sc, ax=axs[1], fraction=0.046)
    fig.suptitle(f"{model.path.name}: first message byte, 7 vs 3", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def action_regions(model, path: Path, seed: int = 3, grid: int = 101) -> Path:
    """One defender's action as one intruder roams, in a 4 vs 4 game: expert vs learned, on a grid x grid map of
    the intruder's position (each point a game of its own, batched)."""
    rng = np.random.default_rng(seed)
    phi = np.sort(rng.uniform(0, 2 * np.pi, 4))
    th = rng.uniform(0, 2 * np.pi, 3)
    intr = np.stack([2.0 * np.cos(th), 2.0 * np.sin(th)], -1)
    X, Y, pts, ok = _grid(grid)
    G = len(pts)
    P = np.concatenate([np.broadcast_to(intr, (G, 3, 2)), np.where(ok[:, None], pts, 2.0)[:, None]], 1)
    Phi = np.broadcast_to(phi, (G, 4))
    act, emp = expert_actions(Phi, P)
    from sim.observe import observe
    from trainer.evaluate import team_policy

    obs = observe(Phi, np.ones((G, 4), bool), P, np.ones((G, 4), bool), model.fov)
    learned = team_policy(model.psi, model.mu)(obs)
    d = 0
    ex = np.where(emp[:, d], act[:, d], np.nan)
    le = learned[:, d].astype(float)
    fig, axs = plt.subplots(1, 2, figsize=(9, 4.3))
    for ax, a, title in ((axs[0], ex, "expert (grey: not employed)"), (axs[1], le, f"learned {model.path.name}")):
        img = np.where(ok, a, np.nan).reshape(X.shape)
        ax.pcolormesh(X, Y, np.where(ok.reshape(X.shape) & np.isnan(img), 0.5, np.nan), cmap="Greys",
                      vmin=0, vmax=1, shading="auto")
        ax.pcolormesh(X, Y, img, cmap="Greens", vmin=-2, vmax=1.2, shading="auto")
        ax.add_patch(plt.Circle((0, 0), 1, fill=False))
        ax.plot(np.cos(phi), np.sin(phi), "bs")
        ax.plot(np.cos(phi[d]), np.sin(phi[d]), "ms", ms=9)
        ax.plot(intr[:, 0], intr[:, 1], "r^")
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=9)
    fig.suptitle("defender (magenta) action vs the roaming intruder: dark = counter-clockwise, "
                 "light = clockwise, mid = hold", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def make_all(results_dir: Path, models_dir: Path, out: Path, grid: int = 101) -> list[Path]:
    from agentnet.model import load_model

    out.mkdir(parents=True, exist_ok=True)
    res = load_results(results_dir)
    if not res:
        raise FileNotFoundError(f"no eval results in {results_dir}; run `trainer eval ... --json {results_dir}/X.json`")
    made = []
    sizes = size_lines(res, Path(models_dir))
    if sizes:
        made.append(plot_sizes(sorted(sizes, key=lambda r: r["model"] != "expert"), out / "captures_vs_size.png"))
    widths = [r for r in res if r["_file"].startswith("width_")]
    if widths:
        made.append(plot_widths(widths, out / "captures_vs_width.png"))
    drops = [r for r in res if r["_file"].startswith("drop_")]
    if drops:
        made.append(plot_drop(drops, out / "captures_vs_drop.png"))
    radios = [r for r in res if r["_file"].startswith("radio_")]
    if radios:
        made.append(plot_radio(radios, out / "captures_vs_radio.png"))
    latencies = [r for r in res if r["_file"].startswith("latency_")]
    if latencies:
        made.append(plot_latency(latencies, out / "captures_vs_latency.png"))
    trained = {d.name: json.loads((d / "manifest.json").read_text()) for d in sorted(Path(models_dir).iterdir())
               if (d / "manifest.json").is_file()}
    trained = {k: m for k, m in trained.items() if probes_of(m)}
    if trained:
        made.append(plot_training(trained, out / "training_progress.png"))
    for name in ("fov360-w1", "fov180-w2"):
        if (models_dir / name).is_dir():
            m = load_model(models_dir / name)
            made.append(message_maps(m, out / f"messages_{name}.png"))
            made.append(action_regions(m, out / f"actions_{name}.png", grid=grid))
    return made
