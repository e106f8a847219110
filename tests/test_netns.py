"""A team across hosts: Linux network namespaces on one bridge, real TCP between them (tests/netns.py).

A router in one namespace, the simulator in another and the agents over three more play, in lockstep,
the very games trainer eval plays; then the same with no router and no endpoints at all, the sessions
finding each other by multicast scouting across the bridge. Skipped, with the reason, where
namespaces cannot be made (not root)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import netns
import numpy as np
import pytest

from agentnet.replay import read_bag
from sim.rollout import rollout

CLI = [sys.executable, "-m", "agentnet.cli"]
# agents and routers exit by themselves if this test process dies (ip netns exec execs: we are their parent)
PARENT = ["--parent-pid", str(os.getpid())]
WHY = netns.unavailable()
pytestmark = pytest.mark.skipif(WHY is not None, reason=f"no network namespaces here: {WHY}")

# Agents over three hosts: a container of two, and two agents of their own.
SPREAD = {"a1": "0-1", "a2": "2", "a3": "3"}


@pytest.fixture
def net():
    with netns.Net() as n:
        yield n


def wait_exit(p: subprocess.Popen, timeout: float, log: Path) -> int:
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{p.args[3:6]} did not finish in {timeout} s; log:\n{log.read_text()[-3000:]}")


def start_router(h: netns.Host, tmp: Path, *flags: str) -> str:
    """A router on host h, port 7447; returns its endpoint once it listens (clients give up at once otherwise)."""
    ep, log = f"tcp/{h.addr}:7447", tmp / "router.log"
    p = h.run([*CLI, "router", "--listen", ep, *PARENT, *flags], log)
    wait_listening_line(p, log)
    return ep


def wait_listening_line(p: subprocess.Popen, log: Path) -> None:
    """Until the router says it listens; it failed if it exits first. No clock of its own: a router that never
    comes up meets the test's timeout (pytest-timeout), however busy the machine."""
    while "listening on" not in log.read_text():
        assert p.poll() is None, log.read_text()
        time.sleep(0.05)


def start_agents(net: netns.Net, model: Path, team: str, tmp: Path, zflags: list[str]) -> dict[str, subprocess.Popen]:
    procs = {}
    for host, ids in SPREAD.items():
        h = net.hosts[host]
        procs[host] = h.run([*CLI, "run", "--id", ids, "--model", str(model), "--team", team, *PARENT, *zflags],
                            tmp / f"{host}.log")
    return procs


def play_sim(net: netns.Net, team: str, tmp: Path, zflags: list[str], n: int, games: int, seed: int,
             record: Path | None = None) -> dict:
    out, log = tmp / "sim.json", tmp / "sim.log"
    p = net.hosts["s"].run([*CLI, "sim", "--team", team, "--n", str(n), "--games", str(games), "--seed", str(seed),
                            "--json", str(out), "--start-timeout", "90", *zflags,
                            *(["--record", str(record)] if record else [])], log)
    assert wait_exit(p, 180, log) == 0, log.read_text()[-3000:]
    return json.loads(out.read_text())


def same_games_as_eval(res: dict, model: Path, n: int, games: int, seed: int) -> None:
    from agentnet.model import load_model
    from trainer.evaluate import team_policy

    m = load_model(model)
    ref = rollout(n, seed, indices=range(games), policy=team_policy(m.psi, m.mu), fov=m.fov)
    per_game = res["results"][0]["per_game"]
    assert [g["policy"] for g in per_game] == ref.captures.tolist()
    assert [g["breaches"] for g in per_game] == ref.breaches.tolist()
    assert [g["steps"] for g in per_game] == ref.steps.tolist()
    assert res["missing_acts"] == {} and res["malformed"] == 0


def test_namespaces_are_made_and_swept(tmp_path):
    with netns.Net() as n:
        a, b = n.host("x"), n.host("y")
        assert {a.ns, b.ns, n.hub} <= set(netns._namespaces())
        p = a.run(["sleep", "60"], tmp_path / "sleep.log")
        r = subprocess.run(["ip", "netns", "exec", b.ns, sys.executable, "-c",
                            f"import socket; socket.create_connection(('{a.addr}', 9), 0.5)"], capture_output=True)
        assert b"refused" in r.stderr.lower()  # reached a's address (nothing listens on port 9), over the bridge
    assert p.poll() is not None
    assert not [ns for ns in netns._namespaces() if ns.startswith(n.prefix)]
    stale = "anet999999999-hub"  # a run whose pid is gone
    subprocess.run(["ip", "netns", "add", stale], check=True)
    assert stale in netns.sweep() and stale not in netns._namespaces()


def test_lockstep_across_hosts_through_a_router(net, tiny_model, team, tmp_path):
    n, games, seed = 4, 3, 5
    r = net.host("r")
    for h in ("s", *SPREAD):
        net.host(h)
    ep = start_router(r, tmp_path)
    zflags = ["--zenoh-mode", "client", "--connect", ep, "--no-multicast"]
    agents = start_agents(net, tiny_model, team, tmp_path, zflags)
    res = play_sim(net, team, tmp_path, zflags, n, games, seed, record=tmp_path / "bag")
    same_games_as_eval(res, tiny_model, n, games, seed)
    assert len(res["processes"]) == 3  # three agent processes, on three hosts
    # the simulator's host recorded what the agents' links decided on theirs
    bag = read_bag(tmp_path / "bag")
    assert [g["captures"] for g in bag["games"]] == [g["policy"] for g in res["results"][0]["per_game"]]
    assert sorted(bag["agents"]) == list(range(n)) and bag["manifest"]["width"] == 2
    assert sum(len(r["decisions"]) for a in bag["agents"].values() for r in a["records"]) == res["link"]["offered"]
    for host, p in agents.items():
        assert wait_exit(p, 90, tmp_path / f"{host}.log") == 0  # the simulator's shutdown reached every host


def test_lockstep_across_hosts_by_multicast_scouting(net, tiny_model, team, tmp_path):
    """No router and no endpoints: zenoh's defaults (peer mode, multicast scouting, tcp/[::]:0 listeners)."""
    n, games, seed = 4, 2, 7
    for h in ("s", *SPREAD):
        net.host(h)
    agents = start_agents(net, tiny_model, team, tmp_path, [])
    res = play_sim(net, team, tmp_path, [], n, games, seed)
    same_games_as_eval(res, tiny_model, n, games, seed)
    for host, p in agents.items():
        assert wait_exit(p, 90, tmp_path / f"{host}.log") == 0


# Real link faults ------------------------------------------------------------------------------------------

# A cable cut is not a kill -9: no socket closes, so a session notices only when the peer's lease runs out
# (zenoh's default: 10 s, keep-alives every lease/4). The test shortens it for every session.
LEASE_MS = int(os.environ.get("AGENTNET_TEST_LEASE_MS", "2000"))


def test_cable_cuts_of_an_agent_and_of_the_simulator(net, tiny_model, team, tmp_path):
    n, games, seed = 4, 3, 3
    r = net.host("r")
    s = net.host("s")
    for h in SPREAD:
        net.host(h)
    conf = tmp_path / "lease.json5"
    conf.write_text(json.dumps({"transport": {"link": {"tx": {"lease": LEASE_MS, "keep_alive": 4}}}}))
    ep = start_router(r, tmp_path, "--zenoh-config", str(conf))
    zflags = ["--zenoh-mode", "client", "--connect", ep, "--no-multicast", "--zenoh-config", str(conf)]
    agents = start_agents(net, tiny_model, team, tmp_path, zflags)
    a3 = net.hosts["a3"]  # hosts agent 3 alone
    cuts = [{"game": 0, "step": 5, "hub": net.hub, "port": a3.port, "ids": [3], "away_steps": 15},
            {"game": 1, "step": 5, "hub": net.hub, "port": s.port, "ids": [0, 1, 2, 3], "away_steps": 10}]
    spec = {"team": team, "n": n, "games": games, "seed": seed, "out": str(tmp_path / "sim.json"), "cuts": cuts,
            "zenoh": {"connect": [ep], "mode": "client", "multicast": False, "config_file": str(conf)}}
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    log = tmp_path / "sim.log"
    p = s.run([sys.executable, str(Path(__file__).with_name("netns_sim.py")), str(tmp_path / "spec.json")], log)
    assert wait_exit(p, 240, log) == 0, log.read_text()[-3000:]
    res = json.loads((tmp_path / "sim.json").read_text())
    per_game = res["results"][0]["per_game"]
    assert [g["index"] for g in per_game] == list(range(games))  # every game reported
    assert all(g["steps"] > 20 for g in per_game[:2])  # both cut games went on past the return
    agent_cut, sim_cut = res["cuts"]
    assert agent_cut["ready"] and sim_cut["ready"]  # both came back, heard by every teammate
    for c in (agent_cut, sim_cut):  # no sooner than the lease allows (a busy machine only notices later)
        assert c.get("detect_s") is not None and 0.5 * LEASE_MS / 1000 < c["detect_s"]
    ev = {(e["agent"], e["event"], e["game"]): e["step"] for e in res["events"] if e["event"] in ("join", "leave")
          and e.get("game", -1) >= 0}
    back3, back_all = ev[(3, "join", 0)], ev[(0, "join", 1)]
    # Counted in steps, whatever the machine's speed: a leave is logged at the step during which the
    # simulator learns it; the start of that step or of the next finds it (the detection step); the simulator
    # plays away_steps more and, at the start of that step, mends the cable and waits there until the agents
    # are back, so their joins are logged at exactly that step.
    away0, away1 = cuts[0]["away_steps"], cuts[1]["away_steps"]
    leave3 = ev[(3, "leave", 0)]
    assert 5 <= leave3 and agent_cut["detect_step"] in (leave3, leave3 + 1)
    assert back3 == agent_cut["detect_step"] + away0
    leaves = [ev[(i, "leave", 1)] for i in range(n)]
    assert all(5 <= lv < back_all and ev[(i, "join", 1)] == back_all for i, lv in enumerate(leaves))
    # the simulator plays the steps away once it has lost them all; their leaves may be logged apart
    assert sim_cut["detect_step"] in (max(leaves), max(leaves) + 1) and back_all == sim_cut["detect_step"] + away1
    phi = np.asarray(res["phi"])  # (T+1, G, N): frame k is the state before step k
    assert np.all(phi[5:back3 + 1, 0, 3] == phi[5, 0, 3])  # the cut defender held, from the cut to its return
    assert np.all(phi[5:back_all + 1, 1, :] == phi[5, 1, :])  # with the simulator cut off, every defender held
    missed = {(e["game"], e["step"]): e["agents"] for e in res["events"] if e["event"] == "no_action"}
    # an action can miss its deadline only while the cut is not noticed yet; none after the return
    assert set(missed) <= {(0, k) for k in range(5, ev[(3, "leave", 0)] + 1)} | \
        {(1, k) for k in range(5, max(leaves) + 1)}
    assert all(a == [3] for (g, _), a in missed.items() if g == 0)
    for host, q in agents.items():
        assert wait_exit(q, 90, tmp_path / f"{host}.log") == 0
    print(f"lease {LEASE_MS} ms: agent cut noticed in {agent_cut['detect_s']} s, back in {agent_cut['return_s']} s; "
          f"simulator cut noticed in {sim_cut['detect_s']} s, back in {sim_cut['return_s']} s")


def test_secured_team_across_hosts(net, tiny_model, team, tmp_path):
    """docs/runtime.md's steps for real machines: `secure init --router tls/<router host>:7447`, then each
    host runs its role with its own config and no other Zenoh flag."""
    from agentnet import secure

    n, games, seed = 3, 2, 4
    r = net.host("r")
    for h in ("s", "a1", "a2", "a3"):
        net.host(h)
    d = tmp_path / "team"
    secure.init(d, team, n, f"tls/{r.addr}:7447")
    router = r.run([*CLI, "router", "--zenoh-config", str(d / "router.json5"), *PARENT], tmp_path / "router.log")
    wait_listening_line(router, tmp_path / "router.log")
    agents = {f"a{i + 1}": net.hosts[f"a{i + 1}"].run(
        [*CLI, "run", "--id", str(i), "--model", str(tiny_model), "--team", team, *PARENT, "--zenoh-config",
         str(d / f"agent-{i}.json5")], tmp_path / f"a{i + 1}.log") for i in range(n)}
    res = play_sim(net, team, tmp_path, ["--zenoh-config", str(d / "simulator.json5")], n, games, seed)
    same_games_as_eval(res, tiny_model, n, games, seed)
    for host, p in agents.items():
        assert wait_exit(p, 90, tmp_path / f"{host}.log") == 0
