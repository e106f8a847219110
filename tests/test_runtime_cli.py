"""The runtime's commands end to end, each in seconds with the tiny model: realtime mode (every tick out on
schedule, holds counted, max_age honoured), `agentnet monitor` on a live launch, `agentnet demo`, and
`agentnet launch --json` against trainer eval's numbers on the same seeded games."""

import json
import re
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict

import numpy as np
import pytest
from conftest import listening_session, png_pixels, reference_expert, share_of_colour

from agentnet import wire
from agentnet.launcher import launch
from agentnet.model import load_model
from agentnet.scenario import parse
from agentnet.zconf import ZenohOptions, open_session
from trainer.evaluate import evaluate, team_policy

CLI = [sys.executable, "-m", "agentnet.cli"]
pytestmark = pytest.mark.usefixtures("no_leaks")


def scenario(model, team, **kw):
    return parse({"model": str(model), "team": team, **kw}, f"{team}.toml")


def toml(path, **kw):
    """A scenario file: top-level values, then tables (dict values)."""
    val = lambda v: json.dumps(v)  # noqa: E731 - strings, numbers and lists of them read the same in TOML
    lines = [f"{k} = {val(v)}" for k, v in kw.items() if not isinstance(v, dict)]
    for k, t in kw.items():
        if isinstance(t, dict):
            lines += [f"[{k}]", *(f"{a} = {val(b)}" for a, b in t.items())]
    path.write_text("\n".join(lines) + "\n")
    return path


def trainer_eval(model, n: int, games: int, seed: int) -> dict:
    """`trainer eval --model DIR` on clean links: the learned team's and the expert's captures per game."""
    m = load_model(model)
    (res,) = evaluate(team_policy(m.psi, m.mu), m.fov, [n], games, seed)
    return res


def in_play(traj_alive: np.ndarray, steps: list[int]) -> dict[int, set[int]]:
    """Global tick (ticks run on across games) -> the defenders in play at its observation."""
    out, tick = {}, 0
    for g, s in enumerate(steps):
        for k in range(s):
            out[tick] = set(np.flatnonzero(traj_alive[k, g]).tolist())
            tick += 1
    return out


# Realtime ---------------------------------------------------------------------------------------------------

def test_realtime_publishes_every_tick_on_schedule_and_counts_holds(tiny_model, team, tmp_path):
    """Realtime at 50 Hz with 80 ms link latency and a 1 s comm deadline: each agent waits for teammates'
    messages that come 4 ticks late, so the next observation overtakes it and its action is missing, tick after
    tick. The simulator publishes every tick to every defender in play anyway, no faster than the rate, and
    counts every missing action as a hold."""
    rate, n = 50.0, 3
    seen: dict[int, set[int]] = defaultdict(set)
    held = []

    def watch(eps):  # the router is up; no agent is started yet, so no tick has gone out
        z = open_session(ZenohOptions(connect=[eps[1]], multicast=False))  # the monitor endpoint, its real port
        k = wire.Keys(team)
        sub = z.declare_subscriber(k.obs("*"), lambda s: seen[wire.unpack_obs(s.payload.to_bytes()).tick].add(
            wire.parse_id(str(s.key_expr))))
        held.append((sub, z))

    try:
        rep = launch(scenario(tiny_model, team, n=n, games=2, seed=6, mode="realtime", rate_hz=rate, max_steps=40,
                              comm_deadline_ms=1000, link={"latency_ms": 80.0}), monitor=["tcp/127.0.0.1:0"],
                     record=True, logs=tmp_path / "logs", on_listen=watch)
    finally:
        for sub, z in held:
            sub.undeclare()
            z.close()
    assert rep["mode"] == "realtime" and rep["rate_hz"] == rate
    per = rep["results"][0]["per_game"]
    steps = [g["steps"] for g in per]
    assert rep["steps"] == sum(steps) and len(per) == 2
    want = in_play(rep["traj"]["d_alive"], steps)
    assert dict(seen) == want  # every tick, to every defender in play, once each game-tick
    assert rep["steps_per_s"] <= rate * 1.05  # on schedule: never faster than the rate
    ticks_in_play = defaultdict(int)
    for ids in want.values():
        for i in ids:
            ticks_in_play[i] += 1
    missing = {int(i): c for i, c in rep["missing_acts"].items()}
    assert rep["drops"]["missing_act"] == sum(missing.values())
    for i in range(n):  # held nearly every tick it was in play, never more
        assert 0.8 * ticks_in_play[i] <= missing.get(i, 0) <= ticks_in_play[i], (i, missing, ticks_in_play)
    assert rep["drops"].get("overtaken", 0) > 0
    assert any(e.get("event") == "no_action" for e in rep["events"])
    assert rep["agent_exit_codes"] == {str(i): 0 for i in range(n)}


def test_realtime_max_age(tiny_model, team, tmp_path):
    """Realtime at 50 Hz, 50 ms link latency (a teammate's message arrives 2-3 ticks after its tick) and a 2 ms
    comm deadline (agents act before it arrives): with max_age 0 no teammate's message is ever used (each is
    stale on arrival), with max_age 1 they are too old, with max_age 8 most ticks use them."""
    got = {}
    for age in (0, 1, 8):
        rep = launch(scenario(tiny_model, f"{team}-{age}", n=3, games=1, seed=2, mode="realtime", rate_hz=50.0,
                              max_steps=40, comm_deadline_ms=2, max_age=age, link={"latency_ms": 50.0},
                              processes=[[0, 1], [2]]),
                     logs=tmp_path / f"logs-{age}")
        assert rep["agent_exit_codes"] == {"0": 0, "1": 0, "2": 0}
        got[age] = rep
    offered = {a: r["link"]["offered"] for a, r in got.items()}
    assert min(offered.values()) > 50
    assert got[0]["msgs_delivered"] == 0 and got[0]["drops"].get("stale", 0) > 0.5 * offered[0]
    assert got[1]["msgs_delivered"] <= 0.05 * offered[1] and got[1]["drops"].get("too_old", 0) > 0.5 * offered[1]
    assert got[8]["msgs_delivered"] >= 0.6 * offered[8] and got[8]["drops"].get("too_old", 0) == 0


def test_realtime_never_reads_a_message_of_the_game_before(tiny_model, team, tmp_path):
    """Realtime at 50 Hz, 50 ms latency (a message arrives 2-3 ticks after its tick), a 2 ms comm deadline and
    max_age 8, three games of 30 steps: the last messages of a game arrive during the first ticks of the next,
    young enough for max_age (ticks run on across games), and are never read there. Seen from outside, through
    the monitor endpoint: a recorded run's actions carry each agent's inbox codes for the tick it acted on."""
    codes: list[tuple[int, int, bytes]] = []  # (tick, agent, inbox code per sender)
    game_of: dict[int, int] = {}  # tick -> game
    held = []

    def on_act(s):
        a = wire.unpack_act(s.payload.to_bytes())
        if a.action is not None and a.rec is not None and a.rec.inbox:
            codes.append((a.tick, wire.parse_id(str(s.key_expr)), bytes(a.rec.inbox)))

    def on_obs(s):
        o = wire.unpack_obs(s.payload.to_bytes())
        game_of[o.tick] = o.game

    def watch(eps):  # before any agent starts: every tick and every action is seen
        z = open_session(ZenohOptions(connect=[eps[1]], multicast=False))
        k = wire.Keys(team)
        held.append(z)
        held.extend([z.declare_subscriber(k.act("*"), on_act), z.declare_subscriber(k.obs("*"), on_obs)])

    try:
        rep = launch(scenario(tiny_model, team, n=3, games=3, seed=2, mode="realtime", rate_hz=50.0, max_steps=30,
                              comm_deadline_ms=2, max_age=8, link={"latency_ms": 50.0}),
                     monitor=["tcp/127.0.0.1:0"], logs=tmp_path / "logs", bags=tmp_path / "bag", on_listen=watch)
    finally:
        for h in held[1:]:
            h.undeclare()
        if held:
            held[0].close()
    assert rep["agent_exit_codes"] == {"0": 0, "1": 0, "2": 0}
    first = {}
    for tick, g in sorted(game_of.items()):
        first.setdefault(g, tick)
    assert sorted(first) == [0, 1, 2]
    read = (wire.READ, wire.READ_OLDER)
    by_step: dict[int, list[bytes]] = defaultdict(list)
    for tick, _, inbox in codes:
        by_step[tick - first[game_of[tick]]].append(inbox)
    assert by_step[0] and by_step[1]
    for step in (0, 1):  # nothing of this game can be in yet, and nothing of the game before is read
        assert not any(c in read for inbox in by_step[step] for c in memoryview(inbox).cast("b")), step
    # the positive control: later in a game, older ticks' messages are read (what the game before's would be)
    later = [c for st, ib in by_step.items() if st >= 4 for x in ib for c in memoryview(x).cast("b")]
    assert wire.READ_OLDER in later


# agentnet monitor ---------------------------------------------------------------------------------------------

LINE = re.compile(r"^\s*[\d.]+ (\w+)(?:/(\d+))?\s+(.*)$")


def test_monitor_sees_a_live_launch(tiny_model, team, tmp_path):
    mon, lines, readers = [], [], []

    def start_monitor(eps):  # the router listens on the monitor endpoint now, on the port it got
        p = subprocess.Popen(CLI + ["monitor", "--team", team, "--connect", eps[1], "--no-multicast", "--duration",
                                    "100"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        mon.append(p)
        readers.append(threading.Thread(target=lambda: lines.extend(iter(p.stdout.readline, "")), daemon=True))
        readers[0].start()

    try:
        rep = launch(scenario(tiny_model, team, n=3, games=2, seed=1, agents_per_process=3),
                     monitor=["tcp/127.0.0.1:0"], logs=tmp_path / "logs", on_listen=start_monitor)
        deadline = time.monotonic() + 30  # it prints behind the team: wait for the agents' leaves at the end
        while sum(" leave" in ln for ln in list(lines)) < 3 and time.monotonic() < deadline:
            time.sleep(0.1)
        mon[0].send_signal(signal.SIGINT)
        mon[0].wait(30)
        err = mon[0].stderr.read()
        readers[0].join(30)  # it has taken the last lines when it meets the end of the monitor's output
        out = "".join(lines)
    finally:
        for p in mon:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert mon[0].returncode == 0, err
    obs, kinds = defaultdict(set), defaultdict(int)
    alive = set()
    for ln in out.splitlines():
        m = LINE.match(ln)
        assert m, ln
        kind, who, what = m.groups()
        kinds[kind] += 1
        assert "undecodable" not in what, ln
        if kind == "obs":
            obs[int(re.match(r"tick (\d+) game \d+ alive (True|False)", what).group(1))].add(int(who))
        elif kind == "alive":
            alive.add((int(who), what))
    assert {"obs", "msg", "act", "ctl", "alive"} <= set(kinds), kinds
    assert alive == {(i, e) for i in range(3) for e in ("join", "leave")}  # the team came up, and went at the end
    # From the first tick it saw, every observation of the run, to the end.
    first = min(obs)
    assert sorted(obs) == list(range(first, rep["steps"])) and first < rep["steps"] // 2
    assert kinds["msg"] > 0 and kinds["act"] >= kinds["obs"] // 2
    assert "'type': 'start'" in out and "'type': 'shutdown'" in out


# agentnet demo ----------------------------------------------------------------------------------------------

def test_demo_with_a_tiny_model(tiny_model, tmp_path):
    out = tmp_path / "demo"
    r = subprocess.run(CLI + ["demo", "--model", str(tiny_model), "--out", str(out), "--games", "1"],
                       capture_output=True, text=True, timeout=90)
    assert r.returncode == 0, r.stderr
    assert "team @ drop 0 " in r.stdout and "team @ drop 0.3" in r.stdout and f"picture: {out / 'demo.png'}" in r.stdout
    rep = json.loads((out / "demo.json").read_text())
    assert [run["sweep_point"] for run in rep["runs"]] == [{"drop": 0.0}, {"drop": 0.3}]
    px = png_pixels(out / "demo.png")  # one game under each link condition, side by side
    h, w, _ = px.shape
    assert 1.5 < w / h < 2.5, px.shape
    for half in (px[:, : w // 2], px[:, w // 2:]):
        assert share_of_colour(half, "0.94") > 0.05  # its disc
        for d in range(7):  # 7 v 7: every defender's path in its colour
            assert share_of_colour(half, f"C{d}") > 1e-5, d
    assert sorted(p.name for p in out.glob("traj-*.npz")) == ["traj-0.npz", "traj-1.npz"]
    clean, lossy = (run["results"][0] for run in rep["runs"])
    ref = trainer_eval(tiny_model, 7, 1, 0)  # the demo's 7 v 7, seed 0
    assert [g["policy"] for g in clean["per_game"]] == [g["policy"] for g in ref["per_game"]]
    assert [g["expert"] for g in clean["per_game"]] == [g["expert"] for g in ref["per_game"]]
    assert [g["expert"] for g in clean["per_game"]] == list(reference_expert(7, 0, 1))  # the plain solver's expert
    assert clean["games"] == lossy["games"] == 1
    assert 0.2 < rep["runs"][1]["link"]["measured_drop_rate"] < 0.4
    assert all(c == 0 for c in rep["agent_exit_codes"].values())


# agentnet launch --json -------------------------------------------------------------------------------------

def test_launch_json_matches_trainer_eval(tiny_model, team, tmp_path):
    n, games, seed = 3, 3, 7
    sc = toml(tmp_path / "s.toml", model=str(tiny_model), team=team, n=n, games=games, seed=seed)
    path = tmp_path / "out" / "report.json"
    r = subprocess.run(CLI + ["launch", str(sc), "--json", str(path), "--logs", str(tmp_path / "logs")],
                       capture_output=True, text=True, timeout=90)
    assert r.returncode == 0, r.stderr
    rep = json.loads(path.read_text())
    for k in ("model", "fov", "width", "drop", "seed", "results", "steps_per_s", "p50_ms", "p99_ms", "msgs_sent",
              "msgs_delivered", "bytes_per_msg", "malformed", "faults"):
        assert k in rep, k
    m = load_model(tiny_model)
    assert (rep["model"], rep["fov"], rep["width"], rep["drop"], rep["seed"]) == (str(m.path), m.fov, 2, 0.0, seed)
    (res,) = rep["results"]
    for k in ("n", "games", "expert_captures", "policy_captures", "ratio", "per_game"):
        assert k in res, k
    ref = trainer_eval(tiny_model, n, games, seed)
    assert (res["n"], res["games"]) == (n, games)
    assert [g["index"] for g in res["per_game"]] == [g["index"] for g in ref["per_game"]] == list(range(games))
    assert [g["policy"] for g in res["per_game"]] == [g["policy"] for g in ref["per_game"]]
    assert [g["expert"] for g in res["per_game"]] == [g["expert"] for g in ref["per_game"]]
    assert [g["expert"] for g in res["per_game"]] == list(reference_expert(n, seed, games))  # the plain solver's
    for k in ("expert_captures", "policy_captures", "ratio"):
        assert res[k] == pytest.approx(ref[k]), k
    assert rep["steps_per_s"] > 0 and rep["p99_ms"] >= rep["p50_ms"] > 0
    assert rep["msgs_sent"] > 0 and rep["msgs_delivered"] > 0 and 0 < rep["bytes_per_msg"] <= 2 + 6
    assert rep["malformed"] == 0 and rep["faults"] == []
    assert rep["agent_exit_codes"] == {str(i): 0 for i in range(n)}
    assert f"team {team}: n={n}, {games} games, seed {seed}" in r.stdout


def test_an_agent_of_wire_version_1_is_named_not_waited_for(team):
    """An agent of the release before ids passed 63 sends its peers mask as a msgpack integer. The simulator
    stops at once with an error that says so (exit code 1), instead of waiting out --start-timeout."""
    import msgpack

    z, ep = listening_session()
    k = wire.Keys(team)
    token = z.liveliness().declare_token(k.alive(0))
    stop = threading.Event()

    def old_agent():  # a version-1 status, as that release sent it every half second
        while not stop.wait(0.2):
            z.put(k.act(0), msgpack.packb([-1, None, 0, {"model": "x", "run": "r"}]))

    t = threading.Thread(target=old_agent)
    t.start()
    try:
        # A start timeout far past the run's own limit: a simulator that waited it out would fail the test by
        # that limit, whatever the machine's speed, and the error must name the old agent, not a timeout.
        p = subprocess.run([*CLI, "sim", "--n", "1", "--team", team, "--connect", ep, "--no-multicast",
                            "--start-timeout", "3600"], capture_output=True, text=True, timeout=110)
    finally:
        stop.set()
        t.join()
        token.undeclare()
        z.close()
    assert p.returncode == 1, p.stderr
    assert "wire version 1" in p.stderr and f"agentnet/{team}/act/0" in p.stderr
