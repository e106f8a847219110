"""The results format (docs/design.md, section 7), written in one place.

`trainer eval` and `agentnet sim / launch / demo` build their per-size entries with `size_entry` (one ratio
rule) and write through `write_results`; those, training's run manifest, the benchmarks and the scripts that
write results/ stamp their files with `provenance`, so a file says how it was made whoever wrote it. This
module sits in `sim` because it is the one layer both the trainer and the runtime may import; it uses the
standard library only.
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import subprocess
import sys
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]  # the checkout this code runs from, whatever the working folder


def ratio(policy_captures: float, expert_captures: float) -> float | None:
    """Policy captures / expert captures over one set of games.

    When the expert captures nothing: 1.0 if the policy captures nothing either (it did as well as the expert
    on every game, and a size where both score 0 should not drop out of a mean over sizes), else None. The
    quotient is unbounded there and JSON has no infinity (`json.dumps` would write `Infinity`, which strict
    readers reject), so None says "undefined" in every reader."""
    if expert_captures > 0:
        return policy_captures / expert_captures
    return 1.0 if policy_captures == 0 else None


def size_entry(n: int, per_game: Sequence[dict]) -> dict:
    """One entry of `results`: team size `n`, and per game a dict with at least "index", "expert" and "policy"
    (captures; other keys, such as the runtime's "breaches" and "steps", are kept). The means and the ratio
    are computed here, from the games, so every writer gives the same figures for the same games."""
    games = len(per_game)
    if games == 0:  # a run stopped before its first game ended: nothing to average
        return {"n": n, "games": 0, "expert_captures": None, "policy_captures": None, "ratio": None, "per_game": []}
    e = sum(g["expert"] for g in per_game) / games
    p = sum(g["policy"] for g in per_game) / games
    return {"n": n, "games": games, "expert_captures": e, "policy_captures": p, "ratio": ratio(p, e),
            "per_game": list(per_game)}


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith(("model name", "hardware", "cpu model")):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def machine() -> dict:
    """Cores, CPU model and OS of this machine: what a timing or a long run was measured on."""
    return {"cores": os.cpu_count(), "cpu": _cpu_model(), "arch": platform.machine(), "os": platform.platform(),
            "python": platform.python_version()}


def provenance(command: str | Sequence[str] | None = None) -> dict:
    """How a results file was made: the command line (`command`, a string or an argv; default this process's),
    the commit of this checkout (with whether tracked files differ from it; "unknown" outside a git checkout or
    without git), the UTC date and the machine. Never raises: a results file is worth more than a perfect stamp."""
    top = _git("rev-parse", "--show-toplevel")
    # a copy of the code inside some other repository is not that repository's commit
    head = _git("rev-parse", "HEAD") if top and Path(top.strip()).resolve() == REPO else None
    status = _git("status", "--porcelain", "--untracked-files=no") if head else None
    if command is None:
        command = sys.argv
    return {
        "command": command if isinstance(command, str) else shlex.join(command),
        "commit": head.strip() if head else "unknown",
        "dirty": None if status is None else bool(status.strip()),
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": machine(),
    }


def write_results(path: str | Path, res: dict, indent: int | None = None,
                  command: str | Sequence[str] | None = None) -> Path:
    """Write results JSON `res` to `path` (folders made), with a top-level "provenance" (readers that do not
    know it ignore it). A `res` that already holds one keeps it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = res if "provenance" in res else {**res, "provenance": provenance(command)}
    path.write_text(json.dumps(out, indent=indent) + "\n")
    return path
