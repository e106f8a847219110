"""Agent containers: several defenders in one process, each the same agent on the wire and in reports.

Real launches (real processes, real Zenoh sessions through the launcher's router), small teams: every
grouping of 4 agents plays exactly trainer eval's games on clean links, and exactly the games that the
links' seeded draws predict on lossy ones; a container is killed whole and restarted whole."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from agentnet import wire
from agentnet.batch import msg_batch, obs_batch
from agentnet.launcher import launch
from agentnet.link import Link, LinkSpec
from agentnet.model import load_model
from agentnet.scenario import ScenarioError, parse
from sim.rollout import rollout
from trainer.evaluate import team_policy

CLI = [sys.executable, "-m", "agentnet.cli"]


def scenario(model, team, **kw):
    return parse({"model": str(model), "team": team, **kw}, f"{team}.toml")


# Parsing ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("spec,ids", [("3", [3]), ("0-4", [0, 1, 2, 3, 4]), ("0,2,5", [0, 2, 5]),
                                      ("7, 0-2", [0, 1, 2, 7]), ("63", [63])])
def test_parse_ids(spec, ids):
    assert wire.parse_ids(spec) == ids


@pytest.mark.parametrize("spec,why", [("", "not an id"), ("a", "not an id"), ("1-", "not an id"), ("-1", "not an id"),
                                      ("4-2", "backwards"), ("64", "0..63"), ("0-99999", "not an id"),
                                      ("1,1", "twice"), ("0-3,2", "twice")])
def test_parse_ids_rejects(spec, why):
    with pytest.raises(ValueError, match=why):
        wire.parse_ids(spec)


def test_cli_rejects_a_bad_id_list(tiny_model):
    r = subprocess.run(CLI + ["run", "--id", "4-2", "--model", str(tiny_model)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "--id: '4-2': the range 4-2 runs backwards" in r.stderr
    assert "Traceback" not in r.stderr


def test_scenario_grouping():
    def procs(**kw):
        return parse({"model": "m", **kw}, "g.toml").processes

    assert procs(n=3) == [[0], [1], [2]]
    assert procs(n=5, agents_per_process=2) == [[0, 1], [2, 3], [4]]
    assert procs(n=5, processes=[[4, 3], [0, 1, 2]]) == [[3, 4], [0, 1, 2]]
    assert procs(n=5, processes=[[0, 2]]) == [[0, 2], [1], [3], [4]]  # the others run one per process
    sc = parse({"model": "m", "n": 7, "agents": 6, "agents_per_process": 3,
                "faults": [{"kind": "add", "agent": 6, "step": 5}, {"kind": "kill", "agent": 4, "step": 9},
                           {"kind": "restart", "process": 1, "step": 20}]}, "g.toml")
    assert sc.processes == [[0, 1, 2], [3, 4, 5], [6]]
    assert [f.process for f in sc.faults] == [2, 1, 1]
    assert sc.to_dict()["processes"] == sc.processes


@pytest.mark.parametrize("data,field", [
    ({"processes": [[0, 1], [1, 2]]}, "processes must be disjoint"),
    ({"processes": [[0, 5]]}, "processes must be disjoint"),
    ({"processes": [[]]}, "processes must be disjoint"),
    ({"processes": [[0, 1]], "agents_per_process": 2}, "not both"),
    ({"agents_per_process": 0}, "agents_per_process must be >= 1"),
    ({"agents": 2, "processes": [[1, 2]]}, r"processes\[0\] = \[1, 2\] mixes"),
    ({"faults": [{"kind": "kill", "process": 3}]}, r"faults\[0\]\.process must be in 0\.\.2"),
    ({"faults": [{"kind": "kill", "agent": 1, "process": 1}]}, "one of them"),
    ({"faults": [{"kind": "link", "link": {}, "process": 1}]}, "takes no 'process'"),
    ({"agents_per_process": 2, "faults": [{"kind": "kill", "agent": 0}, {"kind": "kill", "agent": 1, "step": 5}]},
     r"faults\[1\] \(kill agent 1 at game 0 step 5\): that process is not running then"),
])
def test_bad_grouping_names_the_field(data, field):
    with pytest.raises(ScenarioError, match=field):
        parse({"model": "m", "n": 3, **data}, "bad.toml")


# Batching -----------------------------------------------------------------------------------------------

def test_batched_psi_mu_equal_one_agent_calls(tiny_model):
    """Padding to a common M and J changes nothing: each agent's message and action in a batch are those of a
    K = 1 call on its own, unpadded inputs."""
    m = load_model(tiny_model)
    rng = np.random.default_rng(0)
    obs = [(rng.normal(size=2).astype(np.float32), rng.normal(size=(k, 2)).astype(np.float32) * 2)
           for k in (0, 3, 1, 5, 2)]
    with torch.inference_mode():
        said = m.psi(*obs_batch(obs)).numpy()
        alone = [m.psi(*obs_batch([o])).numpy()[0] for o in obs]
        np.testing.assert_array_equal(said, np.stack(alone))
        heard = [[bytes(rng.integers(0, 256, m.width, dtype=np.uint8)) for _ in range(j)] for j in (1, 4, 2, 3, 1)]
        acts = m.mu(*obs_batch(obs), *msg_batch(heard, m.width)).numpy()
        alone = [int(m.mu(*obs_batch([o]), *msg_batch([h], m.width))[0]) for o, h in zip(obs, heard, strict=True)]
    assert acts.tolist() == alone
    own, intr, seen = obs_batch([obs[1]])
    assert intr.shape == (1, 3, 2) and bool(seen.all())  # K = 1: no padding at all


# Real launches --------------------------------------------------------------------------------------------

def counters(traj_alive: np.ndarray, steps: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Messages each agent sends, and teammates' messages it hears, on clean links: one per tick in play, and
    one per teammate in play at that tick. traj_alive (T+1, G, N)."""
    sent = np.zeros(traj_alive.shape[2], int)
    heard = np.zeros_like(sent)
    for g, s in enumerate(steps):
        a = traj_alive[:s, g].astype(int)  # the defenders in play at each tick's observation
        sent += a.sum(0)
        heard += (a * (a.sum(1, keepdims=True) - 1)).sum(0)
    return sent, heard


def lossy_reference(model, n: int, seed: int, games: int, drop: float) -> list[np.ndarray]:
    """The runtime's lockstep games at independent drop `drop`, played in-process: receiver r hears sender s at
    tick t exactly when agentnet.link's seeded draw for (seed, s, r, t) delivers. Ticks run on across games.
    Returns each game's phi trajectory (steps + 1, N)."""
    m = load_model(model)
    links = {(s, r): Link(LinkSpec(drop=drop), seed, s, r) for s in range(n) for r in range(n)}
    tick = [0]

    @torch.no_grad()
    def policy(obs):
        B, N, M, _ = obs.intr.shape
        own = torch.from_numpy(obs.own.astype(np.float32)).reshape(N, 2)
        intr = torch.from_numpy(obs.intr.astype(np.float32)).reshape(N, M, 2)
        seen = torch.from_numpy(obs.intr_mask).reshape(N, M)
        msg = m.psi(own, intr, seen)
        heard = np.zeros((N, N), bool)
        for r in range(N):
            for s in range(N):
                heard[r, s] = obs.agent_mask[0, s] and (s == r or bool(links[s, r].offer(tick[0])))
        tick[0] += 1
        act = m.mu(own, intr, seen, msg.expand(N, N, m.width).contiguous(), torch.from_numpy(heard))
        return np.where(obs.agent_mask, act.numpy().reshape(1, N), 0)

    return [rollout(n, seed, indices=[i], policy=policy, fov=m.fov, record=True).traj["phi"][:, 0]
            for i in range(games)]


@pytest.mark.usefixtures("no_leaks")
@pytest.mark.parametrize("processes", [[[0, 1, 2, 3]], [[0, 1], [2, 3]], [[0, 2], [3], [1]]],
                         ids=["1x4", "2x2", "mixed"])
def test_grouped_lockstep_plays_trainer_eval_games(tiny_model, team, processes):
    n, games, seed = 4, 3, 5
    rep = launch(scenario(tiny_model, team, n=n, games=games, seed=seed, processes=processes,
                          sweep={"drop": [0.0, 0.3]}), record=True)
    clean, lossy = rep["runs"]
    m = load_model(tiny_model)
    ref = rollout(n, seed, indices=range(games), policy=team_policy(m.psi, m.mu), fov=m.fov, record=True)
    per = clean["results"][0]["per_game"]
    assert [g["policy"] for g in per] == ref.captures.tolist()
    np.testing.assert_array_equal(clean["traj"]["phi"], ref.traj["phi"])  # step for step
    # Each hosted agent is its own agent in the report: its own counters, the same as in a process of its own.
    sent, heard = counters(ref.traj["d_alive"], [g["steps"] for g in per])
    agents = clean["agents"]
    assert sorted(agents) == [str(i) for i in range(n)]
    assert [agents[str(i)]["sent"] for i in range(n)] == sent.tolist()
    assert [agents[str(i)]["acted"] for i in range(n)] == sent.tolist()
    assert [agents[str(i)]["delivered"] for i in range(n)] == heard.tolist()
    assert clean["drops"] == {} and clean["missing_acts"] == {}
    # ... and only its process field tells who shares a process.
    hosts = sorted(sorted(ids) for ids in clean["processes"].values())
    assert hosts == sorted(sorted(g) for g in processes)
    for ids in clean["processes"].values():
        assert len({agents[str(i)]["process"] for i in ids}) == 1
    # Lossy links: each receiver's own seeded draws, wherever it runs.
    for g, phi in enumerate(lossy_reference(tiny_model, n, seed, games, 0.3)):
        np.testing.assert_array_equal(lossy["traj"]["phi"][:len(phi), g], phi)
    assert 0.2 < lossy["link"]["measured_drop_rate"] < 0.4
    assert lossy["malformed"] == 0 and lossy["missing_acts"] == {}
    assert rep["agent_exit_codes"] == {str(i): 0 for i in range(n)}
    assert rep["scenario"]["processes"] == [sorted(g) for g in processes]
    assert rep["rss_mb"]["agents"] > 0


@pytest.mark.usefixtures("no_leaks")
def test_container_add_kill_restart(tiny_model, team):
    faults = [{"kind": "add", "process": 1, "step": 10}, {"kind": "kill", "agent": 3, "step": 25},
              {"kind": "restart", "process": 1, "step": 45}]
    rep = launch(scenario(tiny_model, team, n=4, agents=[0, 1], games=2, seed=2, processes=[[0, 1], [2, 3]],
                          faults=faults))
    steps = [g["steps"] for g in rep["results"][0]["per_game"]]
    assert steps[0] > 45 and len(steps) == 2  # the game went on past every fault, and the next one ran
    ev = {(e["agent"], e["event"], e["step"]) for e in rep["events"] if e.get("game") == 0
          and e["event"] in ("join", "leave") and e["step"] < steps[0]}
    for i in (2, 3):  # both hosted agents come, die and come back together
        assert {(i, "join", 10), (i, "leave", 25), (i, "join", 45)} <= ev
    assert not any(e[0] in (0, 1) and e[1] == "leave" for e in ev)
    applied = [(f["kind"], f["process"], f["agents"], f["applied_step"]) for f in rep["faults"]]
    assert applied == [("add", 1, [2, 3], 10), ("kill", 1, [2, 3], 25), ("restart", 1, [2, 3], 45)]
    assert all(f["ready"] for f in rep["faults"] if f["kind"] != "kill")
    assert rep["missing_acts"] == {} and rep["malformed"] == 0
    assert sorted(rep["agents"]) == ["0", "1", "2", "3"]
    assert rep["agent_exit_codes"] == {str(i): 0 for i in range(4)}
    assert len(rep["processes"]) == 2  # the restarted container reports from its new process


def test_container_stops_cleanly_on_sigterm(tiny_model, team, no_leaks):
    p = subprocess.Popen(CLI + ["run", "--id", "0,2,5", "--model", str(tiny_model), "--team", team, "--parent-pid",
                                str(os.getpid()), "--no-multicast"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True)
    deadline = time.monotonic() + 30
    lines = []
    while time.monotonic() < deadline:
        line = p.stdout.readline()
        lines.append(line)
        if "up in" in line:
            break
    p.send_signal(signal.SIGTERM)
    out = "".join(lines) + p.communicate(timeout=20)[0]
    assert p.returncode == 0, out
    assert "agents 0,2,5 up in" in out
    for i in (0, 2, 5):
        assert f"agent {i} exits: 0 ticks acted" in out
