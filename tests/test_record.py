"""Recording a run as a rosbag2 (MCAP) and reading it back with rosbags alone, as a user's tools would."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import agents_of
from rosbags.rosbag2 import Reader
from ruamel.yaml import YAML
from typer.testing import CliRunner

from agentnet import wire
from agentnet.cli import app
from agentnet.launcher import launch
from agentnet.record import WORLD, WorldCdr, cdr_array, cdr_string, typestore
from agentnet.replay import read_bag
from agentnet.scenario import parse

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


@pytest.mark.usefixtures("no_leaks")
def test_recorded_launch_holds_the_games_and_every_link_decision(tiny_model, team, tmp_path):
    faults = [{"kind": "kill", "agent": 1, "game": 1, "step": 10}, {"kind": "restart", "agent": 1, "game": 1,
                                                                      "step": 30}]
    sc = parse({"model": str(tiny_model), "team": team, "n": 4, "games": 2, "seed": 4, "faults": faults,
                "link": {"drop": 0.3, "latency_ms": 2.0, "jitter_ms": 2.0, "duplicate": 0.1}}, "rec.toml")
    bag = tmp_path / "bag"
    rep = launch(sc, record=True, bags=bag)
    assert rep["bag"]["error"] is None and rep["bag"]["files"] >= 2

    seen = _deserialize_all(bag)
    assert all(t.startswith(STANDARD) for t in seen), seen
    b = read_bag(bag)
    assert b["team"] == team and b["scenario"]["scenario"]["faults"] == sc.to_dict()["faults"]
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
    # ... and what the killed process decided after its last report is in the bag too (no report has it).
    killed = rep["earlier_agents"][0]
    after = [x for x in b["agents"][1]["records"] if x["process"] == killed["process"] and x["seq"] > killed["rec_seq"]]
    assert len(after) >= 5
    d0 = np.concatenate([x["decisions"] for x in b["agents"][0]["records"]])
    delays = d0[d0[:, 2] > 0, 3]
    assert ((delays >= 0) & (delays <= 4000)).all() and delays.max() > 1000  # 2 +- 2 ms, in µs
    assert (d0[d0[:, 2] == 0, 3:] == -1).all() and (d0[d0[:, 2] == 2, 4] >= 0).all()  # none; a second copy's
    kinds = {e["event"] for e in b["events"]}
    assert kinds >= {"game_start", "fault", "leave", "join", "game_end", "run_end"}
    assert ("capture" in kinds) == any(g["policy"] for g in per_game)  # counted above, game for game
    assert ("breach" in kinds) == any(g["breaches"] for g in per_game)
    stats = b["link_stats"]
    assert sum(int(s["dropped"]) for s in stats) == sum(
        int((x["decisions"][:, 2] == 0).sum()) for a in b["agents"].values() for x in a["records"])

    res = CliRunner().invoke(app, ["replay", str(bag), "--out", str(tmp_path / "replay.png"), "--game", "1"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "replay.png").stat().st_size > 10_000
    g1 = per_game[1]
    assert f"{1:>5} {g1['index']:>6} {g1['policy']:>9} {g1['breaches']:>9} {g1['steps']:>6}" in res.output


def test_sigkill_leaves_a_bag_that_opens_with_every_step_to_the_last_flush(tiny_model, team, tmp_path):
    sc = tmp_path / "long.toml"
    sc.write_text(f'model = "{tiny_model}"\nteam = "{team}"\nn = 3\ngames = 50\n')
    bag = tmp_path / "bag"
    p = subprocess.Popen([sys.executable, "-m", "agentnet.cli", "launch", str(sc), "--record", str(bag)],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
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
    import msgpack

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
