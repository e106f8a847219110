"""Mean captures of the expert and the baselines over seeded games, plus one game's picture.

    python -m sim.demo --games 200 --seed 7 --out docs

prints a markdown table on stdout (progress goes to stderr), and writes
OUT/expert_captures.json and OUT/game_expert_7v7.png.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from sim.baselines import engineered, greedy
from sim.game import DT
from sim.plot import save_game_plot
from sim.report import provenance
from sim.rollout import rollout

# name -> (policy, fov, column title)
POLICIES: dict[str, tuple[str | Callable, int, str]] = {
    "expert": ("expert", 360, "expert"),
    "greedy-360": (greedy, 360, "greedy 360"),
    "greedy-180": (greedy, 180, "greedy 180"),
    "engineered-360": (engineered, 360, "engineered 360"),
    "engineered-180": (engineered, 180, "engineered 180"),
}
DEFAULT_POLICIES = "expert,greedy-360,greedy-180,engineered-360"

app = typer.Typer(add_completion=False, help=__doc__)


def parse_sizes(text: str) -> list[int]:
    """'1-15' or '3,6,9,15' (or a mix, '1-3,9') -> sorted team sizes."""
    out: set[int] = set()
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            a, b = int(lo), int(hi or lo)
            if a < 1 or b < a:
                raise ValueError
            out.update(range(a, b + 1))
    except ValueError:
        raise typer.BadParameter(f"sizes must look like 1-15 or 3,6,9,15 with n >= 1, got {text!r}") from None
    return sorted(out)


def markdown_table(results: list[dict], names: list[str]) -> str:
    cols = ["n"] + [POLICIES[k][2] for k in names]
    if "expert" in names:
        cols.append("expert matching at t=0")
    lines = ["| " + " | ".join(cols) + " |", "|" + "---:|" * len(cols)]
    for r in results:
        row = [str(r["n"])] + [f"{r['captures'][k]:.2f}" for k in names]
        if "expert" in names:
            row.append(f"{r['initial_matching']:.2f}")
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


@app.command()
def main(
    games: int = typer.Option(200, min=1, help="Games per team size."),
    seed: int = typer.Option(7, min=0, help="Seed; game i of size n is a pure function of (seed, n, i)."),
    sizes: str = typer.Option("1-15", help="Team sizes n (n vs n): a range 1-15 or a list 3,6,9,15."),
    policies: str = typer.Option(DEFAULT_POLICIES, help=f"Comma list from: {', '.join(POLICIES)}."),
    out: Path = typer.Option(Path("docs"), help="Folder for expert_captures.json and the picture."),
    picture_n: int = typer.Option(7, min=1, help="Team size of the pictured expert game."),
    picture_index: int = typer.Option(0, min=0, help="Index of the pictured expert game."),
) -> None:
    """Mean captures per team size for the expert and the baselines; a picture of one expert game."""
    ns = parse_sizes(sizes)
    names = [s.strip() for s in policies.split(",") if s.strip()]
    bad = [s for s in names if s not in POLICIES]
    if bad or not names:
        raise typer.BadParameter(f"unknown policies {bad}; choose from {', '.join(POLICIES)}")
    out.mkdir(parents=True, exist_ok=True)
    err = Console(stderr=True)
    results: list[dict] = []
    t0 = time.perf_counter()
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=err) as bar:
        task = bar.add_task("games", total=len(ns) * len(names))
        for n in ns:
            entry: dict = {"n": n, "games": games, "captures": {}, "per_game": []}
            per_game: dict[str, list[int]] = {}
            for name in names:
                bar.update(task, description=f"n={n:2d} {name:15s}")
                pol, fov, _ = POLICIES[name]
                res = rollout(n, seed, games=games, policy=pol, fov=fov)
                entry["captures"][name] = float(res.captures.mean())
                per_game[name] = res.captures.tolist()
                if name == "expert":
                    entry["initial_matching"] = float(res.initial_matching.mean())
                    entry["expert_at_least_initial_matching"] = float(
                        (res.captures >= res.initial_matching).mean())
                bar.advance(task)
            if "expert" in names:
                entry["expert_captures"] = entry["captures"]["expert"]
            entry["per_game"] = [{"index": i, **{k: per_game[k][i] for k in names}} for i in range(games)]
            results.append(entry)
    elapsed = time.perf_counter() - t0

    doc = {"model": "expert", "fov": 360, "seed": seed, "games": games, "dt": DT,
           "policies": {k: {"fov": POLICIES[k][1]} for k in names},
           "command": f"python -m sim.demo --games {games} --seed {seed} --sizes {sizes} --out {out}",
           "seconds": round(elapsed, 1), "provenance": provenance(), "results": results}
    # One line per team size keeps the per-game lists from swamping the file.
    head = json.dumps({k: v for k, v in doc.items() if k != "results"}, indent=1)[:-2]
    body = ",\n  ".join(json.dumps(r) for r in results)
    (out / "expert_captures.json").write_text(f'{head},\n "results": [\n  {body}\n ]\n}}\n')
    pic = save_game_plot(out / f"game_expert_{picture_n}v{picture_n}.png", picture_n, seed, picture_index)

    print(f"Mean captures over {games} games per size (seed {seed}, dt {DT}); n defenders vs n intruders.\n")
    print(markdown_table(results, names))
    if "expert" in names:
        ok = sum(round(r["expert_at_least_initial_matching"] * r["games"]) for r in results)
        total = sum(r["games"] for r in results)
        print(f"\nExpert games with captures >= initial matching: {ok}/{total} ({100 * ok / total:.2f}%).")
    err.print(f"wrote {out / 'expert_captures.json'} and {pic} in {elapsed:.0f} s")


if __name__ == "__main__":
    app()
