"""`trainer sweep SPEC.toml` (trainer/sweep.py): each point's file is `trainer eval`'s, written as it finishes; a
sweep killed part way and rerun plays only what is missing; a worker killed during a sweep loses no finished
point, and the sweep names the points to rerun."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from trainer.cli import app
from trainer.sweep import parse


def spec(tmp_path: Path, model: Path, games: int = 2, sizes: str = "3") -> Path:
    out = tmp_path / "out"
    s = tmp_path / "s.toml"
    s.write_text(f"""
out = "{out}/r_{{model}}_{{radio}}.json"
[eval]
sizes = "{sizes}"
games = {games}
seed = 5
drop = 0.2
[grid]
model = ["engineered", "{model}"]
radio = ["disc:2.0", "disc:1.0"]
[labels]
radio = ["2.0", "1.0"]
""")
    return s


def results(path: Path) -> dict:
    d = json.loads(path.read_text())
    return {k: v for k, v in d.items() if k not in ("provenance", "sweep")}


def test_a_point_is_trainer_evals_file(tmp_path, tiny_relay):
    s = spec(tmp_path, tiny_relay)
    r = CliRunner().invoke(app, ["sweep", str(s), "--no-progress"])
    assert r.exit_code == 0, r.output
    assert "4 points written, 0 already done, 0 failed" in r.output
    e = CliRunner().invoke(app, ["eval", "--model", str(tiny_relay), "--sizes", "3", "--games", "2", "--seed", "5",
                                 "--drop", "0.2", "--radio", "disc:1.0", "--json", str(tmp_path / "e.json")])
    assert e.exit_code == 0, e.output
    point = tmp_path / "out" / f"r_{tiny_relay.name}_1.0.json"
    assert results(point) == results(tmp_path / "e.json")
    saved = json.loads(point.read_text())
    assert {"command", "commit", "date", "machine"} <= set(saved["provenance"])
    assert saved["sweep"]["eval_command"].startswith("trainer eval ")
    r = CliRunner().invoke(app, ["sweep", str(s), "--no-progress"])
    assert "0 points written, 4 already done" in r.output


def _sweep(s: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "trainer.cli", "sweep", str(s), "--no-progress", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)


def _wait_files(folder: Path, k: int, p: subprocess.Popen, timeout: float = 90) -> list[Path]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and p.poll() is None:
        done = sorted(folder.glob("*.json")) if folder.exists() else []
        if len(done) >= k:
            return done
        time.sleep(0.05)
    raise AssertionError(f"{k} points not written in time: {p.communicate()[0]!r}")


def test_a_killed_sweep_reruns_only_what_is_missing(tmp_path, tiny_relay):
    s = spec(tmp_path, tiny_relay, games=6, sizes="4,5")
    p = _sweep(s)
    _wait_files(tmp_path / "out", 2, p)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    before = {f: f.read_bytes() for f in (tmp_path / "out").glob("*.json")}
    assert 2 <= len(before) < 4, "the kill came after every point"
    r = CliRunner().invoke(app, ["sweep", str(s), "--no-progress"])
    assert r.exit_code == 0, r.output
    assert f"{4 - len(before)} points written, {len(before)} already done, 0 failed" in r.output
    assert all(f.read_bytes() == b for f, b in before.items())  # recomputed none
    assert len(list((tmp_path / "out").glob("*.json"))) == 4 and not list((tmp_path / "out").glob("*.part"))


def test_a_worker_killed_during_a_sweep_names_the_points_to_rerun(tmp_path, tiny_relay):
    s = spec(tmp_path, tiny_relay, games=8, sizes="4,5")
    p = _sweep(s, "--jobs", "2")
    _wait_files(tmp_path / "out", 1, p)
    workers = [int(x) for x in subprocess.run(["pgrep", "-P", str(p.pid), "-f", "spawn_main"], capture_output=True,
                                              text=True).stdout.split()]  # not multiprocessing's resource tracker
    assert workers
    kept = {f: f.read_bytes() for f in (tmp_path / "out").glob("*.json")}
    os.kill(workers[0], signal.SIGKILL)
    out = p.communicate(timeout=90)[0].decode()
    finished = {f: f.read_bytes() for f in (tmp_path / "out").glob("*.json")}
    if len(finished) == 4:
        pytest.skip("every point finished before the kill")
    assert p.returncode == 1, out
    assert "rerun the sweep to play these again" in out
    missing = [str(q.out) for q in parse(s) if q.out not in finished]
    assert missing and all(m in out for m in missing)
    assert all(finished[f] == b for f, b in kept.items())  # nothing finished was lost
    r = CliRunner().invoke(app, ["sweep", str(s), "--no-progress"])
    assert r.exit_code == 0 and f"{len(missing)} points written" in r.output, r.output


@pytest.mark.parametrize("text,why", [
    ('[grid]\nmodel = ["greedy"]', "needs out"),
    ('out = "x_{n}.json"\n[grid]\nmodel = ["greedy"]', "names 'n', which is no grid axis"),
    ('out = "x_{model}.json"\n[eval]\ngames = 0\n[grid]\nmodel = ["greedy"]', "--games"),
    ('out = "x_{model}.json"\n[eval]\nspeed = 3\n[grid]\nmodel = ["greedy"]', "unknown settings ['speed']"),
    ('out = "x_{model}.json"\n[grid]\nmodel = ["greedy", "greedy"]', "two points write"),
    ('out = "x_{model}.json"\n[grid]\nmodel = "greedy"', "must be a non-empty list"),
])
def test_a_bad_spec_is_a_clear_error(tmp_path, text, why):
    s = tmp_path / "bad.toml"
    s.write_text(text)
    r = CliRunner().invoke(app, ["sweep", str(s)])
    assert r.exit_code == 2 and why in r.output, r.output
    assert not list(tmp_path.glob("x_*"))


def test_the_repositorys_sweeps_name_the_files_the_docs_read():
    """Every spec in sweeps/ parses, and each of its points is a results file that exists: the docs' sweeps
    regenerate from these specs (a rerun skips them; delete a file to play its point again)."""
    from trainer.sweep import done

    root = Path(__file__).resolve().parents[1]
    specs = sorted((root / "sweeps").glob("*.toml"))
    assert {s.stem for s in specs} >= {"radio", "drop", "latency", "width", "width-scan", "width-scan-w0", "shipped",
                                       "relay-recipes", "relay-tune-shipped", "relay-twins", "relay-ft-heldout",
                                       "large-tune", "large-180", "ablation", "stale"}
    cwd = os.getcwd()
    os.chdir(root)  # the specs' paths are from the repository root
    try:
        for s in specs:
            points = parse(s)
            assert points and all(done(p) for p in points), [str(p.out) for p in points if not done(p)]
    finally:
        os.chdir(cwd)


def test_a_sweep_that_trains_plays_each_points_own_model(tmp_path):
    """With [train], the training axes of the grid make each point's model in its run folder, then the point
    plays it as trainer eval does; a model already trained is not trained again."""
    s = tmp_path / "w.toml"
    s.write_text(f'out = "{tmp_path}/out/w_{{width}}.json"\nrun = "{tmp_path}/runs/w{{width}}"\n'
                 '[train]\narch = "deepsets"\nbearing_loss = 0.0\nhidden = 8\nfeat = 8\nlayers = 2\niters = 3\n'
                 'batch = 8\ndagger = 1\ndagger_games = 1\nn_max = 3\nseed = 3\n'
                 '[train.grid]\nwidth = [0, 2]\n[eval]\nsizes = "3"\ngames = 2\nseed = 2026\n')
    r = CliRunner().invoke(app, ["sweep", str(s), "--no-progress"])
    assert r.exit_code == 0 and "2 points written" in r.output, r.output
    for w in (0, 2):
        m = json.loads((tmp_path / "runs" / f"w{w}" / "manifest.json").read_text())
        assert m["width"] == w and m["training"]["config"]["seed"] == 3
        saved = json.loads((tmp_path / "out" / f"w_{w}.json").read_text())
        assert saved["width"] == w and saved["sweep"]["train"]["width"] == w
        assert saved["sweep"]["eval_command"].startswith("trainer train ") and " && trainer eval " in \
            saved["sweep"]["eval_command"]
    e = CliRunner().invoke(app, ["eval", "--model", str(tmp_path / "runs" / "w2"), "--sizes", "3", "--games", "2",
                                 "--seed", "2026", "--json", str(tmp_path / "e.json")])
    assert e.exit_code == 0 and results(tmp_path / "out" / "w_2.json") == results(tmp_path / "e.json")
    ckpt = tmp_path / "runs" / "w2" / "ckpt.pt"
    before = ckpt.stat().st_mtime_ns
    (tmp_path / "out" / "w_2.json").unlink()  # the point plays again, its model is kept
    r = CliRunner().invoke(app, ["sweep", str(s), "--no-progress"])
    assert "1 points written, 1 already done" in r.output and ckpt.stat().st_mtime_ns == before


def test_train_recipes_and_eval_axes_make_the_points_they_name(tmp_path):
    """[[train.grid.recipe]] tables are recipes (several training settings, named); [grid] axes are evaluation
    axes, so a recipe's training radio and the point's radio stay apart; points of one run folder share a model."""
    s = tmp_path / "r.toml"
    s.write_text(f'out = "{tmp_path}/t_{{recipe}}_{{radio}}.json"\nrun = "{tmp_path}/{{recipe}}"\n'
                 '[train]\nfov = 360\nwidth = 2\nrelay = true\n'
                 '[[train.grid.recipe]]\nname = "a"\nradio = "disc:0.5-2.0"\nn_max = 12\n'
                 '[[train.grid.recipe]]\nname = "b"\nradio = "disc:0.3-2.0"\niters = 7\n'
                 '[eval]\nseed = 555\n[grid]\nradio = ["disc:2.0", "disc:0.7"]\n[labels]\nradio = ["2.0", "0.7"]\n')
    points = {p.out.name: p for p in parse(s)}
    assert sorted(points) == ["t_a_0.7.json", "t_a_2.0.json", "t_b_0.7.json", "t_b_2.0.json"]
    a = points["t_a_0.7.json"]
    assert a.train == {"fov": 360, "width": 2, "relay": True, "radio": "disc:0.5-2.0", "n_max": 12}
    assert a.settings == {"seed": 555, "radio": "disc:0.7", "model": str(tmp_path / "a")}
    assert points["t_b_2.0.json"].train["iters"] == 7 and "n_max" not in points["t_b_2.0.json"].train
    s.write_text(s.read_text().replace('n_max = 12', 'n_max = 12\nspeed = 1'))
    with pytest.raises(ValueError, match="unknown train settings"):
        parse(s)
