"""Evaluation on a Ray cluster (trainer/cluster.py): a two-node cluster on this machine, as
ray.cluster_utils.Cluster makes one, plays `trainer eval`'s games on both nodes, game for game those of
`--jobs 1`, and leaves nothing running."""

import json
import shutil
import tempfile
from pathlib import Path

import pytest
from conftest import ray_processes
from typer.testing import CliRunner

from trainer.cli import app

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def cluster():
    """A head and one worker node, one CPU each, in a temp folder that goes with them."""
    from ray.cluster_utils import Cluster

    tmp = tempfile.mkdtemp(prefix="ray-", dir="/tmp")
    # Ray's own temp folder: the Cluster writes its address there (ray_current_cluster) and removes it at shutdown
    Path("/tmp/ray").mkdir(exist_ok=True)
    default = set(Path("/tmp/ray").glob("*"))
    small = {"num_cpus": 1, "object_store_memory": 80 * 2**20}
    c = Cluster(initialize_head=True, head_node_args={**small, "include_dashboard": False, "temp_dir": tmp})
    c.add_node(**small)
    c.wait_for_nodes()
    yield c
    c.shutdown()
    shutil.rmtree(tmp, ignore_errors=True)
    assert not Path(tmp).exists()
    assert set(Path("/tmp/ray").glob("*")) == default, "a stale Ray address or session left in /tmp/ray"
    assert ray_processes() == [], "Ray processes left behind"


@pytest.mark.xdist_group("ray")
def test_eval_on_two_nodes_plays_the_games_of_one_process(cluster, tiny_relay, tmp_path):
    run = CliRunner().invoke
    args = ["eval", "--model", str(tiny_relay), "--sizes", "3,5", "--games", "6", "--seed", "5", "--radio", "disc:1.0",
            "--drop", "0.2"]
    one = run(app, [*args, "--json", str(tmp_path / "one.json")])
    assert one.exit_code == 0, one.output
    on_ray = run(app, [*args, "--ray", cluster.address, "--json", str(tmp_path / "ray.json")])
    assert on_ray.exit_code == 0, on_ray.output
    a, b = (json.loads((tmp_path / f).read_text()) for f in ("one.json", "ray.json"))
    assert [r["per_game"] for r in b["results"]] == [r["per_game"] for r in a["results"]]
    assert len(b["ray"]["nodes"]) == 2 and sum(b["ray"]["nodes"].values()) == 12  # both nodes played
    assert not ray.is_initialized()  # the driver left the cluster


@pytest.mark.xdist_group("ray")
def test_an_unreachable_address_is_a_clear_error(tmp_path):
    r = CliRunner().invoke(app, ["eval", "--model", "greedy", "--sizes", "3", "--games", "1", "--ray",
                                 "127.0.0.1:1"])
    assert r.exit_code != 0
    assert "--ray 127.0.0.1:1" in r.output
    assert not ray.is_initialized()


@pytest.mark.xdist_group("ray")
def test_train_with_dagger_on_the_cluster_gives_the_local_weights(cluster, tmp_path):
    """`trainer train --ray`: DAgger's games play as Ray tasks (a relay through a radio, so psi's memory and the
    radio's draws travel too); the pool and the weights equal a run without Ray, bit for bit."""
    import torch

    args = ["train", "--arch", "scan", "--hidden", "8", "--feat", "8", "--layers", "2", "--scan-dim", "4",
            "--scan-layers", "1", "--width", "2", "--relay", "--radio", "disc:0.6-2.0", "--iters", "4", "--batch", "8",
            "--dagger", "1", "--dagger-games", "2", "--n-max", "4", "--probe-every", "0", "--no-progress"]
    for where, extra in (("local", []), ("ray", ["--ray", cluster.address])):
        r = CliRunner().invoke(app, [*args, *extra, "--out", str(tmp_path / where)])
        assert r.exit_code == 0, r.output
    a, b = (torch.load(tmp_path / w / "ckpt.pt", weights_only=False) for w in ("local", "ray"))
    assert a["pool"].keys() == b["pool"].keys() and len(a["pool"]) > 0
    for n in a["pool"]:
        assert all((x == y).all() for x, y in zip(a["pool"][n], b["pool"][n], strict=True))
    assert all(torch.equal(a["net"][k], b["net"][k]) for k in a["net"])
    assert not ray.is_initialized()


@pytest.mark.xdist_group("ray")
def test_tune_writes_the_best_trial_as_a_model_that_loads_and_plays(cluster, tmp_path):
    """`trainer tune` of 2 tiny trials on Ray Tune: each trains in its own folder with its own seed and is scored
    by the probe; the best is a model folder whose manifest holds every trial; a rerun trains nothing."""
    from agentnet.model import load_model
    from trainer.tune import parse as parse_tune
    from trainer.tune import trial

    spec = tmp_path / "tune.toml"
    spec.write_text(f'out = "{tmp_path / "tune"}"\n[train]\narch = "scan"\nhidden = 8\nfeat = 8\nlayers = 2\n'
                    'scan_dim = 4\nscan_layers = 1\niters = 3\nbatch = 8\ndagger = 1\ndagger_games = 1\nn_max = 3\n'
                    '[search]\nlr = [1e-3, 3e-3]\n[score]\nsizes = "3,4"\ngames = 2\nseed = 555\n')
    r = CliRunner().invoke(app, ["tune", str(spec), "--ray", cluster.address])
    assert r.exit_code == 0, r.output
    best = tmp_path / "tune" / "best"
    rec = json.loads((best / "manifest.json").read_text())["tune"]
    assert [t["trial"] for t in rec["trials"]] == [0, 1] and rec["best"] in (0, 1)
    assert [t["settings"]["seed"] for t in rec["trials"]] == [1000, 1001]  # each its own seed
    assert [t["settings"]["lr"] for t in rec["trials"]] == [1e-3, 3e-3]
    m = load_model(best)
    assert m.manifest["training"]["config"]["lr"] == rec["trials"][rec["best"]]["settings"]["lr"]
    played = CliRunner().invoke(app, ["eval", "--model", str(best), "--sizes", "3", "--games", "2"])
    assert played.exit_code == 0, played.output
    ckpts = {p: p.stat().st_mtime_ns for p in (tmp_path / "tune" / "trials").glob("*/ckpt.pt")}
    assert len(ckpts) == 2
    sp = parse_tune(spec)  # what a rerun's trial does: its score comes back, and nothing trains
    assert trial(0, sp["trials"][0], sp["out"] / "trials" / "000", sp["score"]) == rec["trials"][0]
    assert {p: p.stat().st_mtime_ns for p in ckpts} == ckpts
    dry = CliRunner().invoke(app, ["tune", str(spec), "--dry-run"])
    assert dry.output.count(" done ") == 2, dry.output
    assert not ray.is_initialized()


def test_a_tune_spec_that_probes_on_a_training_seed_is_refused(tmp_path):
    spec = tmp_path / "t.toml"
    spec.write_text('out = "x"\n[search]\nseed = [3, 4]\n[score]\nseed = 4\n')
    r = CliRunner().invoke(app, ["tune", str(spec), "--dry-run"])
    assert r.exit_code == 2 and "is a trial's training seed" in r.output


@pytest.mark.xdist_group("ray")
def test_a_sweep_on_the_cluster_killed_after_two_points_reruns_only_the_rest(cluster, tiny_relay, tmp_path):
    """The driver of a 4-point sweep on the cluster is SIGKILLed once 2 points are written; the rerun (on the
    cluster again) writes the others and leaves the first ones as they were; the files are a local sweep's."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    s = tmp_path / "k.toml"
    s.write_text(f'out = "{out}/p_{{model}}_{{radio}}.json"\n[eval]\nsizes = "4,5"\ngames = 10\nseed = 7\n[grid]\n'
                 f'model = ["flood", "{tiny_relay}"]\nradio = ["disc:0.8", "disc:1.6"]\n')
    p = subprocess.Popen([sys.executable, "-m", "trainer.cli", "sweep", str(s), "--no-progress", "--ray",
                          cluster.address], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + 120
    while len(list(out.glob("*.json")) if out.exists() else []) < 2 and p.poll() is None \
            and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    before = {f: f.read_bytes() for f in out.glob("*.json")}
    assert 2 <= len(before) < 4, "the kill came after every point"
    r = CliRunner().invoke(app, ["sweep", str(s), "--no-progress", "--ray", cluster.address])
    assert r.exit_code == 0, r.output
    assert f"{4 - len(before)} points written, {len(before)} already done, 0 failed" in r.output
    assert all(f.read_bytes() == b for f, b in before.items())
    # Points as Ray tasks (the model's files sent through the object store) write what local workers write.
    local = tmp_path / "local.toml"
    local.write_text(s.read_text().replace(str(out), str(tmp_path / "local")))
    r = CliRunner().invoke(app, ["sweep", str(local), "--no-progress"])
    assert r.exit_code == 0 and "4 points written" in r.output, r.output

    def contents(folder):
        return {f.name: {k: v for k, v in json.loads(f.read_text()).items() if k not in ("provenance", "sweep")}
                for f in folder.glob("*.json")}

    assert len(contents(out)) == 4 and contents(out) == contents(tmp_path / "local")
    assert not ray.is_initialized()
