"""A team across hosts: Linux network namespaces on one bridge, real TCP between them (tests/netns.py).

A router in one namespace, the simulator in another and the agents over three more play, in lockstep,
the very games trainer eval plays; then the same with no router and no endpoints at all, the sessions
finding each other by multicast scouting across the bridge. Skipped, with the reason, where
namespaces cannot be made (not root)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import netns
import pytest

from sim.rollout import rollout

CLI = [sys.executable, "-m", "agentnet.cli"]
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


def start_agents(net: netns.Net, model: Path, team: str, tmp: Path, zflags: list[str]) -> dict[str, subprocess.Popen]:
    procs = {}
    for host, ids in SPREAD.items():
        h = net.hosts[host]
        procs[host] = h.run([*CLI, "run", "--id", ids, "--model", str(model), "--team", team, *zflags],
                            tmp / f"{host}.log")
    return procs


def play_sim(net: netns.Net, team: str, tmp: Path, zflags: list[str], n: int, games: int, seed: int) -> dict:
    out, log = tmp / "sim.json", tmp / "sim.log"
    p = net.hosts["s"].run([*CLI, "sim", "--team", team, "--n", str(n), "--games", str(games), "--seed", str(seed),
                            "--json", str(out), "--start-timeout", "90", *zflags], log)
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
    ep = f"tcp/{r.addr}:7447"
    r.run([*CLI, "router", "--listen", ep], tmp_path / "router.log")
    zflags = ["--zenoh-mode", "client", "--connect", ep, "--no-multicast"]
    agents = start_agents(net, tiny_model, team, tmp_path, zflags)
    res = play_sim(net, team, tmp_path, zflags, n, games, seed)
    same_games_as_eval(res, tiny_model, n, games, seed)
    assert len(res["processes"]) == 3  # three agent processes, on three hosts
    for host, p in agents.items():
        assert wait_exit(p, 30, tmp_path / f"{host}.log") == 0  # the simulator's shutdown reached every host


def test_lockstep_across_hosts_by_multicast_scouting(net, tiny_model, team, tmp_path):
    """No router and no endpoints: zenoh's defaults (peer mode, multicast scouting, tcp/[::]:0 listeners)."""
    n, games, seed = 4, 2, 7
    for h in ("s", *SPREAD):
        net.host(h)
    agents = start_agents(net, tiny_model, team, tmp_path, [])
    res = play_sim(net, team, tmp_path, [], n, games, seed)
    same_games_as_eval(res, tiny_model, n, games, seed)
    for host, p in agents.items():
        assert wait_exit(p, 30, tmp_path / f"{host}.log") == 0
