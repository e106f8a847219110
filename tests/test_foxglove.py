"""The live Foxglove view (agentnet/foxglove_live.py): a websockets client, as the Foxglove app connects
(subprotocol foxglove.sdk.v1), sees every step of a real launch, and bad input never stops the view."""

from __future__ import annotations

import asyncio
import importlib.util
import json
import math
import socket
import subprocess
import sys
import threading
from pathlib import Path

import msgpack
import numpy as np
import pytest

from agentnet import wire

pytest.importorskip("foxglove")
pytest.importorskip("websockets")

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("foxglove_picture", REPO / "scripts" / "foxglove_picture.py")
fp = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fp)  # its client and SceneUpdate decoder: the picture is drawn from the same


def _scenario(tmp_path: Path, model: Path, team: str) -> Path:
    sc = tmp_path / "fox.toml"
    sc.write_text(f'name = "fox"\nmodel = "{model}"\nteam = "{team}"\nn = 3\ngames = 2\nseed = 1\nmax_steps = 60\n'
                  'processes = [[0, 1, 2]]\n[link]\ndrop = 0.3\n')
    return sc


def _entities(update: dict) -> tuple[dict[str, tuple[float, float]], set[str], str]:
    """A decoded SceneUpdate: {entity id: its sphere's (x, y)}, the ids deleted, the status text."""
    pos, status = {}, ""
    for e in update.get("entities", []):
        eid = fp.one(e, "id", default="")
        assert fp.one(e, "frame_id", default="") == "world"
        if eid == "status":
            status = fp.one(e, "texts", "text", default="")
        elif eid == "perimeter":
            size = e["cylinders"][0]["size"][0]
            assert (fp.one(size, "x"), fp.one(size, "y")) == (2.0, 2.0)  # radius 1
        else:
            s = e["spheres"][0]
            pos[eid] = (fp.one(s, "pose", "position", "x"), fp.one(s, "pose", "position", "y"))
    return pos, {fp.one(d, "id", default="") for d in update.get("deletions", [])}, status


@pytest.mark.usefixtures("no_leaks")
def test_a_subscriber_sees_every_step_of_a_launch(tiny_model, team, tmp_path):
    rep_path, traj_path = tmp_path / "rep.json", tmp_path / "traj.npz"
    p, got, lines = fp.connect_run([sys.executable, "-m", "agentnet.cli", "launch",
                                    str(_scenario(tmp_path, tiny_model, team)), "--foxglove", "0",
                                    "--json", str(rep_path), "--traj", str(traj_path)], wait_s=60)
    assert p.returncode == 0, "".join(lines[-30:])
    rep = json.loads(rep_path.read_text())
    traj = np.load(traj_path)
    per_game = rep["results"][0]["per_game"]
    fox = rep["foxglove"]
    url = next(fp.URL_LINE.search(x).group(1) for x in lines if fp.URL_LINE.search(x))
    assert fox["error"] is None and fox["url"] == url and fox["clients"] == 1
    assert fox["malformed_records"] == 0 and fox["failed_frames"] == 0
    assert {c["topic"] for c in got["channels"].values()} == {f"/{team}/{k}" for k in
                                                              ("scene", "messages", "links", "events")}

    # One SceneUpdate per step and one after each game's last step, in order, each with every defender and
    # intruder in play where the run's trajectory has it, and the others deleted.
    scenes = fp.scenes(got, f"/{team}/scene")
    assert len(scenes) == fox["scenes"] == sum(g["steps"] + 1 for g in per_game)
    k, tick = 0, 0
    for g, game in enumerate(per_game):
        for s in range(game["steps"] + 1):
            final = s == game["steps"]
            stamp, update = scenes[k]
            pos, gone, status = _entities(update)
            want = f"tick {tick} game {g} index {game['index']} step {s}" + (" final" if final else "")
            assert status.split("\n")[0] == want
            assert stamp == (tick * 10_000_000 - (1000 if final else 0))  # lockstep: the bag's stamps
            d_alive, i_alive = traj["d_alive"][s, g], traj["i_alive"][s, g]
            assert set(pos) == {f"defender_{i}" for i in np.flatnonzero(d_alive)} | \
                {f"intruder_{j}" for j in np.flatnonzero(i_alive)}
            assert gone == {f"defender_{i}" for i in np.flatnonzero(~d_alive)} | \
                {f"intruder_{j}" for j in np.flatnonzero(~i_alive)}
            for i in np.flatnonzero(d_alive):
                phi = traj["phi"][s, g, i]
                assert pos[f"defender_{i}"] == pytest.approx((math.cos(phi), math.sin(phi)), abs=1e-12)
            for j in np.flatnonzero(i_alive):
                assert pos[f"intruder_{j}"] == pytest.approx(tuple(traj["p"][s, g, j]), abs=1e-12)
            k += 1
            tick += not final
    assert any(_entities(u)[1] for _, u in scenes), "no capture or breach in the run: the test shows no deletion"

    # Each agent's message of every step it played (what psi said: w = 2 bytes), and its inbox codes.
    msgs = fp.json_messages(got, f"/{team}/messages")
    played = set()
    t0 = 0
    for g, game in enumerate(per_game):
        played |= {(int(i), t0 + s) for s in range(game["steps"]) for i in np.flatnonzero(traj["d_alive"][s, g])}
        t0 += game["steps"]
    assert {(m["agent"], m["tick"]) for _, m in msgs} == played and len(msgs) == len(played)
    assert all(len(m["message"]) == 2 and len(m["inbox"]) == 3 and m["inbox"][m["agent"]] == -1 for _, m in msgs)

    # The link figures of every tick (a tick's late records, in an end-of-game report, would come in a second
    # message), which add up to the report's link totals.
    links = [m for _, m in fp.json_messages(got, f"/{team}/links")]
    assert sorted({m["tick"] for m in links}) == list(range(tick))
    assert sum(m["offered"] for m in links) == rep["link"]["offered"]
    assert sum(m["dropped"] for m in links) == rep["link"]["dropped"]
    assert all(m["drop_rate"] == pytest.approx(m["dropped"] / m["offered"]) for m in links if m["offered"])
    events = [m["event"] for _, m in fp.json_messages(got, f"/{team}/events")]
    assert events.count("game_start") == 2 and events.count("game_end") == 2 and events[-1] == "run_end"


def _child(*args: str, prelude: str = "") -> subprocess.Popen:
    code = f"{prelude}\nfrom agentnet.foxglove_live import main\nmain({list(args)!r})"
    return subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)


def _frames(*frames) -> bytes:
    return b"".join(msgpack.packb(f) for f in frames)


@pytest.mark.usefixtures("no_leaks")
def test_bad_frames_and_records_are_dropped_and_counted(team):
    """The view alone, fed by hand: a malformed agent record and a malformed frame are counted; the steps
    around them are still shown to a client that subscribed before them."""
    p = _child("--team", team, "--port", "0", "--wait-client-s", "30")
    url = fp.URL_LINE.search(p.stderr.readline().decode()).group(1)
    box: list = []
    client = threading.Thread(target=lambda: box.append(asyncio.run(fp.collect(url, timeout=60))))
    client.start()
    try:
        assert json.loads(p.stdout.readline())["url"] == url  # ready once the client subscribed
        phi, alive, pos = np.zeros(2).tobytes(), np.ones(2, bool).tobytes(), np.zeros((2, 2)).tobytes()
        good = wire.pack_act(0, 1, 0b11, None, wire.Rec("h:1", 1, b"\x05\x06", bytes([255, 0]), [1, 0, 1, -1, -1]))
        out, _ = p.communicate(_frames(
            ["tick", 0, 0, 0, 7, 0, phi, alive, pos, alive],
            ["act", 0, good], ["act", 1, b"\x93\x01\x02"],  # a malformed record: counted
            ["tick", 1, 0, 0, 7], ["nonsense", 1],  # a frame short of its arrays: dropped; an unknown one: ignored
            ["tick", 1, 0, 0, 7, 1, phi, alive, pos, alive]), timeout=60)
        figures = json.loads(out.decode().strip().splitlines()[-1])
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        client.join(60)
    assert figures["malformed_records"] == 1 and figures["failed_frames"] == 1 and figures["scenes"] == 2
    got = box[0]
    assert [_entities(u)[2].split("\n")[0] for _, u in fp.scenes(got, f"/{team}/scene")] == \
        ["tick 0 game 0 index 7 step 0", "tick 1 game 0 index 7 step 1"]
    assert [m for _, m in fp.json_messages(got, f"/{team}/messages")] == \
        [{"agent": 0, "tick": 0, "message": [5, 6], "inbox": [-1, 0]}]
    assert [m["offered"] for _, m in fp.json_messages(got, f"/{team}/links")] == [1]


@pytest.mark.usefixtures("no_leaks")
def test_without_foxglove_sdk_or_its_port_the_run_goes_on(team):
    """No foxglove-sdk, or a port in use: the child says why (not ready), reads its input to the end and
    ends with its figures and the error: the simulator's tap stops, and the run plays on."""
    p = _child("--team", team, "--port", "0", prelude="import sys; sys.modules['foxglove'] = None")
    out, _ = p.communicate(_frames(["meta", {}, None]), timeout=60)
    first, last = (json.loads(x) for x in out.decode().strip().splitlines())
    assert first["ready"] is False and "pip install 'agentnet[foxglove]'" in first["error"]
    assert last["error"] == first["error"] and last["scenes"] == 0

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        p = _child("--team", team, "--port", str(port))
        out, _ = p.communicate(b"", timeout=60)
    first = json.loads(out.decode().splitlines()[0])
    assert first["ready"] is False and f"127.0.0.1:{port}" in first["error"]
