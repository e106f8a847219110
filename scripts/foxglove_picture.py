"""The picture of the live Foxglove view (docs/figures/foxglove-live.png), drawn from what the server serves.

It plays a short real run (`agentnet launch` of a tiny scenario with `--foxglove 0`), connects to its Foxglove
server as the app does (a websockets client, subprotocol foxglove.sdk.v1: the advertised channels, one subscribe
op, binary message frames), decodes the SceneUpdates with the protobuf descriptor the server advertises (a small
hand decoder: no protobuf package is needed) and draws, with matplotlib, the scene of a few steps and the link
figures of every step. The run waits for the client before its first game (AGENTNET_FOXGLOVE_WAIT_CLIENT_S).

    .venv/bin/python scripts/foxglove_picture.py --model models/fov180-w2 --out docs/figures/foxglove-live.png

tests/test_foxglove.py uses its client (`connect_run`, `collect`, `scenes`) to check a run's view.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import re
import struct
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

SUBPROTOCOL = "foxglove.sdk.v1"
URL_LINE = re.compile(r"foxglove view: (ws://\S+)")

# A minimal protobuf reader: the wire format, and the message types of a FileDescriptorSet --------------------

SCALAR = {1: "double", 2: "float", 3: "int64", 4: "uint64", 5: "int32", 8: "bool", 9: "string", 11: "message",
          12: "bytes", 13: "uint32", 14: "enum", 17: "sint32", 18: "sint64", 6: "fixed64", 7: "fixed32"}


def _varint(b: bytes, i: int) -> tuple[int, int]:
    v = shift = 0
    while True:
        x = b[i]
        i += 1
        v |= (x & 0x7F) << shift
        if x < 0x80:
            return v, i
        shift += 7


def fields(b: bytes) -> list[tuple[int, int, object]]:
    """A message's (field number, wire type, raw value) in order: varints as int, fixed as bytes, length-
    delimited as bytes."""
    out, i = [], 0
    while i < len(b):
        key, i = _varint(b, i)
        num, wt = key >> 3, key & 7
        if wt == 0:
            v, i = _varint(b, i)
        elif wt == 1:
            v, i = b[i:i + 8], i + 8
        elif wt == 5:
            v, i = b[i:i + 4], i + 4
        elif wt == 2:
            n, i = _varint(b, i)
            v, i = b[i:i + n], i + n
        else:
            raise ValueError(f"wire type {wt} at byte {i}")
        out.append((num, wt, v))
    return out


def descriptors(fds: bytes) -> dict[str, dict[int, tuple[str, str, str]]]:
    """A FileDescriptorSet's message types: full name -> {field number: (name, type, message type name)}."""
    types: dict[str, dict[int, tuple[str, str, str]]] = {}
    for num, _, f in fields(fds):
        if num != 1:
            continue
        parts = fields(f)
        package = next((v.decode() for n, _, v in parts if n == 2), "")
        for n, _, msg in parts:
            if n == 4:
                _message(msg, package, types)
    return types


def _message(msg: bytes, scope: str, types: dict) -> None:
    parts = fields(msg)
    name = f"{scope}.{next(v.decode() for n, _, v in parts if n == 1)}".lstrip(".")
    table = types.setdefault(name, {})
    for n, _, v in parts:
        if n == 2:  # FieldDescriptorProto: name 1, number 3, type 5, type_name 6
            fd = {k: x for k, _, x in fields(v)}
            table[fd[3]] = (fd[1].decode(), SCALAR.get(fd[5], "?"), fd.get(6, b"").decode().lstrip("."))
        elif n == 3:  # a nested type
            _message(v, name, types)


def decode(types: dict, name: str, b: bytes) -> dict:
    """A message of type `name` as a dict: every field as a list of values (repeated or not), by field name."""
    out: dict[str, list] = {}
    table = types[name]
    for num, _, v in fields(b):
        if num not in table:
            continue
        fname, kind, sub = table[num]
        if kind == "message":
            val = decode(types, sub, v)
        elif kind == "double":
            val = struct.unpack("<d", v)[0]
        elif kind == "float":
            val = struct.unpack("<f", v)[0]
        elif kind == "string":
            val = v.decode()
        elif kind in ("fixed64", "fixed32"):
            val = int.from_bytes(v, "little")
        else:
            val = v
        out.setdefault(fname, []).append(val)
    return out


def one(m: dict, *path: str, default=0.0):
    """A nested field's single value (proto3 leaves a zero out)."""
    for k in path:
        if k not in m:
            return default
        m = m[k][0]
    return m


# The client ---------------------------------------------------------------------------------------------------

async def collect(url: str, timeout: float = 120) -> dict:
    """Connect to a Foxglove server, subscribe to every channel it advertises, and keep what comes until it
    closes the connection: {"channels": {id: channel}, "messages": [(topic, log_time_ns, payload bytes)]}."""
    import websockets

    channels: dict[int, dict] = {}
    messages: list[tuple[str, int, bytes]] = []
    subs: dict[int, int] = {}  # subscription id -> channel id
    async with asyncio.timeout(timeout), websockets.connect(url, subprotocols=[SUBPROTOCOL],
                                                            max_size=None) as ws:
        try:
            async for frame in ws:
                if isinstance(frame, bytes):
                    if frame[0] == 1:  # message data: u32 subscription id, u64 log time, payload
                        sid, t = struct.unpack_from("<IQ", frame, 1)
                        messages.append((channels[subs[sid]]["topic"], t, frame[13:]))
                    continue
                op = json.loads(frame)
                if op.get("op") == "advertise":
                    new = [c for c in op["channels"] if c["id"] not in channels]
                    for c in new:
                        channels[c["id"]] = c
                        subs[len(subs) + 1] = c["id"]
                    if new:
                        first = len(subs) - len(new) + 1
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": first + k, "channelId": c["id"]} for k, c in enumerate(new)]}))
        except websockets.ConnectionClosed:
            pass
    return {"channels": channels, "messages": messages}


def scenes(got: dict, topic: str) -> list[tuple[int, dict]]:
    """The SceneUpdates of `topic`, decoded with the descriptor the server advertised: [(log time, update)]."""
    (ch,) = [c for c in got["channels"].values() if c["topic"] == topic]
    assert ch["encoding"] == "protobuf" and ch["schemaName"] == "foxglove.SceneUpdate", ch
    types = descriptors(base64.b64decode(ch["schema"]))
    return [(t, decode(types, "foxglove.SceneUpdate", b)) for tp, t, b in got["messages"] if tp == topic]


def json_messages(got: dict, topic: str) -> list[tuple[int, dict]]:
    return [(t, json.loads(b)) for tp, t, b in got["messages"] if tp == topic]


def connect_run(cmd: list[str], env: dict | None = None, wait_s: float = 60) -> tuple[subprocess.Popen, dict, list]:
    """Start `cmd` (a run with --foxglove 0), read the view's url off its stderr, collect what the view serves
    until the run ends: (the process, what `collect` kept, its stderr lines). The view waits for this client
    before the run's first game (AGENTNET_FOXGLOVE_WAIT_CLIENT_S)."""
    env = {**(env or os.environ), "AGENTNET_FOXGLOVE_WAIT_CLIENT_S": str(wait_s)}
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    found = threading.Event()

    def read():  # drains stderr to its end, so the run never blocks on a full pipe
        for line in p.stderr:
            lines.append(line)
            if URL_LINE.search(line):
                found.set()
        found.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        found.wait(wait_s)
        urls = [m.group(1) for line in lines if (m := URL_LINE.search(line))]
        if not urls:
            raise RuntimeError("the run named no Foxglove view url:\n" + "".join(lines[-30:]))
        got = asyncio.run(collect(urls[0]))
        p.wait(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        reader.join(5)
    return p, got, lines


# The picture --------------------------------------------------------------------------------------------------

def draw(got: dict, team: str, out: Path, panels: int = 4) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = scenes(got, f"/{team}/scene")
    links = json_messages(got, f"/{team}/links")
    msgs = json_messages(got, f"/{team}/messages")
    picks = [sc[round(k * (len(sc) - 1) / (panels - 1))] for k in range(panels)]
    fig = plt.figure(figsize=(4 * panels, 7.2))
    for k, (_, u) in enumerate(picks):
        ax = fig.add_subplot(2, panels, k + 1)
        ax.add_patch(plt.Circle((0, 0), 1.0, color="0.6", alpha=0.35))
        status = ""
        for e in u.get("entities", []):
            eid = one(e, "id", default="")
            if eid == "status":
                status = one(e, "texts", "text", default="")
                continue
            for s in e.get("spheres", []):
                x, y = one(s, "pose", "position", "x"), one(s, "pose", "position", "y")
                ax.plot(x, y, "o", color="C0" if eid.startswith("defender") else "C3", ms=7)
                ax.annotate(eid.replace("defender_", "d").replace("intruder_", "i"), (x, y), fontsize=7,
                            xytext=(4, 4), textcoords="offset points")
        gone = [one(d, "id", default="").replace("defender_", "d").replace("intruder_", "i")
                for d in u.get("deletions", [])]
        ax.set_title(status + (f"\ndeleted: {' '.join(gone)}" if gone else ""), fontsize=8)
        ax.set_xlim(-2.6, 2.6)
        ax.set_ylim(-2.6, 2.6)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
    ax = fig.add_subplot(2, 2, 3)
    per_tick: dict[int, dict] = {}  # a tick's late records (in an end-of-game report) come in a second message
    for _, m in links:
        t = per_tick.setdefault(m["tick"], dict.fromkeys(m, 0))
        for k, v in m.items():
            t[k] += v if k not in ("tick", "drop_rate") else 0
    ticks = sorted(per_tick)
    for key, c in (("offered", "C0"), ("delivered", "C2"), ("dropped", "C3"), ("missed", "C1")):
        ax.plot(ticks, [per_tick[t][key] for t in ticks], color=c, lw=1, label=key)
    ax.set_xlabel("tick")
    ax.set_title(f"/{team}/links (Plot panel)", fontsize=9)
    ax.legend(fontsize=7)
    ax = fig.add_subplot(2, 2, 4)
    ax.axis("off")
    last = [m for _, m in msgs[-6:]]
    ax.set_title(f"/{team}/messages (Raw Messages panel), the last {len(last)}", fontsize=9)
    ax.text(0, 1, "\n".join(json.dumps(m) for m in last), fontsize=7, family="monospace", va="top",
            transform=ax.transAxes)
    fig.suptitle(f"What the Foxglove view serves: /{team}/scene (3D panel), decoded from its SceneUpdates",
                 fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="models/fov180-w2")
    ap.add_argument("--n", type=int, default=5)
    ap.add_argument("--games", type=int, default=1)
    ap.add_argument("--drop", type=float, default=0.3)
    ap.add_argument("--out", type=Path, default=Path("docs/figures/foxglove-live.png"))
    a = ap.parse_args()
    team = f"foxglove-picture-{os.getpid()}"
    with tempfile.TemporaryDirectory() as tmp:
        sc = Path(tmp) / "picture.toml"
        sc.write_text(f'name = "picture"\nmodel = "{Path(a.model).resolve()}"\nteam = "{team}"\nn = {a.n}\n'
                      f"games = {a.games}\nseed = 1\n[link]\ndrop = {a.drop}\n")
        rep = Path(tmp) / "report.json"
        p, got, lines = connect_run([sys.executable, "-m", "agentnet.cli", "launch", str(sc), "--foxglove", "0",
                                     "--json", str(rep)])
        if p.returncode != 0:
            sys.exit("".join(lines[-30:]))
        report = json.loads(rep.read_text())
    draw(got, team, a.out)
    ticks = [m["tick"] for _, m in json_messages(got, f"/{team}/links")]
    print(f"{a.out}: {len(scenes(got, f'/{team}/scene'))} scenes, {len(got['messages'])} messages; link figures of "
          f"{len(set(ticks))} ticks, {len(ticks) - len(set(ticks))} of them in a second message "
          f"({sorted({t for t in ticks if ticks.count(t) > 1})})")
    print(f"steps/s {report['steps_per_s']:.1f}; the report's foxglove entry: {json.dumps(report['foxglove'])}")


if __name__ == "__main__":
    main()
