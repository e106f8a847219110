"""The results files and the tables made from them: one report writer (sim.report), provenance in every file the
docs read, and `scripts/results_table.py --check`, which fails when a page's table no longer matches its files."""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
import subprocess
import sys
import threading
from collections import Counter
from datetime import datetime
from pathlib import Path
from types import SimpleNamespace

import pytest

from sim import report
from sim.report import provenance, ratio, size_entry, write_results

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "results_table.py"
PROVENANCE_KEYS = {"command", "commit", "date", "machine"}


def tables():
    spec = importlib.util.spec_from_file_location("results_table", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def test_the_pages_tables_match_their_files():
    out = subprocess.run([sys.executable, str(SCRIPT), "--check"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "every marked table matches" in out.stdout


def _copy_of_the_pages(tmp_path: Path) -> Path:
    """The script, the pages and the files beside them in a folder of their own (results/ and models/ linked,
    not copied), so a page can be edited without touching the checkout."""
    (tmp_path / "scripts").mkdir()
    shutil.copy(SCRIPT, tmp_path / "scripts")
    shutil.copytree(ROOT / "docs", tmp_path / "docs", ignore=shutil.ignore_patterns("figures", "*.png"))
    shutil.copy(ROOT / "README.md", tmp_path)
    for d in ("results", "models"):
        (tmp_path / d).symlink_to(ROOT / d)
    return tmp_path


def test_a_table_edited_by_hand_fails_the_check_and_is_named(tmp_path):
    root = _copy_of_the_pages(tmp_path)
    page = root / "docs" / "results.md"
    text = page.read_text()
    at = text.index("<!-- results_table.py sizes -->")
    first_row = text.index("\n| 1 |", at) + 1  # the n = 1 row, after the header and the rule
    end = text.index("\n", first_row)
    row = text[first_row:end]
    edited = re.sub(r"\| (\d+\.\d{3}) \|", lambda m: f"| {float(m[1]) + 0.001:.3f} |", row, count=1)
    assert edited != row
    page.write_text(text[:first_row] + edited + text[end:])
    out = subprocess.run([sys.executable, str(root / "scripts" / "results_table.py"), "--check"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1, out.stdout
    assert "docs/results.md" in out.stdout and "table 'sizes'" in out.stdout
    assert "FAIL: 1 table(s) differ" in out.stdout
    # --write puts the files' table back, and the check passes again
    fix = subprocess.run([sys.executable, str(root / "scripts" / "results_table.py"), "--write"],
                         capture_output=True, text=True, timeout=120)
    assert fix.returncode == 0 and page.read_text() == text


def test_a_marker_naming_no_table_fails_the_check(tmp_path):
    root = _copy_of_the_pages(tmp_path)
    readme = root / "README.md"
    readme.write_text(readme.read_text() + "\n<!-- results_table.py no-such-table -->\n| a |\n")
    assert tables().check(root=root) == 1


def _files_the_docs_read() -> set[Path]:
    """What a table reads (the script records it), what the figures read (results/docs/), and every results
    file a page names, globs expanded; model folders' manifests are exports, not results files."""
    mod = tables()
    for t in mod.TABLES:
        t.kind.render()
    read = {p for p in mod.READ if "models" not in p.relative_to(ROOT).parts[:1]}
    read |= set((ROOT / "results" / "docs").rglob("*.json"))
    for page in mod.pages():
        for name in re.findall(r"results/[\w./*-]+?\.json", page.read_text()):
            hits = list(ROOT.glob(name))
            assert hits or "_M.json" in name, f"{page.name} names {name}, which is not in the checkout"
            read |= set(hits)
    return read


def test_every_results_file_the_docs_read_carries_its_provenance():
    files = _files_the_docs_read()
    assert len(files) > 150 and ROOT / "docs" / "expert_captures.json" in files
    for f in sorted(files):
        p = json.loads(f.read_text()).get("provenance")
        where = f.relative_to(ROOT)
        assert isinstance(p, dict) and PROVENANCE_KEYS <= set(p), f"{where}: no provenance with {PROVENANCE_KEYS}"
        assert p["commit"] == "unknown" or re.fullmatch(r"[0-9a-f]{40}", p["commit"]), where
        datetime.fromisoformat(p["date"])
        assert p["machine"], where
        assert p["command"] is None or isinstance(p["command"], str), where


def test_recovered_provenance_names_a_commit_that_holds_the_file():
    """A recovered stamp's commit is one where the file (under its name then) was added or changed."""
    f = ROOT / "results" / "docs" / "sizes_expert.json"
    p = json.loads(f.read_text())["provenance"]
    assert p["recovered"] is True
    names = subprocess.run(["git", "show", "--name-only", "--format=", p["commit"]], cwd=ROOT, capture_output=True,
                           text=True).stdout.split()
    if not names:
        pytest.skip("no git history here")
    assert "results/sizes_expert.json" in names


def test_the_ratio_rule():
    assert ratio(3.0, 4.0) == 0.75
    assert ratio(0.0, 0.0) == 1.0  # both capture nothing: the policy did what the expert did
    assert ratio(2.0, 0.0) is None  # unbounded: JSON has no infinity
    e = size_entry(4, [{"index": 0, "expert": 0, "policy": 1}, {"index": 1, "expert": 0, "policy": 0}])
    assert e["ratio"] is None and e["expert_captures"] == 0.0 and e["policy_captures"] == 0.5
    json.dumps(e, allow_nan=False)
    assert size_entry(2, [])["games"] == 0


def _simulator_entry(per_game: list[dict], n: int) -> dict:
    """agentnet's report for these games, through the simulator's own report code (no processes)."""
    from agentnet.simulator import SimService

    cfg = SimpleNamespace(fov=360, seed=5, team="t", mode="lockstep", rate_hz=50.0, n=n, link={}, links=[],
                          radio=None, tick_ms=20.0, max_age=None)
    svc = SimpleNamespace(cfg=cfg, reports={}, cv=threading.Condition(), drops=Counter(), earlier=[], info={},
                          missing={}, awaited_total=0, faults=[], events=[], link={}, links=[])
    return SimService._results(svc, per_game, [0.001], 10, 1.0, 0.1)["results"][0]


@pytest.mark.parametrize("expert_caps", [(2, 3, 1, 0), (0, 0, 0, 0)])
def test_simulator_and_eval_entries_are_identical_for_the_same_games(expert_caps, monkeypatch):
    """trainer eval's entry and agentnet's, for the same per-game captures: greedy's real games, with the
    expert's captures set (all 0: the ratio rule's corner)."""
    import numpy as np

    import trainer.evaluate as ev
    from sim.baselines import greedy

    real = ev.rollout

    def rollout(n, seed, policy, **kw):
        if policy == "expert":
            return SimpleNamespace(captures=np.array(expert_caps))
        return real(n, seed, policy=policy, **kw)

    monkeypatch.setattr(ev, "rollout", rollout)
    got = ev.evaluate(greedy, 360, [3], games=4, seed=5)[0]
    assert [g["expert"] for g in got["per_game"]] == list(expert_caps)
    # the runtime's games carry breaches and steps too, and its own key order
    sim_games = [{"index": g["index"], "policy": g["policy"], "breaches": 0, "steps": 9, "expert": g["expert"]}
                 for g in got["per_game"]]
    sim = _simulator_entry(sim_games, 3)
    assert {k: sim[k] for k in got if k != "per_game"} == {k: got[k] for k in got if k != "per_game"}
    assert [{k: g[k] for k in ("index", "expert", "policy")} for g in sim["per_game"]] == got["per_game"]
    if not any(expert_caps):
        assert sim["ratio"] == got["ratio"] == (1.0 if got["policy_captures"] == 0 else None)
        json.dumps(got, allow_nan=False)


def test_provenance_outside_a_checkout_says_unknown(tmp_path, monkeypatch):
    monkeypatch.setattr(report, "REPO", tmp_path)
    p = provenance(["trainer", "eval", "--model", "a b"])
    assert p["command"] == "trainer eval --model 'a b'" and p["commit"] == "unknown" and p["dirty"] is None
    monkeypatch.setenv("PATH", str(tmp_path))  # no git at all
    assert provenance("x")["commit"] == "unknown"
    m = p["machine"]
    assert m["cores"] >= 1 and m["cpu"] and m["os"]


def test_write_results_stamps_and_keeps_a_stamp(tmp_path):
    path = write_results(tmp_path / "a" / "r.json", {"model": "greedy", "results": []}, command="trainer eval")
    d = json.loads(path.read_text())
    assert d["model"] == "greedy" and PROVENANCE_KEYS <= set(d["provenance"])
    assert d["provenance"]["command"] == "trainer eval"
    again = write_results(tmp_path / "b.json", d)
    assert json.loads(again.read_text())["provenance"] == d["provenance"]


def test_a_training_run_manifest_carries_its_provenance(tmp_path):
    import torch

    from trainer.train import TrainConfig, train

    torch.set_num_threads(1)
    cfg = TrainConfig(arch="deepsets", bearing_loss=0.0, iters=2, batch=8, dagger=0, n_max=3, probe_every=0,
                      hidden=12, feat=12, layers=2)
    train(cfg, tmp_path, show_progress=False, command="trainer train --iters 2")
    p = json.loads((tmp_path / "manifest.json").read_text())["provenance"]
    assert p["command"] == "trainer train --iters 2" and PROVENANCE_KEYS <= set(p) and "recovered" not in p
