"""Recording a run as a rosbag2 (MCAP) and reading it back with rosbags alone, as a user's tools would."""

import contextlib
import functools
import hashlib
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
from conftest import agents_of
from matplotlib.image import imread
from rosbags.rosbag2 import Reader
from ruamel.yaml import YAML
from typer.testing import CliRunner

from agentnet import record, ros_messages, ros_types, rosbags_fast, splitbag, tap, wire
from agentnet.cli import app
from agentnet.launcher import launch
from agentnet.record import Recorder
from agentnet.replay import read_bag
from agentnet.ros_types import WORLD, typestore
from agentnet.rosbags_fast import WorldCdr, cdr_array, cdr_string
from agentnet.scenario import parse
from sim.link import Link

STANDARD = ("std_msgs/", "geometry_msgs/", "visualization_msgs/", "diagnostic_msgs/")


def _deserialize_all(bag: Path) -> dict[str, int]:
    """Every message of the bag through rosbags' own deserializer: messages per type."""
    ts, seen = typestore(), {}
    with Reader(bag) as r:
        for conn, _, raw in r.messages():
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            assert type(msg).__msgtype__ == conn.msgtype
            seen[conn.msgtype] = seen.get(conn.msgtype, 0) + 1
    return seen


def _listed(bag: Path) -> list[str]:
    """The files metadata.yaml lists (none before the first is closed)."""
    try:
        meta = YAML(typ="safe").load((bag / "metadata.yaml").read_text())
    except (OSError, ValueError):  # not written yet, or caught between write and rename (it is renamed whole)
        return []
    return meta["rosbag2_bagfile_information"]["relative_file_paths"]


def _whole_bag(bag: Path) -> None:
    """Every file of the bag is closed and listed: no hidden file being written, none unlisted."""
    assert sorted(_listed(bag)) == sorted(f for f in os.listdir(bag) if f.endswith(".mcap"))
    assert [f for f in os.listdir(bag) if f.startswith(".")] == []


# A fixed run -------------------------------------------------------------------------------------------------

N_FIXED = 3  # defenders (and intruders) of the fixed run


def _fixed_run(r) -> None:
    """A fixed two-game lockstep run, told to `r` (a Recorder) as the simulator tells it: the start, the world
    of each tick, each agent's action with its record (message, inbox codes, link decisions; a few with none),
    a capture, a breach, actions that did not come, a kill, two malformed agent records, the end-of-game
    reports and the run's end. Every number is exact: the defenders stay at angle 0, so that no libm's cos and
    sin can change the bytes."""
    n = N_FIXED
    r.meta({"config": {"n": n, "games": 2, "seed": 7, "mode": "lockstep", "link": {"drop": 0.3}},
            "scenario": {"name": "fixed", "faults": [{"kind": "kill", "agent": 2, "game": 1, "step": 3}]}},
           {"width": 2, "fov": 360, "arch": "deepsets", "note": "é"})
    tick, seq = 0, [0] * n
    for g in range(2):
        steps, index = 6 + 2 * g, 10 + g
        r.event({"event": "game_start", "game": g, "index": index}, tick + (g > 0))
        d_alive, i_alive = np.ones(n, bool), np.ones(n, bool)
        for s in range(steps):
            p = np.array([[1.5 + 0.125 * j - 0.0625 * s, -2.0 + 0.25 * j + 0.03125 * s] for j in range(n)])
            r.tick(tick, g, index, s, np.zeros(n), d_alive, p, i_alive)
            acts, missing = {}, []
            for a in range(n):
                if not d_alive[a]:
                    continue
                if (tick + a) % 5 == 4:
                    missing.append(a)
                    continue
                seq[a] += 1
                inbox = bytes((c if k != a else -1) % 256 for k, c in enumerate([(tick + a + k) % 7 - 1
                                                                                   for k in range(n)]))
                dec = [] if (tick + a) % 4 == 3 else [
                    (a + 1) % n, tick, (tick + a) % 3, -1 if (tick + a) % 3 == 0 else 1000 + 37 * tick,
                    2000 + a if (tick + a) % 3 == 2 else -1]
                action = (tick + a) % 3 - 1
                acts[a] = action
                r.act(a, wire.pack_act(tick, action, 0b111, None,
                                       wire.Rec(f"host:{100 + a}", seq[a], bytes([tick % 256, a]), inbox, dec)))
            if s == 2:
                r.act(1, b"\x93\x01\x02")  # malformed: counted by the writer, not written
            captured, out = ([0], [1]) if (g, s) == (0, 3) else ([], [])
            breaches = 1 if (g, s) == (1, 5) else 0
            r.stepped(tick, acts, missing, captured, out, len(captured), breaches, g, s, d_alive.copy())
            if captured:
                d_alive[captured] = False
                i_alive[out] = False
            if breaches:
                i_alive[2] = False
            if (g, s) == (1, 3):
                r.event({"event": "fault", "kind": "kill", "agent": 2}, tick + 1)
                r.event({"event": "leave", "agent": 2}, tick + 1)
                d_alive[2] = False
            tick += 1
        summary = {"policy": int(g == 0), "breaches": int(g == 1), "steps": steps}
        r.final(tick - 1, g, index, steps, np.zeros(n), d_alive, p, i_alive, summary)
        for a in range(n):
            if a == 2 and g == 1:
                continue
            seq[a] += 1
            r.act(a, wire.pack_act(tick - 1, None, 0b111, {"sent": tick, "rec_seq": seq[a], "link_dropped": a},
                                   wire.Rec(f"host:{100 + a}", seq[a], b"", b"", [a, tick - 1, 0, -1, -1])))
    r.event({"event": "run_end", "per_game": [{"game": g, "index": 10 + g, "policy": int(g == 0),
                                               "breaches": int(g == 1), "steps": 6 + 2 * g, "expert": 2 - g}
                                              for g in range(2)]}, tick - 1)


def _sha256(bag: Path) -> str:
    """One hash of every file of the bag folder, names included."""
    h = hashlib.sha256()
    for f in sorted(bag.rglob("*")):
        if f.is_file():
            h.update(str(f.relative_to(bag)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


# The fixed run's bag as the recorder wrote it before it was split into modules (record.py at f1054d5), fed
# the same calls. flush_s 0 closes a file at every step (17 files), 1e9 only at each game's end (3 files):
# either way the split does not depend on the clock. A change to the mapping, the CDR or the file layout
# changes these; if it is meant, say so in the commit and write the new hashes here.
GOLDEN = {0.0: "9dbd0d116f3cadd4e900b12a7a922ff4dca34672521c6c949a548b0d2aca3361",
          1e9: "62cf20a23502cfe5eb35d289095610b5a71b35f1f46660ea42846647c8b13c90"}


ONE_WORKER = pytest.mark.xdist_group("record-fixed-bags")  # the tests of fixed_bags: it is then built once


@pytest.fixture(scope="module")
def fixed_bags(tmp_path_factory) -> dict[float, tuple[Path, dict]]:
    """The fixed run recorded through the real pipe and writer process, a file per step and a file per game:
    flush_s -> (the bag, what Recorder.close said). Several tests compare with these."""
    out = {}
    for flush_s in (0.0, 1e9):
        bag = tmp_path_factory.mktemp(f"fixed-{flush_s:g}") / "bag"
        r = Recorder(bag, "fixed", flush_s=flush_s)
        _fixed_run(r)
        out[flush_s] = bag, r.close()
    return out


@ONE_WORKER
@pytest.mark.parametrize("flush_s", [0.0, 1e9], ids=["a-file-per-step", "a-file-per-game"])
def test_a_fixed_run_gives_the_same_bag_bytes(fixed_bags, flush_s):
    bag, res = fixed_bags[flush_s]
    assert res["error"] is None and res["malformed_records"] == 2 and res["messages"] == 161
    assert res["files"] == (17 if flush_s == 0 else 3)
    _whole_bag(bag)
    assert _sha256(bag) == GOLDEN[flush_s]


@ONE_WORKER
def test_the_mapping_is_the_writers_without_the_pipe(fixed_bags):
    """ros_messages.RunMessages alone, fed the frames the Recorder sends, emits exactly the messages the
    bag holds, in the same order: what a live ROS 2 publisher would send."""
    frames = []

    class Frames(Recorder):
        def __init__(self):  # no writer process: keep the frames
            self.frames, self.error = [], None

        def _put(self, *frame):
            frames.append(msgpack.unpackb(msgpack.packb(frame), raw=False, strict_map_key=False))

        def _send(self):
            pass

    _fixed_run(Frames())
    emitted = []
    run = ros_messages.RunMessages("fixed", lambda *m: emitted.append((m[0], m[2], bytes(m[3]))))
    for kind, *args in frames:
        if kind in ("tick", "final"):
            args[5:9] = record._unarrays(*args[5:9])
        elif kind == "stepped":
            args[9] = np.frombuffer(args[9], bool)
        getattr(run, kind)(*args)
    run.close()
    with Reader(fixed_bags[1e9][0]) as rd:
        written = sorted(((c.topic, t, bytes(raw)) for c, t, raw in rd.messages()), key=lambda m: m[1])
    assert run.malformed == 2 and len(emitted) == 161
    assert sorted(emitted, key=lambda m: m[1]) == written  # a stable sort: the order within a stamp is kept


def test_the_mapping_imports_nothing_of_the_bag():
    """A live ROS 2 publisher imports the mapping without the pipe, the writer or the bag's files."""
    code = ("import sys, agentnet.ros_messages; "
            "print(sorted(m for m in sys.modules if m in ('agentnet.record', 'agentnet.splitbag')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_the_old_import_names_still_work():
    """Callers import from agentnet.record; the split modules define the names."""
    assert record.WorldCdr is rosbags_fast.WorldCdr and record.cdr_array is rosbags_fast.cdr_array
    assert record.typestore is ros_types.typestore and record.WORLD == ros_types.WORLD
    assert record.SplitBag is splitbag.SplitBag and record.FLUSH_S == splitbag.FLUSH_S
    assert record.COUNTED == ros_messages.COUNTED and record.DT_NS == ros_messages.DT_NS
    assert set(record.__all__) <= set(dir(record))


# A recorded launch -------------------------------------------------------------------------------------------


def _fates(b: dict, spec) -> dict:
    """What sim.link draws for every message the bag's agents decided on: (receiver, sender, tick) -> (copies,
    delay_us, delay2_us), computed again from the bag's seed and games, not from the agents' records."""
    cfg = b["scenario"]["config"]
    seed = cfg["seed"] if cfg.get("link_seed") is None else cfg["link_seed"]
    at, t = {}, 0  # tick -> (game index, step within the game)
    for g in b["games"]:
        for s in range(g["steps"]):
            at[t + s] = (g["index"], s)
        t += g["steps"]
    links: dict = {}
    out = {}
    for i, a in b["agents"].items():
        for x in a["records"]:
            for sender, tick, *_ in x["decisions"].tolist():
                link = links.setdefault((sender, i), Link(spec, seed, sender, i))
                c = link.copies(*at[tick])
                us = [round(d * 1e6) for d in c[:2]] + [-1, -1]
                out[i, sender, tick] = (len(c), us[0], us[1])
    return out


@pytest.mark.usefixtures("no_leaks")
def test_recorded_launch_holds_the_games_and_every_link_decision(tiny_model, team, tmp_path):
    faults = [{"kind": "kill", "agent": 1, "game": 1, "step": 10}, {"kind": "restart", "agent": 1, "game": 1,
                                                                      "step": 30}]
    # max_age 1: a message delayed 2 +- 2 ms is read one 20 ms tick later (code 1), so the team plays with
    # its messages. 60 steps a game keep the run short, with the faults inside; two processes start faster
    # than three, and agent 1 still has one of its own to be killed and restarted.
    sc = parse({"model": str(tiny_model), "team": team, "n": 3, "games": 2, "seed": 4, "faults": faults,
                "max_age": 1, "max_steps": 60, "processes": [[0, 2], [1]],
                "link": {"drop": 0.3, "latency_ms": 2.0, "jitter_ms": 2.0, "duplicate": 0.1}}, "rec.toml")
    bag = tmp_path / "bag"
    rep = launch(sc, record=True, bags=bag)
    assert rep["bag"]["error"] is None and rep["bag"]["files"] >= 2

    seen = _deserialize_all(bag)
    assert all(t.startswith(STANDARD) for t in seen), seen
    b = read_bag(bag)
    assert b["team"] == team.replace("-", "_")  # its topics' namespace: the team as a ROS 2 name
    assert b["scenario"]["config"]["team"] == team and b["scenario"]["scenario"]["faults"] == sc.to_dict()["faults"]
    assert b["manifest"]["width"] == 2

    # The games, rebuilt from the bag alone, are the report's, step for step.
    per_game = rep["results"][0]["per_game"]
    assert [(g["index"], g["captures"], g["breaches"], g["steps"], g["expert"]) for g in b["games"]] == \
        [(g["index"], g["policy"], g["breaches"], g["steps"], g["expert"]) for g in per_game]
    assert b["ticks"] == list(range(sum(g["steps"] for g in per_game)))
    for k, g in enumerate(b["games"]):
        T = g["steps"] + 1
        ref = {key: rep["traj"][key][:T, k] for key in ("phi", "d_alive", "p", "i_alive")}
        np.testing.assert_allclose(np.cos(g["traj"]["phi"]), np.cos(ref["phi"]), atol=1e-12)
        np.testing.assert_allclose(np.sin(g["traj"]["phi"]), np.sin(ref["phi"]), atol=1e-12)
        np.testing.assert_array_equal(g["traj"]["p"], ref["p"])
        np.testing.assert_array_equal(g["traj"]["d_alive"], ref["d_alive"])
        np.testing.assert_array_equal(g["traj"]["i_alive"], ref["i_alive"])

    # Every agent process's records, up to its last report, add up to that report's link counters; together
    # they are the run's. Agent 1's first process (killed in game 1) reported at the end of game 0.
    assert [e["agent"] for e in rep["earlier_agents"]] == [1]
    reports = [(int(i), r) for i, r in rep["agents"].items()] + [(r["agent"], r) for r in rep["earlier_agents"]]
    total = np.zeros(4, int)
    for i, r in reports:
        recs = [x for x in b["agents"][i]["records"] if x["process"] == r["process"] and x["seq"] <= r["rec_seq"]]
        assert [x["seq"] for x in recs] == list(range(1, r["rec_seq"] + 1))  # none missing, none twice
        d = np.concatenate([x["decisions"] for x in recs])
        inbox = np.concatenate([x["inbox"] for x in recs])
        got = [len(d), (d[:, 2] == 0).sum(), (d[:, 2] > 1).sum(), np.isin(inbox, (0, 1)).sum()]
        assert got == [r["link_offered"], r["link_dropped"], r["link_duplicated"], r["delivered"]], (i, r["process"])
        total += got
        assert all(len(x["message"]) == 2 for x in recs if len(x["inbox"]))  # the 2 bytes psi said, each step
    ln = rep["link"]
    assert total.tolist() == [ln["offered"], ln["dropped"], ln["duplicated"], rep["msgs_delivered"]]
    assert ln["dropped"] > 0 and ln["duplicated"] > 0
    # The team read its teammates' messages: a tick late (code 1), as max_age allows.
    codes = np.concatenate([x["inbox"] for a in b["agents"].values() for x in a["records"]])
    assert rep["msgs_delivered"] > 0 and (codes == 1).sum() > 0
    # ... and what the killed process decided after its last report is in the bag too (no report has it).
    killed = rep["earlier_agents"][0]
    after = [x for x in b["agents"][1]["records"] if x["process"] == killed["process"] and x["seq"] > killed["rec_seq"]]
    assert len(after) >= 5

    # Each decision is the one sim.link draws for that (seed, game, step, sender, receiver): copies and delays.
    fates = _fates(b, sc.link)
    rows = {(i, int(s), int(t)): (int(c), int(d1), int(d2)) for i, a in b["agents"].items() for x in a["records"]
            for s, t, c, d1, d2 in x["decisions"]}
    assert len(rows) == sum(len(x["decisions"]) for a in b["agents"].values() for x in a["records"])  # no repeats
    assert rows == fates
    d0 = np.array([v for (i, _, _), v in rows.items() if i == 0])
    assert d0[d0[:, 0] > 0, 1].max() > 1000 and (d0[d0[:, 0] == 2, 2] >= 0).all()  # 2 +- 2 ms; a second copy's

    # /link_stats, summed over the run, is what sim.link drew and what the agents counted: their reports,
    # plus what the killed process decided after its last one.
    stats = {k: sum(int(s[k]) for s in b["link_stats"]) for k in ("offered", "dropped", "duplicated", "delivered")}
    drawn = list(fates.values())
    assert [stats["offered"], stats["dropped"], stats["duplicated"]] == \
        [len(drawn), sum(c == 0 for c, _, _ in drawn), sum(c == 2 for c, _, _ in drawn)]
    d_after = np.concatenate([x["decisions"] for x in after])
    inbox_after = np.concatenate([x["inbox"] for x in after])
    assert [stats["offered"], stats["dropped"], stats["duplicated"], stats["delivered"]] == [
        ln["offered"] + len(d_after), ln["dropped"] + (d_after[:, 2] == 0).sum(),
        ln["duplicated"] + (d_after[:, 2] == 2).sum(), rep["msgs_delivered"] + np.isin(inbox_after, (0, 1)).sum()]

    kinds = {e["event"] for e in b["events"]}
    assert kinds >= {"game_start", "fault", "leave", "join", "game_end", "run_end"}
    assert ("capture" in kinds) == any(g["policy"] for g in per_game)  # counted above, game for game
    assert ("breach" in kinds) == any(g["breaches"] for g in per_game)


@pytest.mark.usefixtures("no_leaks")
def test_a_recorded_sweep_makes_a_bag_per_point_and_replays(tiny_model, team, tmp_path):
    sc = parse({"model": str(tiny_model), "team": team, "n": 2, "games": 2, "seed": 3, "max_steps": 40,
                "agents_per_process": 2, "sweep": {"drop": [0.0, 0.6]}}, "sweep.toml")
    bags = tmp_path / "bags"
    rep = launch(sc, record=True, bags=bags)
    assert sorted(os.listdir(bags)) == ["drop-0.0", "drop-0.6"]
    for run, name, drop in zip(rep["runs"], ["drop-0.0", "drop-0.6"], [0.0, 0.6], strict=True):
        assert run["sweep_point"] == {"drop": drop} and run["bag"]["error"] is None
        b = read_bag(bags / name)
        assert b["scenario"]["config"]["link"]["drop"] == drop
        per_game = run["results"][0]["per_game"]
        assert [(g["index"], g["captures"], g["breaches"], g["steps"]) for g in b["games"]] == \
            [(g["index"], g["policy"], g["breaches"], g["steps"]) for g in per_game]
        d = np.concatenate([x["decisions"] for a in b["agents"].values() for x in a["records"]])
        assert [len(d), (d[:, 2] == 0).sum()] == [run["link"]["offered"], run["link"]["dropped"]]
        assert (run["link"]["dropped"] > 0) == (drop > 0)

    png = tmp_path / "replay.png"
    res = CliRunner().invoke(app, ["replay", str(bags), "--out", str(png), "--game", "1"])
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    heads = [k for k, ln in enumerate(lines) if ln.startswith(("drop-0.0:", "drop-0.6:"))]
    assert [lines[k].split(":")[0] for k in heads] == ["drop-0.0", "drop-0.6"]  # both bags, in name order
    for k, run in zip(heads, rep["runs"], strict=True):
        steps = sum(g["steps"] for g in run["results"][0]["per_game"])
        assert f"team {team.replace('-', '_')}, {steps} steps" in lines[k]
        for j, g in enumerate(run["results"][0]["per_game"]):
            assert lines[k + 2 + j].startswith(f"{j:>5} {g['index']:>6} {g['policy']:>9} {g['breaches']:>9} "
                                               f"{g['steps']:>6}")
    h, w = imread(png).shape[:2]
    assert w > 1.5 * h  # game 1 of both bags, side by side


# When a recording goes wrong ---------------------------------------------------------------------------------


def _limit_file_size(limit: int):
    """A preexec_fn: files larger than `limit` bytes fail with EFBIG, as on a full disk (no root needed)."""
    def set_limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # an error from write(), not a killed process
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return set_limit


@ONE_WORKER
def test_a_full_disk_stops_the_recording_and_keeps_every_closed_file(fixed_bags, tmp_path, monkeypatch):
    whole, full = fixed_bags[1e9][0], tmp_path / "bag"
    first, second = (whole / "bag_0.mcap").stat().st_size, (whole / "bag_1.mcap").stat().st_size
    limit = (first + second) // 2  # game 0's file fits, game 1's does not
    assert (whole / "metadata.yaml").stat().st_size < first < limit < second
    monkeypatch.setattr(tap.subprocess, "Popen",
                        functools.partial(subprocess.Popen, preexec_fn=_limit_file_size(limit)))
    r = Recorder(full, "fixed", flush_s=1e9)
    _fixed_run(r)  # the writer fails at game 1's end; the simulator's end goes on sending
    res = r.close()
    assert res["error"] == "OSError: [Errno 27] File too large"
    # The bag opens and holds game 0 whole: the same file, byte for byte, as the run that had room.
    assert _listed(full) == ["bag_0.mcap"]
    assert (full / "bag_0.mcap").read_bytes() == (whole / "bag_0.mcap").read_bytes()
    b = read_bag(full)
    assert [(g["game"], g["steps"], g["complete"]) for g in b["games"]] == [(0, 6, True)]


@ONE_WORKER
def test_a_malformed_frame_stops_the_recording_with_a_readable_bag(fixed_bags, tmp_path):
    """The fixed run's two malformed agent records are counted and skipped (the golden bag holds the rest);
    a frame the writer cannot read at all stops the recording, and the bag keeps what came before it."""
    class BadFrame(Recorder):
        def final(self, *args):
            super().final(*args)
            self._put("tick", 99, "not a tick")

    whole, bad = fixed_bags[1e9][0], tmp_path / "bag"
    r = BadFrame(bad, "fixed", flush_s=1e9)
    _fixed_run(r)
    res = r.close()
    assert res["error"].startswith("TypeError: ") and res["malformed_records"] == 1
    assert _listed(bad) == ["bag_0.mcap"]
    assert (bad / "bag_0.mcap").read_bytes() == (whole / "bag_0.mcap").read_bytes()
    _whole_bag(bad)


def test_an_unwritable_target_is_named_in_the_error(tmp_path):
    (tmp_path / "file").write_text("not a folder")
    r = Recorder(tmp_path / "file" / "bag", "fixed")
    _fixed_run(r)  # the writer could not start: the simulator's end sends on, unaware
    res = r.close()
    assert res["error"] == f"NotADirectoryError: [Errno 20] Not a directory: '{tmp_path / 'file' / 'bag'}'"
    assert (tmp_path / "file").read_text() == "not a folder"


@pytest.mark.usefixtures("no_leaks")
def test_a_launch_whose_recording_fails_plays_its_games(tiny_model, team, tmp_path):
    (tmp_path / "file").write_text("")
    sc = parse({"model": str(tiny_model), "team": team, "n": 2, "games": 2, "seed": 5, "max_steps": 30,
                "agents_per_process": 2},
               "unwritable.toml")
    rep = launch(sc, record=True, bags=tmp_path / "file" / "bag")
    assert rep["bag"]["error"].startswith("NotADirectoryError: ")
    assert [g["steps"] for g in rep["results"][0]["per_game"]] == [30, 30]
    assert rep["traj"]["phi"].shape[1] == 2  # the trajectories too


def _proc_cmdline(pid: int) -> list[bytes]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return []


def _running(pid: int) -> bool:
    """Alive and not a zombie (an orphan is reaped by init, which may take its time)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def _long_recorded_launch(tiny_model, team, tmp_path, bag, extra: str) -> subprocess.Popen:
    """`agentnet launch --record` of 50 games in a session of its own, so a test can kill it in the middle."""
    sc = tmp_path / "long.toml"
    sc.write_text(f'model = "{tiny_model}"\nteam = "{team}"\ngames = 50\n{extra}')
    return subprocess.Popen([sys.executable, "-m", "agentnet.cli", "launch", str(sc), "--record", str(bag)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def test_the_simulator_killed_alone_leaves_the_writer_to_close_the_bag(tiny_model, team, tmp_path):
    bag = tmp_path / "bag"
    p = _long_recorded_launch(tiny_model, team, tmp_path, bag, "n = 2\nagents_per_process = 2\n")
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            closed = len(_listed(bag))
            if closed >= 1 and (bag / f".bag_{closed}").is_dir():  # a file closed, and the next being written
                break
            time.sleep(0.02)
        else:
            pytest.fail("the bag did not get a closed file and an open one within 60 s")
        writer = [int(d.name) for d in Path("/proc").iterdir() if d.name.isdigit()
                  and b"agentnet.record" in _proc_cmdline(int(d.name)) and str(bag).encode() in _proc_cmdline(
                      int(d.name))]
        assert len(writer) == 1
        os.kill(p.pid, signal.SIGKILL)  # the launcher, which runs the simulator: not its group
        p.wait()
        deadline = time.monotonic() + 30
        while _running(writer[0]) and time.monotonic() < deadline:  # its input ends: it closes the bag
            time.sleep(0.05)
        assert not _running(writer[0])
        deadline = time.monotonic() + 10
        while agents_of(p.pid) and time.monotonic() < deadline:  # they see their parent gone and exit
            time.sleep(0.1)
        assert agents_of(p.pid) == []
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    # The file being written at the kill was closed and listed, and nothing is left half-written.
    _whole_bag(bag)
    assert len(_listed(bag)) >= closed + 1
    _deserialize_all(bag)
    b = read_bag(bag)
    assert b["ticks"] == list(range(len(b["ticks"])))  # every step from 0, none skipped


# The bag's layout and its bytes --------------------------------------------------------------------------


def test_sigkill_leaves_a_bag_that_opens_with_every_step_to_the_last_flush(tiny_model, team, tmp_path):
    bag = tmp_path / "bag"
    p = _long_recorded_launch(tiny_model, team, tmp_path, bag, "n = 3\n")
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            meta = bag / "metadata.yaml"
            if meta.is_file() and meta.read_text().count(".mcap") >= 2 * 3:  # 3 files (each named twice)
                break
            time.sleep(0.1)
        else:
            pytest.fail("the bag did not get 3 closed files within 60 s")
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    deadline = time.monotonic() + 10
    while agents_of(p.pid) and time.monotonic() < deadline:  # they see their parent gone and exit
        time.sleep(0.1)
    assert agents_of(p.pid) == []
    _deserialize_all(bag)
    b = read_bag(bag)
    assert len(b["ticks"]) >= 10 and b["ticks"] == list(range(len(b["ticks"])))  # every step, none skipped
    # the file being written when the kill came is not part of the bag
    listed = YAML(typ="safe").load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert sorted(listed["relative_file_paths"]) == sorted(f for f in os.listdir(bag) if f.endswith(".mcap"))


def test_hand_written_cdr_is_what_rosbags_writes():
    ts = typestore()
    T = ts.types
    L, D = T["std_msgs/msg/MultiArrayLayout"], T["std_msgs/msg/MultiArrayDimension"]
    for kind, data in (("Int32", np.array([3, -1, 70000, 2, 5], "<i4")), ("Int8", np.array([0, -1, 5], "i1")),
                       ("UInt8", np.array([7, 255], "u1"))):
        dims = [("decision (record 12 of host:7)", len(data)), ("x", 1)]
        want = ts.serialize_cdr(T[f"std_msgs/msg/{kind}MultiArray"](
            layout=L(dim=[D(label=dims[0][0], size=len(data), stride=len(data)), D(label="x", size=1, stride=1)],
                     data_offset=0), data=data), f"std_msgs/msg/{kind}MultiArray")
        got = cdr_array(dims, data if kind == "Int32" else data.tobytes())
        assert got == bytes(want), kind
    assert cdr_string('{"a":"é"}') == bytes(ts.serialize_cdr(T["std_msgs/msg/String"](data='{"a":"é"}'),
                                                             "std_msgs/msg/String"))
    w = WorldCdr(3, 2)
    phi, p = np.array([0.1, 2.0, -1.0]), np.array([[1.5, -0.25], [0.0, 3.0]])
    raw = w.fill(1_230_000_007, "tick 123 game 0 index 4 step 5", np.cos(phi), np.sin(phi),
                 np.array([True, False, True]), p, np.array([False, True]))
    m = ts.deserialize_cdr(raw, WORLD)
    assert [(k.ns, k.id) for k in m.markers] == [("perimeter", 0), ("defenders", 0), ("defenders", 1),
                                                 ("defenders", 2), ("intruders", 0), ("intruders", 1), ("status", 0)]
    assert all((k.header.stamp.sec, k.header.stamp.nanosec) == (1, 230_000_007) for k in m.markers)
    assert [k.action for k in m.markers] == [0, 0, 2, 0, 2, 0, 0]  # ADD, DELETE for the consumed
    assert [k.pose.position.x for k in m.markers[1:4]] == np.cos(phi).tolist()
    assert [(k.pose.position.x, k.pose.position.y) for k in m.markers[4:6]] == [(1.5, -0.25), (0.0, 3.0)]
    assert m.markers[-1].text.rstrip() == "tick 123 game 0 index 4 step 5"


def test_records_off_the_wire_are_checked():
    rec = wire.Rec("host:12", 3, b"\x01\x02", bytes([255, 0, 2]), [1, 7, 0, -1, -1, 2, 7, 2, 150, 900])
    a = wire.unpack_act(wire.pack_act(7, 1, 0b111, None, rec))
    assert a.rec == rec and a.action == 1 and a.info is None
    assert wire.unpack_act(wire.pack_act(7, 1, 1)).rec is None
    for bad in (["host", 3, b"", b"\x09", []],  # an inbox code that does not exist
                ["host", 3, b"", b"", [1, 2, 3]],  # decisions not in fives
                ["host", -1, b"", b"", []], ["host", 3, b"", b"", ["x"] * 5], "rec"):
        with pytest.raises(wire.WireError) as e:
            wire.unpack_act(msgpack.packb([7, 1, b"\x01", None, bad]))
        assert e.value.reason == "malformed"


def test_record_refuses_to_overwrite(tiny_model, tmp_path):
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "keep.txt").write_text("mine")
    sc = tmp_path / "s.toml"
    sc.write_text(f'model = "{tiny_model}"\nn = 2\ngames = 1\n')
    res = CliRunner().invoke(app, ["launch", str(sc), "--record", str(tmp_path / "bag")])
    assert res.exit_code == 2 and "not empty" in res.output
    assert (tmp_path / "bag" / "keep.txt").read_text() == "mine"
    res = CliRunner().invoke(app, ["replay", str(tmp_path / "bag")])
    assert res.exit_code == 2 and "not a recorded run" in res.output
