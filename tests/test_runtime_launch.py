"""Real launches: a simulator session in this process, agent processes over real Zenoh sessions on this
machine. Short games and small teams, so the file runs in well under a minute of wall time."""

import os
import signal
import subprocess
import sys
import threading
import time

import msgpack
import pytest
from conftest import agents_of

from agentnet import wire
from agentnet.launcher import launch
from agentnet.report import summary
from agentnet.scenario import parse
from agentnet.zconf import ZenohOptions, open_session

pytestmark = pytest.mark.usefixtures("no_leaks")


def scenario(model, team, **kw):
    return parse({"model": str(model), "team": team, **kw}, f"{team}.toml")


def test_realtime_run_that_misses_its_ticks_says_so(tiny_model, team):
    # 2 kHz: no agent process on this machine answers within half a millisecond every time
    rep = launch(scenario(tiny_model, team, n=3, games=1, seed=1, mode="realtime", rate_hz=2000.0, max_steps=300))
    share = rep["missed_action_share"]
    assert 0.01 < share <= 1.0 and sum(rep["missing_acts"].values()) > 0.01 * rep["steps"]
    (warning,) = rep["warnings"]
    assert f"{100 * share:.1f} % of actions missed their tick" in warning and "rate" in warning
    assert f"WARNING: {warning}" in summary(rep)


def test_bursty_delayed_duplicated_links(tiny_model, team):
    link = {"loss": "gilbert", "burst": 3.0, "latency_ms": 3.0, "jitter_ms": 2.0, "duplicate": 0.2}
    rep = launch(scenario(tiny_model, team, n=4, games=2, max_steps=80, link=link, max_age=2,
                          sweep={"drop": [0.2, 0.6]}, agents_per_process=2))
    for r, p in zip(rep["runs"], (0.2, 0.6), strict=True):
        ln = r["link"]
        assert abs(ln["measured_drop_rate"] - p) < 0.08, ln
        delivered_copies = ln["offered"] - ln["dropped"]
        assert ln["duplicated"] == pytest.approx(0.2 * delivered_copies, rel=0.25)
        # 1-5 ms at 20 ms ticks: a message that gets through is read from the tick after its own on (the same
        # one again while the next is lost, up to max_age), never lost as late
        assert r["msgs_delivered"] > 0.5 * delivered_copies and r["drops"].get("late", 0) == 0


def test_kill_restart_and_join(tiny_model, team):
    faults = [{"kind": "add", "agent": 3, "step": 10}, {"kind": "kill", "agent": 1, "step": 25},
              {"kind": "restart", "agent": 1, "step": 45}]
    rep = launch(scenario(tiny_model, team, n=4, agents=3, games=2, seed=2, faults=faults))
    steps = [g["steps"] for g in rep["results"][0]["per_game"]]
    assert steps[0] > 45 and len(steps) == 2  # the game went on past every fault, and the next one ran
    ev = [(e["agent"], e["event"], e["game"], e["step"]) for e in rep["events"] if e.get("game", -1) >= 0
          and e["event"] in ("join", "leave") and e["step"] < steps[0]]
    assert (3, "join", 0, 10) in ev and (1, "leave", 0, 25) in ev and (1, "join", 0, 45) in ev
    applied = [(f["kind"], f["agent"], f["applied_step"]) for f in rep["faults"]]
    assert applied == [("add", 3, 10), ("kill", 1, 25), ("restart", 1, 45)]
    assert all(f["ready"] for f in rep["faults"] if f["kind"] != "kill")
    assert rep["missing_acts"] == {} and rep["malformed"] == 0
    assert sorted(rep["agents"]) == ["0", "1", "2", "3"]
    assert rep["agent_exit_codes"] == {str(i): 0 for i in range(4)}


def test_partition(tiny_model, team):
    faults = [{"kind": "partition", "groups": [[0, 1], [2, 3]], "step": 5}, {"kind": "heal", "step": 40}]
    # processes across the partition's groups: it cuts links inside a process as well as between processes
    rep = launch(scenario(tiny_model, team, n=4, games=1, seed=1, max_steps=60, faults=faults,
                          processes=[[0, 2], [1, 3]]))
    links = {int(i): {int(s): v for s, v in a["links"].items()} for i, a in rep["agents"].items()}
    for a, b in ((0, 1), (1, 0), (2, 3), (3, 2)):
        assert links[a][b][1] == 0  # same group: nothing lost
    for a, b in ((0, 2), (0, 3), (2, 0), (3, 1)):
        offered, dropped = links[a][b]
        assert 0 < dropped <= 35 and dropped < offered  # lost only while partitioned (steps 5..39)
    assert [f["kind"] for f in rep["faults"]] == ["partition", "heal"]


def _injector(team: str, endpoint: str, seen: dict, stop: threading.Event) -> None:
    """Watch the team through the launcher's --listen endpoint, and inject garbage on its keys."""
    k = wire.Keys(team)
    with open_session(ZenohOptions(connect=[endpoint], multicast=False)) as z:
        sub = z.declare_subscriber(k.all, lambda s: seen.__setitem__(str(s.key_expr).split("/")[2],
                                                                      seen.get(str(s.key_expr).split("/")[2], 0) + 1))
        alive = set()
        live = z.liveliness().declare_subscriber(k.alive("*"), lambda s: alive.add(str(s.key_expr)), history=True)
        while len(alive) < 3 and not stop.is_set():
            time.sleep(0.05)
        while seen.get("obs", 0) < 20 and not stop.is_set():
            time.sleep(0.02)
        garbage = [
            (k.msg(0), b"\xc1\xc1"),  # not msgpack
            (k.msg(0), msgpack.packb([5, b"abc"])),  # wrong width
            (k.msg(2), b"\x92" + b"\0" * 100),  # oversized
            (k.msg(99), msgpack.packb([5, b"ab"])),  # unknown id
            (k.msg("abc"), msgpack.packb([5, b"ab"])),  # unknown id
            (k.msg(1), msgpack.packb([0, b"ab"])),  # a step from the past
            (k.obs(1), b"\x00garbage"),
            (k.obs(0), msgpack.packb([10**6, 0, True, b"\x01", 0, b"\0" * 8, b"\0" * 9])),  # 9 bytes of intr
            (k.act(0), b"\xff" * 10),
            (k.act(50), wire.pack_act(3, 1, 0)),
            (k.ctl, b"\x81\xa4type\xa4boom"),
        ]
        for _ in range(3):
            for key, payload in garbage:
                z.put(key, payload)
            time.sleep(0.05)
        stop.wait(30)
        live.undeclare()
        sub.undeclare()


@pytest.mark.parametrize("processes", [None, [[0, 1, 2]]], ids=["3x1", "1x3"])
def test_malformed_inputs_are_counted_and_monitor_sees_traffic(tiny_model, team, processes):
    seen: dict = {}
    stop = threading.Event()
    threads = []

    def inject(eps):  # the router listens on the monitor endpoint (eps[1]), on the port it got itself
        threads.append(threading.Thread(target=_injector, args=(team, eps[1], seen, stop), daemon=True))
        threads[0].start()

    grouping = {"processes": processes} if processes else {}
    try:
        rep = launch(scenario(tiny_model, team, n=3, games=2, seed=4, **grouping), monitor=["tcp/127.0.0.1:0"],
                     on_listen=inject)
    finally:
        stop.set()
        for th in threads:
            th.join(10)
    d = rep["drops"]
    for reason in ("malformed", "width", "oversized", "unknown_id", "stale"):
        assert d.get(reason, 0) >= 1, (reason, d)
    assert rep["malformed"] >= 3
    assert rep["agent_exit_codes"] == {"0": 0, "1": 0, "2": 0}  # nothing crashed
    assert rep["results"][0]["games"] == 2
    assert seen.get("obs", 0) > 20 and seen.get("msg", 0) > 20 and seen.get("act", 0) > 20


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_launch_leaves_no_process(tiny_model, team, tmp_path, sig):
    sc = tmp_path / "long.toml"
    sc.write_text(f'model = "{tiny_model}"\nteam = "{team}"\nn = 3\ngames = 50\nprocesses = [[0, 1], [2]]\n')
    p = subprocess.Popen([sys.executable, "-m", "agentnet.cli", "launch", str(sc), "--logs", str(tmp_path / "logs"),
                          "--log-level", "info"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        # Until the simulator starts its second game (its log, on the launcher's output): the launch is under way,
        # games being played. No clock of its own: a launch that never gets there meets the test's timeout, however
        # busy the machine.
        seen: list[str] = []
        while not any("game 1 (index 1) starts" in ln for ln in seen) and (line := p.stdout.readline().decode()):
            seen.append(line)
        assert len(agents_of(p.pid)) == 2 + 2, "".join(seen)  # the two agent processes, the router, the fork server
        p.send_signal(sig)
        out = "".join(seen) + p.communicate(timeout=30)[0].decode()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, out
    assert "every agent process was stopped" in out
    assert agents_of(p.pid) == []


def test_an_interrupt_raised_inside_a_log_record_is_not_swallowed():
    """The launcher's signal handler raises Interrupted wherever the main thread is. Inside a log record, logging
    catches every Exception (and prints '--- Logging error ---'); a launch interrupted there played on."""
    import io
    import logging

    from agentnet.launcher import Interrupted

    class Stream(io.StringIO):
        def write(self, s):
            raise Interrupted("SIGINT")

    lg = logging.getLogger("test.interrupt")
    lg.propagate = False
    lg.addHandler(logging.StreamHandler(Stream()))
    with pytest.raises(Interrupted):
        lg.warning("a record being written when the signal comes")


def test_agent_stops_cleanly_on_sigterm(tiny_model, team):
    # faulthandler: an agent that does not stop is made to print every thread's stack (SIGABRT), so a failure
    # says where it hung (in one full-suite run it did not stop within 20 s; alone, 95 of 95 stopped within 0.6 s)
    p = subprocess.Popen([sys.executable, "-m", "agentnet.cli", "run", "--id", "0", "--model", str(tiny_model),
                          "--team", team, "--parent-pid", str(os.getpid()), "--no-multicast"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         env={**os.environ, "PYTHONFAULTHANDLER": "1"})
    deadline = time.monotonic() + 30
    lines = []
    while time.monotonic() < deadline:
        line = p.stdout.readline()
        lines.append(line)
        if "up in" in line:
            break
    p.send_signal(signal.SIGTERM)
    try:
        out = "".join(lines) + p.communicate(timeout=20)[0]
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGABRT)
        pytest.fail("no exit 20 s after SIGTERM; its threads:\n" + "".join(lines) + p.communicate(timeout=20)[0])
    assert p.returncode == 0, out
    assert "exits: 0 ticks acted" in out


def test_ports_are_read_from_the_listening_process_itself():
    """bound_endpoints reads the ports a process holds: a port 0 listener's real port, and never a port that
    another process holds (a probe that connects would take that one for the router's)."""
    import socket

    from agentnet.zconf import bound_endpoints

    other = socket.socket()  # this process listens here, the router does not
    other.bind(("127.0.0.1", 0))
    other.listen()
    taken = other.getsockname()[1]
    p = subprocess.Popen([sys.executable, "-m", "agentnet.cli", "router", "--listen", "tcp/127.0.0.1:0", "--listen",
                          "tcp/0.0.0.0:0", "--parent-pid", str(os.getpid())],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        eps = bound_endpoints(["tcp/127.0.0.1:0", "tcp/0.0.0.0:0"], p.pid, 60, alive=lambda: p.poll() is None)
        assert eps is not None and eps[0].startswith("tcp/127.0.0.1:") and eps[1].startswith("tcp/0.0.0.0:")
        ports = [int(e.rsplit(":", 1)[1]) for e in eps]
        assert 0 not in ports and taken not in ports and ports[0] != ports[1]
        with open_session(ZenohOptions(connect=[eps[0]], mode="client", multicast=False)) as z:
            assert z.info.routers_zid()  # it is the router's port
        assert bound_endpoints([f"tcp/127.0.0.1:{taken}"], p.pid, 0.5) is None  # accepts connections, not its own
        assert bound_endpoints([f"tcp/127.0.0.1:{taken}"], os.getpid(), 0.5) == [f"tcp/127.0.0.1:{taken}"]
    finally:
        other.close()
        p.terminate()
        p.wait(30)


def test_a_router_that_cannot_start_fails_the_launch_at_once(tiny_model, team, tmp_path, monkeypatch):
    """A router that exits (here: a monitor port it must listen on is taken) is reported with its log, at once:
    with a start-up limit of an hour, a launcher that waited for it would run into the test's own timeout."""
    import socket

    import agentnet.launcher as launcher

    monkeypatch.setattr(launcher, "ROUTER_START_S", 3600.0)
    held = socket.socket()  # bound, not listening: connections are refused and the router cannot bind it
    held.bind(("127.0.0.1", 0))
    ep = f"tcp/127.0.0.1:{held.getsockname()[1]}"
    try:
        with pytest.raises(RuntimeError, match="exited with code") as e:
            launch(scenario(tiny_model, team, n=2, games=1, seed=1), logs=tmp_path / "logs", monitor=[ep])
    finally:
        held.close()
    assert "router.log" in str(e.value) and "(empty log)" not in str(e.value)
