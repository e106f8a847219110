"""`sim` is the pure game library: importing it (every submodule) must not load the runtime or the trainer."""

from __future__ import annotations

import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import sim

FORBIDDEN = ("agentnet", "trainer", "zenoh", "msgpack", "torch")


def test_sim_imports_nothing_from_runtime_or_trainer() -> None:
    names = sorted(f"sim.{m.name}" for m in pkgutil.iter_modules(sim.__path__))
    assert "sim.expert" in names  # the walk found the package
    # A fresh interpreter: this test process has long since imported torch and zenoh.
    code = (
        "import importlib, json, sys\n"
        f"for name in {names!r}:\n"
        "    importlib.import_module(name)\n"
        f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {FORBIDDEN!r})))\n"
    )
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []
