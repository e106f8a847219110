"""Agent containers: several defenders in one process, each the same agent on the wire and in reports.

Real launches (real processes, real Zenoh sessions through the launcher's router), small teams: every
grouping of 4 agents plays exactly trainer eval's games on clean links, and exactly the games that the
links' seeded draws predict on lossy ones; a container is killed whole and restarted whole."""

import logging
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import torch
from conftest import listening_session, reference_expert

from agentnet import wire
from agentnet.batch import msg_batch, obs_batch
from agentnet.launcher import launch
from agentnet.link import LinkSpec
from agentnet.model import load_model
from agentnet.scenario import ScenarioError, parse
from sim.rollout import rollout
from trainer.evaluate import evaluate, team_policy

CLI = [sys.executable, "-m", "agentnet.cli"]


def scenario(model, team, **kw):
    return parse({"model": str(model), "team": team, **kw}, f"{team}.toml")


# Parsing ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("spec,ids", [("3", [3]), ("0-4", [0, 1, 2, 3, 4]), ("0,2,5", [0, 2, 5]),
                                      ("7, 0-2", [0, 1, 2, 7]), ("63", [63]), ("64-66", [64, 65, 66]),
                                      ("255", [255])])
def test_parse_ids(spec, ids):
    assert wire.parse_ids(spec) == ids


@pytest.mark.parametrize("spec,why", [("", "not an id"), ("a", "not an id"), ("1-", "not an id"), ("-1", "not an id"),
                                      ("4-2", "backwards"), ("256", "0..255"), ("0-99999", "not an id"),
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


@pytest.mark.usefixtures("no_leaks")
@pytest.mark.parametrize("processes", [None, [[0, 1, 2, 3]], [[0, 1], [2, 3]], [[0, 2], [3], [1]]],
                         ids=["4x1", "1x4", "2x2", "mixed"])
def test_grouped_lockstep_plays_trainer_eval_games(tiny_model, team, processes):
    """Every grouping, the launcher's default of one agent per process (4x1) included: trainer eval's games on
    clean links, the links' seeded draws on lossy ones (a 30 % drop, measured), and the run's counters. (This
    took over test_runtime_launch's test_lockstep_reproduces_trainer_eval_and_drop_is_measured, which was the
    4x1 case on 4 games: every check of it is here, for every grouping.)"""
    n, games, seed = 4, 2, 5
    grouping = {"processes": processes} if processes else {}
    groups = processes or [[i] for i in range(n)]
    rep = launch(scenario(tiny_model, team, n=n, games=games, seed=seed, sweep={"drop": [0.0, 0.3]}, **grouping),
                 record=True)
    clean, lossy = rep["runs"]
    m = load_model(tiny_model)
    ref = rollout(n, seed, indices=range(games), policy=team_policy(m.psi, m.mu), fov=m.fov, record=True)
    per = clean["results"][0]["per_game"]
    assert [g["policy"] for g in per] == ref.captures.tolist()
    # Both columns against `trainer eval --model DIR` on the same games (trainer.evaluate, its own rollouts of the
    # expert and of the learned team) ...
    (ev,) = evaluate(team_policy(m.psi, m.mu), m.fov, [n], games, seed)
    cols = [(g["index"], g["expert"], g["policy"]) for g in per]
    assert cols == [(g["index"], g["expert"], g["policy"]) for g in ev["per_game"]]
    assert clean["results"][0]["expert_captures"] == pytest.approx(ev["expert_captures"])
    # ... and the expert column against an expert computed another way (the plain reference solver, game by game)
    assert [g["expert"] for g in per] == list(reference_expert(n, seed, games))
    assert clean["traj"]["phi"].shape == ref.traj["phi"].shape
    np.testing.assert_array_equal(clean["traj"]["phi"], ref.traj["phi"])  # step for step
    for r in (clean, lossy):
        assert r["width"] == 2 and r["bytes_per_msg"] <= 2 + 6
        assert r["msgs_sent"] > 0 and r["steps_per_s"] > 0 and r["p99_ms"] >= r["p50_ms"] > 0
        assert r["malformed"] == 0 and r["missing_acts"] == {}
    assert clean["link"]["measured_drop_rate"] == 0.0 and clean["missed_action_share"] == 0.0
    assert clean["warnings"] == []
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
    assert hosts == sorted(sorted(g) for g in groups)
    for ids in clean["processes"].values():
        assert len({agents[str(i)]["process"] for i in ids}) == 1
    # Lossy links: each receiver's own seeded draws (sim.link), wherever it runs, as trainer eval draws them.
    ref = rollout(n, seed, indices=range(games), policy=team_policy(m.psi, m.mu), fov=m.fov, record=True,
                  link=LinkSpec(drop=0.3))
    np.testing.assert_array_equal(lossy["traj"]["phi"], ref.traj["phi"])
    ln = lossy["link"]
    assert ln["configured_drop_rate"] == pytest.approx(0.3)
    assert abs(ln["measured_drop_rate"] - 0.3) < 4 * (0.3 * 0.7 / ln["offered"]) ** 0.5  # 4 sigma
    assert lossy["malformed"] == 0 and lossy["missing_acts"] == {}
    assert rep["agent_exit_codes"] == {str(i): 0 for i in range(n)}
    assert rep["scenario"]["processes"] == [sorted(g) for g in groups]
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


# Threads that die --------------------------------------------------------------------------------------------

def _die_in(model, team, monkeypatch, caplog, method: str, trigger) -> tuple[list[int], int, str]:
    """Run a real Container (its own zenoh session, in this process) whose Agent.`method` raises, and poke it
    from a second session with trigger(session, keys). Returns (exit codes it asked for, run()'s code, log)."""
    from agentnet.agent import Agent
    from agentnet.container import Container
    from agentnet.zconf import ZenohOptions

    def boom(self, *a, **kw):
        raise RuntimeError(f"injected into Agent.{method}")

    monkeypatch.setattr(Agent, method, boom)
    z, ep = listening_session()  # the poking session listens (on a port it got itself); the container connects
    c = Container([0], load_model(model), team, ZenohOptions(connect=[ep], multicast=False))
    codes: list[int] = []
    died = threading.Event()

    def fake_exit(code: int) -> None:  # instead of os._exit: the test process lives on
        codes.append(code)
        died.set()

    c.exit = fake_exit
    keys = wire.Keys(team)

    def poke() -> None:
        with z:
            up = threading.Event()
            sub = z.liveliness().declare_subscriber(keys.alive(0), lambda s: up.set(), history=True)
            end = time.monotonic() + 60
            while not (up.is_set() or died.is_set()) and time.monotonic() < end:  # the main loop may die first
                time.sleep(0.05)
            # A put reaches the container only once its subscriber's declaration has reached this session: poke
            # until the thread dies (once is enough when it has), rather than after a guessed delay.
            while up.is_set() and not died.is_set() and time.monotonic() < end:
                trigger(z, keys)
                died.wait(0.2)
            sub.undeclare()
        c.stop = True

    th = threading.Thread(target=poke, daemon=True)
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    th.start()
    try:
        with caplog.at_level(logging.INFO, logger="agentnet.agent"):
            code = c.run()
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
        c.stop = True
        th.join(20)
    return codes, code, caplog.text


@pytest.mark.parametrize("method,thread,trigger", [
    ("observe", "obs callback", lambda z, k: z.put(k.obs(0), b"anything")),
    ("offer", "msgs", lambda z, k: z.put(k.msg(1), wire.pack_msg(3, b"ab"))),
    ("ctl", "ctl callback", lambda z, k: z.put(k.ctl, wire.pack_ctl("start", 1, game=0))),
    ("timers", "main", lambda z, k: None),
], ids=["obs", "pump", "ctl", "main"])
def test_a_dying_thread_exits_the_process_loudly(tiny_model, team, monkeypatch, caplog, method, thread, trigger):
    """Any unexpected exception on a container thread (zenoh's callbacks, the message pump, the main loop) logs
    the thread and the exception and exits with CRASH_EXIT, rather than leaving a deaf agent up."""
    from agentnet.container import CRASH_EXIT

    codes, code, text = _die_in(tiny_model, team, monkeypatch, caplog, method, trigger)
    assert codes == [CRASH_EXIT] and CRASH_EXIT != 0
    assert f"agent 0: thread '{thread}' died: RuntimeError: injected into Agent.{method}; exiting with code 70" \
        in text
    assert "Traceback" in text  # where it died
    if thread == "main":
        assert code == CRASH_EXIT


def test_pump_ends_quietly_only_when_its_subscriber_is_closed(tiny_model, team):
    """The message pump's ZError is its normal end once its subscriber is being undeclared; any other time
    the channel is gone under a subscriber in use, and the process exits."""
    import zenoh

    from agentnet.container import CRASH_EXIT, Container

    class Closed:
        def recv(self):
            raise zenoh.ZError("channel closed")

    c = Container([0], load_model(tiny_model), team)
    codes: list[int] = []
    c.exit = codes.append
    closing = threading.Event()
    closing.set()
    c._pump(Closed(), closing)
    assert codes == []
    c._pump(Closed(), threading.Event())
    assert codes == [CRASH_EXIT]


CRASHING_AGENT = """
import sys
from agentnet.agent import Agent
orig = Agent.{method}
def boom(self, *a, **kw):
    if self.last_tick >= 15:
        raise RuntimeError("injected crash")
    return orig(self, *a, **kw)
Agent.{method} = boom
from agentnet.cli import main
sys.argv = ["agentnet", *sys.argv[1:]]
main()
"""


@pytest.mark.usefixtures("no_leaks")
@pytest.mark.parametrize("method,thread", [("offer", "msgs"), ("observe", "obs callback")])
def test_launch_reports_an_agent_whose_thread_died(tiny_model, team, tmp_path, monkeypatch, method, thread):
    """Agent 1's process (its own `agentnet run`) dies of an exception on a thread at tick ~15: the launch goes on
    without it, its exit code in the report is CRASH_EXIT, its log names the thread, the others exit 0."""
    from agentnet.container import CRASH_EXIT
    from agentnet.forkserver import ForkServer

    spawn = ForkServer.spawn

    def crashing(self, argv, log):  # only agent 1's process runs the crashing code: a python of its own
        if argv[argv.index("--id") + 1] != "1":
            return spawn(self, argv, log)
        argv[argv.index("--parent-pid") + 1] = str(os.getpid())  # its parent is this process, not the server
        with open(log, "ab") as out:
            return subprocess.Popen([sys.executable, "-c", CRASHING_AGENT.format(method=method), *argv],
                                    stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                    start_new_session=True)

    monkeypatch.setattr(ForkServer, "spawn", crashing)
    rep = launch(scenario(tiny_model, team, n=3, games=2, seed=3, max_steps=80), logs=tmp_path / "logs")
    assert rep["agent_exit_codes"] == {"0": 0, "1": CRASH_EXIT, "2": 0}
    log_text = (tmp_path / "logs" / "agent-1.log").read_text()
    assert f"agent 1: thread '{thread}' died: RuntimeError: injected crash; exiting with code {CRASH_EXIT}" in log_text
    left = [e for e in rep["events"] if e.get("event") == "leave" and e["agent"] == 1]
    assert left and left[0]["game"] == 0 and left[0]["step"] < 30, rep["events"]
    assert rep["results"][0]["games"] == 2  # the others played on


@pytest.mark.usefixtures("no_leaks")
def test_ids_past_63_play_trainer_eval_games(tiny_model, team):
    """70 v 70 in two containers (ids 0..69, so masks past 64 bits) and one 70-agent batch: one game cut at 6
    steps, step for step the game trainer eval plays, under a lossy link too."""
    from sim.game import DT

    n, steps, seed = 70, 6, 3
    rep = launch(scenario(tiny_model, team, n=n, games=1, seed=seed, max_steps=steps,
                          processes=[list(range(0, 35)), list(range(35, 70))], sweep={"drop": [0.0, 0.3]}),
                 record=True)
    m = load_model(tiny_model)
    for run, drop in zip(rep["runs"], (0.0, 0.3), strict=True):
        ref = rollout(n, seed, indices=[0], policy=team_policy(m.psi, m.mu), fov=m.fov, record=True,
                      max_time=steps * DT, link=LinkSpec(drop=drop))
        assert run["steps"] == steps
        np.testing.assert_array_equal(run["traj"]["phi"], ref.traj["phi"])
        assert set(run["drops"]) <= {"link_drop"} and run["missing_acts"] == {} and run["malformed"] == 0
        assert (run["drops"].get("link_drop", 0) > 0) == (drop > 0)
        assert sorted(run["agents"], key=int) == [str(i) for i in range(n)]
        assert all(a["acted"] == steps for a in run["agents"].values())
    assert rep["agent_exit_codes"] == {str(i): 0 for i in range(n)}
