"""`agentnet demo`: the shipped model over real agent processes, clean links vs 30% drop.

Runs scenarios/demo.toml (7 vs 7, a handful of games), prints expert vs team captures per game with
the link statistics of both runs, and draws one game under both conditions side by side.
"""

from __future__ import annotations

import json
from pathlib import Path

from agentnet.model import ModelError

ROOT = Path(__file__).resolve().parents[1]  # the repository (editable install)
DEFAULT_MODEL = "models/fov180-w2"
DEMO_SCENARIO = ROOT / "scenarios" / "demo.toml"


def find_model(path: str | Path = DEFAULT_MODEL) -> tuple[Path, str | None]:
    """The model folder to use and, when it is a stand-in for a missing `path`, a note saying so."""
    path = Path(path)
    for cand in (path, ROOT / path):
        if (cand / "manifest.json").is_file():
            return cand, None
    found = []
    for root in dict.fromkeys((Path.cwd() / "models", ROOT / "models")):
        for m in sorted(root.glob("*/manifest.json")) if root.is_dir() else []:
            try:
                fov = json.loads(m.read_text()).get("fov")
            except (OSError, ValueError):
                continue
            found.append((fov != 180, m.parent))
    if not found:
        raise ModelError(f"no model to run: {path} does not exist (it may still be training) and models/ holds "
                         f"no exported model. Train one, e.g. `trainer train --fov 180 --width 2 --out {path}`, "
                         f"or pass --model DIR.")
    found.sort()
    use = found[0][1]
    return use, f"{path} is not there yet; using {use} instead"


def table(rep: dict) -> str:
    """Per game: expert, team on clean links, team at the second drop rate; then the link figures."""
    from agentnet.report import link_line

    runs = rep["runs"]
    labels = [f"team @ drop {r['sweep_point']['drop']:g}" for r in runs]
    games = [r["results"][0]["per_game"] for r in runs]
    head = f"{'game':>5} {'expert':>7} " + " ".join(f"{lb:>16}" for lb in labels)
    out = [head, "-" * len(head)]
    for k, g in enumerate(games[0]):
        out.append(f"{g['index']:>5} {g['expert']:>7} " + " ".join(f"{gs[k]['policy']:>16}" for gs in games))
    res = [r["results"][0] for r in runs]
    out.append(f"{'mean':>5} {res[0]['expert_captures']:>7.2f} "
               + " ".join(f"{x['policy_captures']:>9.2f} ({x['ratio'] or 0:.0%})" for x in res))
    out.append("")
    for lb, r in zip(labels, runs, strict=True):
        out.append(f"{lb}: {r['steps_per_s']:.0f} steps/s, p99 {r['p99_ms']:.1f} ms; {link_line(r)}")
    return "\n".join(out)


def shown(model: str) -> str:
    """A model folder as the user gave it: relative to the working directory, else to the repository
    (`models/fov180-w2`), not the absolute path the launch resolved it to."""
    p = Path(model)
    for base in (Path.cwd(), ROOT):
        if p.is_absolute() and p.is_relative_to(base):
            return str(p.relative_to(base))
    return str(p)


def picture(rep: dict, path: Path, game: int = 0) -> Path:
    """One game under each link condition, side by side."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from sim.plot import plot_game

    runs = rep["runs"]
    fig = Figure(figsize=(6 * len(runs), 6.6))
    FigureCanvasAgg(fig)
    for k, r in enumerate(runs):
        pg = r["results"][0]["per_game"][game]
        title = (f"game {pg['index']}, {r['results'][0]['n']} vs {r['results'][0]['n']}, drop "
                 f"{r['sweep_point']['drop']:g}: team {pg['policy']}, expert {pg['expert']}")
        plot_game(r["traj"], game=game, ax=fig.add_subplot(1, len(runs), k + 1), title=title)
    fig.suptitle(f"agentnet demo: {shown(rep['runs'][0]['model'])}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90, bbox_inches="tight")
    return path
