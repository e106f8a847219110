"""The layers of docs/design.md ("Layers"), checked on every module's imports, function-level ones included.

`sim` imports neither of the others; `agentnet` never imports `trainer`; `trainer` imports of `agentnet` only
the modules that docs/design.md names (read from the page, so the page and the rule cannot drift apart).
Imports are read from the source (ast), so an import inside a function that no test calls counts too; a fresh
interpreter then checks what the light modules pull in at run time.
"""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sim", "agentnet", "trainer")


def imports(path: Path, package: str) -> list[tuple[int, str]]:
    """(line, module) of every import in the file at `path` (a module of `package`), relative ones resolved.
    `from a import b` counts as a.b too, so a submodule imported by name (from agentnet import wire) is seen."""
    tree = ast.parse(path.read_text(), str(path))
    here = [package, *path.relative_to(ROOT / package).with_suffix("").parts]
    if here[-1] == "__init__":
        here.pop()
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # from . import x, from ..y import z
                parent = here[: len(here) - node.level + (path.name == "__init__.py")]
                base = ".".join(parent + ([base] if base else []))
            out.append((node.lineno, base))
            out += [(node.lineno, f"{base}.{a.name}") for a in node.names if a.name != "*"]
    return out


def package_imports(package: str) -> list[tuple[str, int, str]]:
    """(file, line, module) of every import in every module of `package`."""
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no modules found under {package}/"
    return [(str(f.relative_to(ROOT)), line, m) for f in files for line, m in imports(f, package)]


def top(module: str) -> str:
    return module.split(".")[0]


def trainer_may_import() -> set[str]:
    """The agentnet modules docs/design.md's "Layers" lets trainer import (its bullet on trainer)."""
    page = (ROOT / "docs" / "design.md").read_text()
    layers = page[page.index("### Layers"):]
    layers = layers[: layers.index("\n## ")]
    bullet = next(b for b in layers.split("\n- ") if b.startswith("`trainer` imports, of `agentnet`, only"))
    names = set(re.findall(r"`(agentnet\.\w+)`", bullet))
    assert names, "docs/design.md's Layers names no agentnet module for trainer"
    return names


def allowed_for_trainer(module: str, allowed: set[str]) -> bool:
    """`agentnet.model` or `agentnet.model.load_model` for an allowed agentnet.model; the bare package's
    name (from agentnet import model) is judged by the submodule it names."""
    return module == "agentnet" or any(module == a or module.startswith(a + ".") for a in allowed)


def wrong(package: str, rule) -> list[str]:
    return [f"{f}:{line} imports {m}" for f, line, m in package_imports(package) if not rule(m)]


def test_sim_imports_neither_agentnet_nor_trainer() -> None:
    assert wrong("sim", lambda m: top(m) not in ("agentnet", "trainer", "torch", "zenoh", "msgpack")) == []


def test_agentnet_never_imports_trainer() -> None:
    assert wrong("agentnet", lambda m: top(m) != "trainer") == []


def test_trainer_imports_of_agentnet_only_what_the_design_states() -> None:
    allowed = trainer_may_import()
    assert allowed == {"agentnet.manifest", "agentnet.model", "agentnet.options"}  # what the page says today
    for name in allowed:  # a name the page gives must be a module, or the rule guards nothing
        assert (ROOT / (name.replace(".", "/") + ".py")).is_file(), name
    assert wrong("trainer", lambda m: top(m) != "agentnet" or allowed_for_trainer(m, allowed)) == []


def test_the_parser_sees_function_level_and_relative_imports(tmp_path, monkeypatch) -> None:
    """The checks above see an import inside a function, and resolve a relative one."""
    pkg = tmp_path / "trainer"
    pkg.mkdir()
    (pkg / "x.py").write_text("def f():\n    from agentnet.simulator import SimService\n    from . import y\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    found = [m for _, m in imports(pkg / "x.py", "trainer")]
    assert "agentnet.simulator" in found and "trainer.y" in found


SIM = sorted(f"sim.{p.stem}" for p in (ROOT / "sim").glob("*.py") if p.stem != "__init__")
LIGHT = {  # modules, imported together: the top-level packages they must not load, even through what they import
    "sim": (SIM, ("agentnet", "trainer", "zenoh", "msgpack", "torch")),
    "agentnet.wire": (["agentnet.wire"], ("numpy", "torch", "zenoh", "sim", "trainer")),
    "agentnet.manifest": (["agentnet.manifest"], ("torch", "zenoh", "trainer")),
    "agentnet.options": (["agentnet.options"], ("torch", "zenoh", "trainer")),
    "trainer.settings": (["trainer.settings"], ("torch", "zenoh")),
}


@pytest.mark.parametrize("group", sorted(LIGHT))
def test_light_modules_load_nothing_heavy(group: str) -> None:
    modules, banned = LIGHT[group]
    assert "sim.expert" in SIM  # the walk found the package
    # A fresh interpreter: this test process has long since imported torch and zenoh.
    code = (f"import importlib, json, sys\nfor m in {modules!r}:\n    importlib.import_module(m)\n"
            f"print(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}} & {set(banned)!r})))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == [], f"{group} loads them"
