"""The compiled backend (agentnet/compiled.py): policy.pt2's programs compiled by AOTInductor give TorchScript's
bytes and actions on real game states, the cache never serves a program built for another torch or CPU, a host
without a compiler falls back to TorchScript with one message, and lockstep on it plays `trainer eval`'s games.

One tiny scan model with one small bucket (4 slots), compiled once for the module (about 40 s of one core) in
the module's own cache folder; the suite's other tests run TorchScript (conftest)."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

import agentnet.compiled as compiled
from agentnet.model import ModelError, load_model
from sim.game import initial_states
from sim.link import LinkSpec
from sim.observe import observe
from sim.rollout import rollout
from trainer.evaluate import evaluate, team_policy

pytestmark = pytest.mark.xdist_group("compiled")  # one worker builds the module's programs, once

CLI = [sys.executable, "-m", "agentnet.cli"]
N = 3  # teams of 3: 3 intruder and 3 message slots, in the one bucket of 4


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A tiny scan model (width 1) with policy.pt2, its programs compiled into the module's cache."""
    from trainer.export import export_model
    from trainer.model import Config, TeamNet

    cache = tmp_path_factory.mktemp("cache")
    mp = pytest.MonkeyPatch()
    mp.setenv("AGENTNET_CACHE", str(cache))
    mp.setenv("AGENTNET_COMPILE_TUNE", "0")  # timing the kernels' candidates would add a minute
    torch.manual_seed(0)
    net = TeamNet(Config(width=1, hidden=8, feat=8, layers=2, scan_dim=4, scan_layers=2))
    folder = export_model(net, tmp_path_factory.mktemp("scan"), programs=True, buckets=(4,))
    m = load_model(folder, backend="compiled")
    m.prepare(N)
    yield folder, cache
    mp.undo()


def states(games: int, seed: int):
    """Observations of real games: each game's states over its first steps, the expert playing."""
    res = rollout(N, seed, indices=range(games), policy="expert", record=True, max_time=0.4)
    t = res.traj
    T, G = t["phi"].shape[:2]
    o = observe(t["phi"].reshape(T * G, N), t["d_alive"].reshape(T * G, N), t["p"].reshape(T * G, N, 2),
                t["i_alive"].reshape(T * G, N), 360)
    K = T * G * N
    own = torch.from_numpy(o.own.astype(np.float32)).reshape(K, 2)
    intr = torch.from_numpy(o.intr.astype(np.float32)).reshape(K, N, 2)
    seen = torch.from_numpy(o.intr_mask).reshape(K, N)
    alive = torch.from_numpy(t["d_alive"].reshape(T * G, N))
    return own, intr, seen, alive


def test_the_same_bytes_and_actions_as_torchscript(built):
    folder, _ = built
    ts, cm = load_model(folder, backend="torchscript"), load_model(folder, backend="compiled")
    assert cm.backend == "compiled" and ts.backend == "torchscript"
    cm.prepare(N)
    own, intr, seen, alive = states(64, 7)
    K = own.shape[0]
    assert K > 5000
    with torch.inference_mode():
        said_ts, said_c = ts.psi(own, intr, seen), cm.psi(own, intr, seen)
        assert torch.equal(said_ts, said_c)
        # every agent hears its team's messages, a random 70 % of them
        team = said_ts.reshape(-1, 1, N, 1).expand(-1, N, N, 1).reshape(K, N, 1).contiguous()
        heard = (torch.rand(K, N, generator=torch.Generator().manual_seed(1)) < 0.7) & alive.repeat_interleave(N, 0)
        assert torch.equal(ts.mu(own, intr, seen, team, heard), cm.mu(own, intr, seen, team, heard))
        # one agent per call (an agent process), fewer slots than the bucket: padded, the same actions
        for k in range(0, K, 97):
            m = int(seen[k].sum())
            one = (own[k:k + 1], intr[k:k + 1, :m], seen[k:k + 1, :m], team[k:k + 1, :2], heard[k:k + 1, :2])
            assert torch.equal(ts.mu(*one), cm.mu(*one)) and torch.equal(ts.psi(*one[:3]), cm.psi(*one[:3]))


def test_a_call_beyond_every_bucket_runs_torchscript(built, caplog):
    folder, _ = built
    ts, cm = load_model(folder, backend="torchscript"), load_model(folder, backend="compiled")
    s = initial_states(9, 3, np.arange(4))
    o = observe(s.phi, s.d_alive, s.p, s.i_alive, 360)
    own = torch.from_numpy(o.own.astype(np.float32)).reshape(36, 2)
    intr = torch.from_numpy(o.intr.astype(np.float32)).reshape(36, 9, 2)
    seen = torch.from_numpy(o.intr_mask).reshape(36, 9)
    msgs, heard = torch.zeros(36, 9, 1, dtype=torch.uint8), torch.ones(36, 9, dtype=torch.bool)
    with caplog.at_level(logging.WARNING, "agentnet.compiled"), torch.inference_mode():
        for _ in range(2):
            assert torch.equal(cm.mu(own, intr, seen, msgs, heard), ts.mu(own, intr, seen, msgs, heard))
    said = [r.message for r in caplog.records if "TorchScript" in r.message]
    assert len(said) == 1 and "larger than every mu program" in said[0]


def test_the_cache_serves_only_its_own_torch_and_cpu(built, monkeypatch):
    folder, cache = built
    pt2 = folder / "policy.pt2"
    cxx = compiled.compiler()
    have = compiled.compile_program(pt2, "psi", cxx, tune=False)  # compiled by the fixture: served from the cache
    assert have.is_file() and have.parent.parent == cache

    def refuse(*a, **kw):
        raise AssertionError("compiled again")

    monkeypatch.setattr("torch._inductor.aoti_compile_and_package", refuse)
    t = time.monotonic()
    assert compiled.compile_program(pt2, "psi", cxx, tune=False) == have
    assert time.monotonic() - t < 5
    for name, patch in (("torch", lambda: monkeypatch.setattr(torch, "__version__", "2.99.0")),
                        ("cpu", lambda: monkeypatch.setattr(compiled, "cpu_id", lambda: "x86_64 | another | avx"))):
        with monkeypatch.context() as m:
            m.setattr(torch, "__version__", torch.__version__)  # restored after the block
            m.setattr(compiled, "cpu_id", compiled.cpu_id)
            patch()
            with pytest.raises(AssertionError, match="compiled again"):
                compiled.compile_program(pt2, "psi", cxx, tune=False)
            assert compiled.cache_key(pt2, "psi", cxx, False)["key"] not in have.parts, name
    # the settings and the policy's bytes are in the key too
    base = compiled.cache_key(pt2, "psi", cxx, False)["key"]
    assert compiled.cache_key(pt2, "psi", cxx, True)["key"] != base
    assert compiled.cache_key(pt2, "mu_4", cxx, False)["key"] != base
    assert base in have.parts


def test_no_compiler_falls_back_with_one_message(built, monkeypatch, caplog):
    folder, _ = built
    monkeypatch.setenv("PATH", "/nonexistent")
    monkeypatch.delenv("CXX", raising=False)
    monkeypatch.setattr("agentnet.model._SAID", set())
    assert compiled.compiler() is None
    with caplog.at_level(logging.WARNING, "agentnet.model"):
        a, b = load_model(folder, backend="auto"), load_model(folder, backend="auto")
    assert a.backend == b.backend == "torchscript"
    said = [r.message for r in caplog.records]
    assert len(said) == 1 and "no C++ compiler" in said[0], said
    with pytest.raises(ModelError, match="cannot run on the compiled backend: no C\\+\\+ compiler"):
        load_model(folder, backend="compiled")


def test_a_folder_without_programs_runs_torchscript(tiny_model, caplog, monkeypatch):
    monkeypatch.setattr("agentnet.model._SAID", set())
    with caplog.at_level(logging.WARNING, "agentnet.model"):
        assert load_model(tiny_model, backend="auto").backend == "torchscript"
    assert any("no policy.pt2" in r.message for r in caplog.records)
    with pytest.raises(ModelError, match="unknown backend"):
        load_model(tiny_model, backend="fast")


def test_lockstep_on_the_compiled_backend_plays_trainer_evals_games(built, tmp_path, team):
    """`agentnet launch --backend compiled`, 30 % drop, a container of two and an agent alone: the launcher builds
    the programs for the team (here: served from the cache), every agent plays them, and the games are those of
    `trainer eval` on the compiled backend, step for step."""
    folder, _ = built
    games, seed = 3, 5
    sc = tmp_path / "s.toml"
    sc.write_text(f'model = "{folder}"\nteam = "{team}"\nn = {N}\ngames = {games}\nseed = {seed}\n'
                  "processes = [[0, 1], [2]]\n")
    out, traj = tmp_path / "rep.json", tmp_path / "traj.npz"
    r = subprocess.run(CLI + ["launch", str(sc), "--backend", "compiled", "--drop", "0.3", "--json", str(out),
                              "--traj", str(traj)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rep = json.loads(out.read_text())
    assert rep["backend"] == "compiled" and rep["agent_exit_codes"] == {str(i): 0 for i in range(N)}
    m = load_model(folder, backend="compiled")
    m.prepare(N)
    ref = rollout(N, seed, indices=range(games), policy=team_policy(m.psi, m.mu), fov=m.fov, record=True,
                  link=LinkSpec(drop=0.3))
    (ev,) = evaluate(team_policy(m.psi, m.mu), m.fov, [N], games, seed, link=LinkSpec(drop=0.3))
    per = rep["results"][0]["per_game"]
    assert [(g["index"], g["expert"], g["policy"]) for g in per] == [(g["index"], g["expert"], g["policy"])
                                                                     for g in ev["per_game"]]
    got = np.load(traj)
    for k in ("phi", "d_alive", "p", "i_alive"):
        np.testing.assert_array_equal(got[k], ref.traj[k])


def test_trainer_export_adds_policy_pt2_to_a_folder(tmp_path):
    """`trainer export DIR --buckets 4` writes policy.pt2 beside psi.pt and mu.pt (left byte for byte) and lists it
    in the manifest; a bad --buckets is refused before anything is written."""
    from trainer.export import export_model
    from trainer.model import Config, TeamNet

    torch.manual_seed(1)
    net = TeamNet(Config(width=1, hidden=8, feat=8, layers=2, scan_dim=4, scan_layers=2))
    folder = export_model(net, tmp_path / "m", programs=False)
    before = {f: (folder / f).read_bytes() for f in ("psi.pt", "mu.pt")}
    assert "programs" not in json.loads((folder / "manifest.json").read_text())
    trainer = [sys.executable, "-m", "trainer.cli", "export", str(folder)]
    bad = subprocess.run(trainer + ["--buckets", "4,x"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--buckets must be positive integers" in bad.stderr
    assert not (folder / "policy.pt2").exists()
    r = subprocess.run(trainer + ["--buckets", "4"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["programs"]["file"] == "policy.pt2" and manifest["programs"]["mu"] == {"buckets": [4]}
    assert manifest["programs"]["torch"] == torch.__version__
    assert {f: (folder / f).read_bytes() for f in ("psi.pt", "mu.pt")} == before
    assert compiled.why_not(folder, manifest) is None  # this host can compile it


def test_auto_runs_compiled_only_where_built(built, tmp_path, monkeypatch, caplog):
    """auto never compiles: programs built for this machine (here by the fixture, or by `agentnet compile`) run;
    with none built, TorchScript plays and says once how to build them, and nothing is compiled."""
    folder, cache = built
    monkeypatch.setattr("agentnet.model._SAID", set())
    r = subprocess.run(CLI + ["compile", str(folder), "--team-size", str(N)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and f"teams of {N}: psi, mu_4 ready" in r.stdout, r.stderr
    m = load_model(folder, backend="auto")
    m.prepare(N)
    assert m.backend == "compiled"
    empty = tmp_path / "empty"
    monkeypatch.setenv("AGENTNET_CACHE", str(empty))
    with caplog.at_level(logging.WARNING, "agentnet.model"):
        for _ in range(2):
            m = load_model(folder, backend="auto")
            m.prepare(N)
            assert m.backend == "torchscript"
    said = [r.message for r in caplog.records]
    assert len(said) == 1 and "not built for this machine" in said[0] and "agentnet compile" in said[0], said
    own, intr, seen, _ = states(4, 3)
    ts = load_model(folder, backend="torchscript")
    with torch.inference_mode():
        assert torch.equal(m.psi(own, intr, seen), ts.psi(own, intr, seen))
    assert not any(empty.rglob("*.pt2"))
    bad = subprocess.run(CLI + ["compile", str(folder), "--team-size", "0"], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2 and "--team-size must be positive integers" in bad.stderr
