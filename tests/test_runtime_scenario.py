"""Scenario files: every shipped one parses, bad values fail before anything starts and name the field,
and a missing model folder gives a clear error."""

import subprocess
import sys
from pathlib import Path

import pytest

from agentnet.launcher import launch
from agentnet.model import ModelError
from agentnet.scenario import ScenarioError, load, parse

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "agentnet.cli"]


@pytest.mark.parametrize("path", sorted((ROOT / "scenarios").glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_scenarios_parse(path, tiny_model):
    sc = load(path, str(tiny_model))
    assert sc.n >= 1 and sc.points()


@pytest.mark.parametrize("data,field", [
    ({"n": 3}, "model"),
    ({"model": "m"}, "'n'"),
    ({"model": "m", "n": 0}, "n must"),
    ({"model": "m", "n": 3, "games": 0}, "games"),
    ({"model": "m", "n": 3, "nn": 1}, "unknown field 'nn'"),
    ({"model": "m", "n": "3"}, "n must be an integer"),
    ({"model": "m", "n": 3, "fov": 90}, "fov"),
    ({"model": "m", "n": 3, "mode": "fast"}, "mode"),
    ({"model": "m", "n": 3, "team": "a/b"}, "team"),
    ({"model": "m", "n": 3, "agents": [0, 5]}, "agents"),
    ({"model": "m", "n": 3, "link": {"drop": 2}}, r"link\.drop"),
    ({"model": "m", "n": 3, "link": {"dorp": 0.1}}, r"link\.dorp"),
    ({"model": "m", "n": 3, "links": [{"to": [7], "drop": 1.0}]}, r"links\[0\]\.to"),
    ({"model": "m", "n": 3, "faults": [{"kind": "explode"}]}, r"faults\[0\]\.kind"),
    ({"model": "m", "n": 3, "faults": [{"kind": "kill"}]}, r"faults\[0\]: a kill fault needs .agent. or .process."),
    ({"model": "m", "n": 3, "faults": [{"kind": "kill", "agent": 9}]}, r"faults\[0\]\.agent"),
    ({"model": "m", "n": 3, "faults": [{"kind": "kill", "agent": 1, "game": 2}]}, r"faults\[0\]\.game"),
    ({"model": "m", "n": 3, "faults": [{"kind": "restart", "agent": 1}]}, "only a killed process"),
    ({"model": "m", "n": 3, "agents": 2, "faults": [{"kind": "add", "agent": 0}]}, "already started"),
    ({"model": "m", "n": 3, "faults": [{"kind": "partition", "groups": [[0, 1]]}]}, r"faults\[0\]\.groups"),
    ({"model": "m", "n": 3, "faults": [{"kind": "link", "link": {"drop": -1}}]}, r"faults\[0\]\.link\.drop"),
    ({"model": "m", "n": 3, "sweep": {"drop": [0.1, 1.2]}}, r"sweep\.drop\[1\]"),
    ({"model": "m", "n": 3, "sweep": {"colour": [1]}}, r"sweep\.colour"),
    ({"model": "m", "n": 3, "sweep": {"drop": [0.1], "burst": [2]}}, "exactly one"),
])
def test_bad_values_name_the_field(data, field):
    with pytest.raises(ScenarioError, match=field) as e:
        parse(data, "bad.toml")
    assert str(e.value).startswith("bad.toml: ")


def test_cli_rejects_a_bad_file_before_starting(tmp_path, tiny_model, no_leaks):
    bad = tmp_path / "bad.toml"
    bad.write_text(f'model = "{tiny_model}"\nn = 3\n[link]\ndrop = 1.5\n')
    r = subprocess.run(CLI + ["launch", str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "link.drop must be in [0, 1]" in r.stderr and str(bad) in r.stderr
    bad.write_text("n = = 3")
    r = subprocess.run(CLI + ["launch", str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "not valid TOML" in r.stderr


def test_missing_model_folder_is_a_clear_error(tmp_path, team, no_leaks):
    sc = parse({"model": str(tmp_path / "nope"), "n": 2, "team": team}, "s.toml")
    with pytest.raises(ModelError, match="does not exist"):
        launch(sc)
    r = subprocess.run(CLI + ["run", "--id", "0", "--model", str(tmp_path / "nope")], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "nope does not exist" in r.stderr and "Traceback" not in r.stderr
    (tmp_path / "half").mkdir()
    (tmp_path / "half" / "psi.pt").write_bytes(b"junk")
    r = subprocess.run(CLI + ["run", "--id", "0", "--model", str(tmp_path / "half")], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "has no mu.pt" in r.stderr
