"""Record a simulator run as a rosbag2 in MCAP storage, which Foxglove, PlotJuggler, rviz2 and `ros2 bag` open.

The simulator hands its Recorder what happens: the world before each step, the actions, the events, and the
record each agent's action carries (its message as sent and what its links decided, wire.Rec). The Recorder
pipes it to a writer process (`python -m agentnet.record`, BagWriter below), which turns it into standard
ROS 2 messages (serialized to CDR, by rosbags or by hand; no ROS needed) and writes them. Topics and codes:
docs/recording.md.

A bag is split as `ros2 bag record --max-bag-duration` splits one: a sequence of closed MCAP files in one
folder, each listed in metadata.yaml once it is closed. A file is closed FLUSH_S after it was opened (at the
next step) and at each game's end, so a run killed with SIGKILL leaves a bag that opens, holding everything up
to the last closed file; the file being written sits in a hidden folder, outside the bag.

Time stamps: in lockstep, tick k is stamped k * DT seconds (one game time unit = one second, so 100 ticks
per simulated second, from 0 at the run's first tick); in realtime, the wall clock when the tick went out.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import functools
import json
import logging
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import msgpack
import numpy as np
from rosbags.interfaces import Connection, ConnectionExtRosbag2, MessageDefinition, MessageDefinitionFormat
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.typesys import Stores, get_typestore

from agentnet import wire
from sim.game import DT

log = logging.getLogger("agentnet.record")
FLUSH_S = 1.0  # a file of the bag is closed (and readable) this long after it was opened, at the next step
DT_NS = round(DT * 1e9)  # lockstep: the stamp of one tick
STORE = Stores.ROS2_JAZZY  # message definitions and type hashes of this distribution (an LTS)

WORLD = "visualization_msgs/msg/MarkerArray"
STRING = "std_msgs/msg/String"
BYTES = "std_msgs/msg/UInt8MultiArray"
CODES = "std_msgs/msg/Int8MultiArray"
ROWS = "std_msgs/msg/Int32MultiArray"
DIAG = "diagnostic_msgs/msg/DiagnosticArray"
NO_ACTION, OUT = 2, 3  # /actions codes besides -1, 0, +1: in play but no action came (held); out of play
ACTIONS_LABEL = "agent (-1, 0, +1: the action; 2: none came, held; 3: out of play)"
DECISION_LABEL = ",".join(wire.DECISION_FIELDS)
COUNTED = ("offered", "delivered", "dropped", "duplicated", "late", "out_of_range", "missed")  # link_stats


@functools.cache
def typestore():
    return get_typestore(STORE)


class SplitBag:
    """A rosbag2 folder written as a sequence of closed MCAP files <name>_<k>.mcap; metadata.yaml lists the
    closed ones, so the bag opens whatever happens to the writer.

    It drives rosbags' MCAP storage writer itself, without rosbags' bag Writer: that one formats YAML for each
    topic and for the metadata, which made closing a file take half a second."""

    def __init__(self, path: Path):
        if path.exists():
            raise FileExistsError(f"{path} exists already: a recording never overwrites one")
        path.mkdir(parents=True)
        self.path = path
        self.files: list[dict] = []
        self.topics: dict[str, list] = {}  # name -> [msgtype, hash, message count], in order of first use
        self.conns: dict[str, Connection] = {}  # topic -> its connection (the same id in every file)
        self.seg: _Mcap | None = None
        self.seg_dir: Path | None = None
        self.seg_types: set[str] = set()
        self.seg_topics: set[str] = set()
        self.seg_count = 0
        self.seg_times = [0, 0]
        self.opened = 0.0

    def write(self, topic: str, msgtype: str, stamp: int, data: bytes) -> None:
        if self.seg is None:
            # the storage names its file after its folder: each file is made in a hidden folder of its own and
            # moved into the bag when it is closed
            self.seg_dir = self.path / f".{self.path.name}_{len(self.files)}"
            self.seg_dir.mkdir()
            self.seg = _Mcap(self.seg_dir, CompressionMode.NONE)
            self.seg_types, self.seg_topics, self.seg_count = set(), set(), 0
            self.seg_times, self.opened = [stamp, stamp], time.monotonic()
        conn = self.conns.get(topic)
        if conn is None:
            conn = self.conns[topic] = _connection(len(self.conns) + 1, topic, msgtype)
            self.topics[topic] = [msgtype, conn.digest, 0]
        if topic not in self.seg_topics:
            if msgtype not in self.seg_types:
                self.seg.add_msgtype(conn)
                self.seg_types.add(msgtype)
            self.seg.add_connection(conn, "[]")
            self.seg_topics.add(topic)
        self.seg.write(conn, stamp, data)
        self.topics[topic][2] += 1
        self.seg_count += 1
        t = self.seg_times
        if stamp < t[0]:
            t[0] = stamp
        elif stamp > t[1]:
            t[1] = stamp

    def flush(self) -> None:
        """Close the file being written and add it to metadata.yaml."""
        if self.seg is None:
            return
        seg, self.seg = self.seg, None
        name = f"{self.seg_dir.name[1:]}.mcap"
        f = {"path": name, "starting_time": {"nanoseconds_since_epoch": self.seg_times[0]},
             "duration": {"nanoseconds": self.seg_times[1] - self.seg_times[0]}, "message_count": self.seg_count}
        seg.close(9, json.dumps(self._info([*self.files, f])))  # the storage keeps a copy of the bag's metadata
        os.replace(self.seg_dir / f"{self.seg_dir.name}.mcap", self.path / name)
        self.seg_dir.rmdir()
        self.files.append(f)
        # JSON is YAML: the readers (rosbags, ros2 bag's yaml-cpp) parse it, and it takes no time to write
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(json.dumps({"rosbag2_bagfile_information": self._info(self.files)}, indent=1))
        os.replace(tmp, self.path / "metadata.yaml")

    def _info(self, files: list[dict]) -> dict:
        start = min(f["starting_time"]["nanoseconds_since_epoch"] for f in files)
        end = max(f["starting_time"]["nanoseconds_since_epoch"] + f["duration"]["nanoseconds"] for f in files)
        return {"version": 9, "storage_identifier": "mcap", "relative_file_paths": [f["path"] for f in files],
                "duration": {"nanoseconds": end - start}, "starting_time": {"nanoseconds_since_epoch": start},
                "message_count": sum(f["message_count"] for f in files),
                "topics_with_message_count": [
                    {"topic_metadata": {"name": t, "type": v[0], "serialization_format": "cdr",
                                        "offered_qos_profiles": [], "type_description_hash": v[1]},
                     "message_count": v[2]} for t, v in self.topics.items()],
                "compression_format": "", "compression_mode": "", "files": files, "custom_data": None,
                "ros_distro": STORE.value}

    def close(self) -> None:
        self.flush()


_MESSAGE = struct.Struct("<BQHIQQ")  # an MCAP Message record: opcode, length, channel, sequence, log and publish time


class _Mcap(McapWriter):
    """rosbags' MCAP storage writer with a faster `write`: the same Message record, packed in one call (the
    original's helper calls were the writer's largest cost after serializing)."""

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        cid, chunk = connection.id, self.chunk
        if timestamp < self.message_start_time:
            self.message_start_time = timestamp
        if timestamp > self.message_end_time:
            self.message_end_time = timestamp
        if timestamp < chunk.message_start_time:
            chunk.message_start_time = timestamp
        if timestamp > chunk.message_end_time:
            chunk.message_end_time = timestamp
        self.channel_stats[cid] += 1
        bio = chunk.bio
        chunk.msgs[cid].append((timestamp, bio.tell()))
        bio.write(_MESSAGE.pack(0x05, 22 + len(data), cid, 0, timestamp, timestamp))
        bio.write(data)
        if bio.tell() > 2**20:
            self.close_chunk()


@functools.cache
def _definition(msgtype: str) -> tuple[MessageDefinition, str]:
    ts = typestore()
    text, _ = ts.generate_msgdef(msgtype, ros_version=2)
    return MessageDefinition(MessageDefinitionFormat.MSG, text), ts.hash_rihs01(msgtype)


def _connection(cid: int, topic: str, msgtype: str) -> Connection:
    msgdef, digest = _definition(msgtype)
    return Connection(id=cid, topic=topic, msgtype=msgtype, msgdef=msgdef, digest=digest, msgcount=0,
                      ext=ConnectionExtRosbag2(serialization_format="cdr", offered_qos_profiles=[]), owner=None)


class Recorder:
    """The simulator's end of a recording: it packs what happens into frames and pipes them, once per tick, to
    the writer process (`python -m agentnet.record`), which builds, serializes and writes the bag. In its own
    process the writer never holds the simulator's GIL: as a thread it slowed every step it overlapped.
    Methods may be called from any thread."""

    def __init__(self, path: Path, team: str, realtime: bool = False):
        self.path = Path(path)
        self.proc = subprocess.Popen([sys.executable, "-m", "agentnet.record", str(self.path), "--team", team,
                                      *(["--realtime"] if realtime else [])],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        with contextlib.suppress(OSError):  # a larger pipe absorbs a slow moment of the writer
            fcntl.fcntl(self.proc.stdin.fileno(), fcntl.F_SETPIPE_SZ, 1 << 20)
        self.lock = threading.Lock()
        self.frames: list[bytes] = []
        self.error: str | None = None

    def _put(self, *frame) -> None:
        b = msgpack.packb(frame)
        with self.lock:
            self.frames.append(b)

    def _send(self) -> None:
        with self.lock:
            data, self.frames = b"".join(self.frames), []
        if data and self.error is None:
            try:
                self.proc.stdin.write(data)
                self.proc.stdin.flush()
            except OSError as e:  # the writer is gone: the run goes on, its report says the bag stopped
                self.error = f"the writer process ended ({e})"
                log.error("recording stopped: %s", self.error)

    def meta(self, scenario: dict, manifest: dict | None) -> None:
        self._put("meta", scenario, manifest)

    def tick(self, tick: int, game: int, index: int, step: int, phi, d_alive, p, i_alive) -> None:
        """The world at `tick`, before its step; sends what has gathered since the last tick."""
        self._put("tick", tick, time.time_ns(), game, index, step, *_arrays(phi, d_alive, p, i_alive))
        self._send()

    def stepped(self, tick: int, acts: dict[int, int], missing: list[int], captured: list[int],
                intruders_out: list[int], captures: int, breaches: int, game: int, step: int, d_alive) -> None:
        """The actions of `tick` (`d_alive`: who was in play) and what the step did."""
        self._put("stepped", tick, acts, missing, captured, intruders_out, captures, breaches, game, step,
                  d_alive.astype(bool).tobytes())

    def final(self, tick: int, game: int, index: int, step: int, phi, d_alive, p, i_alive, summary: dict) -> None:
        """The world after a game's last step (`tick` is that step's), and the game's figures; the bag's
        file is closed after it."""
        self._put("final", tick, time.time_ns(), game, index, step, *_arrays(phi, d_alive, p, i_alive), summary)
        self._send()

    def act(self, agent: int, payload: bytes) -> None:
        """An act/<id> payload as it came (an action or a report): the writer decodes its record."""
        self._put("act", agent, payload)

    def event(self, ev: dict, tick: int) -> None:
        self._put("event", ev, tick)

    def close(self) -> dict:
        """Send what is left, let the writer close the bag; what the recording cost."""
        self._send()
        out = {"path": str(self.path), "files": None, "messages": None, "writer_s": None, "error": self.error}
        try:
            stdout, _ = self.proc.communicate(timeout=120)  # closes its stdin: the writer's end of input
            out.update(json.loads(stdout.decode().strip().splitlines()[-1]))
        except (subprocess.TimeoutExpired, OSError, ValueError, IndexError) as e:
            self.proc.kill()
            self.proc.wait()
            out["error"] = out["error"] or f"the writer process did not finish ({type(e).__name__})"
        if self.error:
            out["error"] = self.error
        return out


def _arrays(phi, d_alive, p, i_alive) -> list[bytes]:
    return [np.asarray(phi, "<f8").tobytes(), np.asarray(d_alive, bool).tobytes(), np.asarray(p, "<f8").tobytes(),
            np.asarray(i_alive, bool).tobytes()]


def _unarrays(phi: bytes, d_alive: bytes, p: bytes, i_alive: bytes) -> tuple:
    return (np.frombuffer(phi, "<f8"), np.frombuffer(d_alive, bool), np.frombuffer(p, "<f8").reshape(-1, 2),
            np.frombuffer(i_alive, bool))


class BagWriter:
    """The writer process's side: frames in, bag messages out."""

    def __init__(self, path: Path, team: str, realtime: bool = False):
        self.bag = SplitBag(Path(path))
        self.ns, self.realtime = f"/{team}", realtime
        self.wall: dict[int, int] = {}  # realtime: tick -> its stamp
        self.stats: dict[int, np.ndarray] = defaultdict(lambda: np.zeros(len(COUNTED), np.int64))
        self.error: str | None = None
        self.malformed = 0  # agents' records that failed the wire checks (dropped)
        self.busy_s = 0.0  # CPU time spent building, serializing and writing
        self.messages = 0
        ts = typestore()
        self.T = ts.types
        self.ser = ts.serialize_cdr
        self._world: WorldCdr | None = None

    def frame(self, f: list) -> None:
        if self.error is not None:
            return
        t0 = time.process_time()
        try:
            kind, args = f[0], f[1:]
            if kind == "tick":
                self._tick(*args[:5], *_unarrays(*args[5:9]))
                if time.monotonic() - self.bag.opened >= FLUSH_S:
                    self.bag.flush()
            elif kind == "stepped":
                self._stepped(*args[:9], np.frombuffer(args[9], bool))
            elif kind == "final":
                self._final(*args[:5], *_unarrays(*args[5:9]), args[9])
                self.bag.flush()
            elif kind == "act":
                self._act(*args)
            elif kind == "event":
                self._event(*args)
            elif kind == "meta":
                self._meta(*args)
        except Exception as e:  # a full disk, say: the run goes on, its report says the bag stopped
            self.error = f"{type(e).__name__}: {e}"
            log.error("recording stopped: %s", self.error)
        self.busy_s += time.process_time() - t0

    def close(self) -> dict:
        t0 = time.process_time()
        try:
            if self.error is None:
                self._link_stats(None)
            self.bag.close()
        except Exception as e:
            self.error = self.error or f"{type(e).__name__}: {e}"
            log.error("recording: closing the bag failed: %s", self.error)
        self.busy_s += time.process_time() - t0
        return {"files": len(self.bag.files), "messages": self.messages, "writer_s": round(self.busy_s, 3),
                "malformed_records": self.malformed, "error": self.error}

    def _stamp(self, tick: int) -> int:
        if not self.realtime:
            return tick * DT_NS
        return self.wall.get(tick) or time.time_ns()

    def _put(self, topic: str, msgtype: str, stamp: int, msg) -> None:
        self._raw(topic, msgtype, stamp, self.ser(msg, msgtype))

    def _raw(self, topic: str, msgtype: str, stamp: int, data: bytes) -> None:
        self.bag.write(topic, msgtype, stamp, data)
        self.messages += 1

    def _string(self, topic: str, stamp: int, obj) -> None:
        self._raw(topic, STRING, stamp, cdr_string(json.dumps(obj, separators=(",", ":"))))

    def _header(self, stamp: int):
        T = self.T
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=stamp // 10**9,
                                                                                 nanosec=stamp % 10**9),
                                        frame_id="world")

    def _meta(self, scenario: dict, manifest: dict | None) -> None:
        self._string(f"{self.ns}/scenario", 0 if not self.realtime else time.time_ns(), scenario)
        self._string(f"{self.ns}/model/manifest", 0 if not self.realtime else time.time_ns(), manifest)

    def _event(self, ev: dict, tick: int) -> None:
        self._string(f"{self.ns}/events", self._stamp(max(tick, 0)), {**ev, "tick": tick})

    # The world: one MarkerArray per step, a marker per defender, intruder and the perimeter ------------------

    def _draw(self, stamp: int, text: str, phi, d_alive, p, i_alive) -> None:
        if self._world is None or self._world.shape != (len(phi), len(p)):
            self._world = WorldCdr(len(phi), len(p))
        data = self._world.fill(stamp, text, np.cos(phi), np.sin(phi), d_alive, p, i_alive)
        self.bag.write(f"{self.ns}/world", WORLD, stamp, data)
        self.messages += 1

    def _tick(self, tick, wall, game, index, step, phi, d_alive, p, i_alive) -> None:
        if self.realtime:
            self.wall[tick] = wall
            for t in [t for t in self.wall if t < tick - 1000]:
                del self.wall[t]
        self._draw(self._stamp(tick), f"tick {tick} game {game} index {index} step {step}", phi, d_alive, p,
                   i_alive)
        self._link_stats(tick - 2)  # the records of earlier ticks are in by now

    def _final(self, tick, wall, game, index, step, phi, d_alive, p, i_alive, summary) -> None:
        # just before the next tick (the next game's first), so it sorts after this game's last step
        stamp = self._stamp(tick + 1) - 1000 if not self.realtime else wall
        self._draw(stamp, f"tick {tick + 1} game {game} index {index} step {step} final", phi, d_alive, p, i_alive)
        self._link_stats(tick - 1)
        self._event({"event": "game_end", "game": game, "index": index, **summary}, tick)

    def _stepped(self, tick, acts, missing, captured, intruders_out, captures, breaches, game, step, d_alive) -> None:
        stamp = self._stamp(tick)
        a = np.where(d_alive, NO_ACTION, OUT).astype(np.int8)
        for i, v in acts.items():
            a[i] = v
        self._raw(f"{self.ns}/actions", CODES, stamp, cdr_array([(ACTIONS_LABEL, len(a))], a))
        where = {"game": game, "step": step}
        if captured:
            self._event({"event": "capture", "defenders": captured, "intruders_out": intruders_out,
                         "count": len(captured), **where}, tick)
        if breaches:
            self._event({"event": "breach", "count": breaches, **where}, tick)
        if missing:
            self._event({"event": "no_action", "agents": missing, **where}, tick)

    # What the agents' links decided -----------------------------------------------------------------------

    def _act(self, agent: int, payload: bytes) -> None:
        """An agent's action or report, as it came off the wire: its record, and a report's counters."""
        try:
            a = wire.unpack_act(payload)
        except wire.WireError:
            self.malformed += 1
            return
        if a.rec is not None:
            self._rec(agent, a.tick, a.rec)
        if a.action is None and a.info is not None and "sent" in a.info:
            self._string(f"{self.ns}/agent_{agent}/report", self._stamp(max(a.tick, 0)), a.info)

    def _rec(self, agent: int, tick: int, r: wire.Rec) -> None:
        stamp = self._stamp(max(tick, 0))
        base = f"{self.ns}/agent_{agent}"
        if r.message:
            self._raw(f"{base}/msg", BYTES, stamp, cdr_array([("byte", len(r.message))], r.message))
        if r.inbox:
            self._raw(f"{base}/inbox", CODES, stamp, cdr_array([("sender", len(r.inbox))], r.inbox))
        d = r.decisions  # written even when empty: the records' numbers then show that none is missing
        label = f"decision (record {r.seq} of {r.process})"
        self._raw(f"{base}/link_decisions", ROWS, stamp,
                  cdr_array([(label, len(d) // 5), (DECISION_LABEL, 5)], np.asarray(d, "<i4"), cache=False))
        if tick >= 0:
            c = self.stats[tick]
            copies = d[2::5]
            c[0] += len(copies)
            c[2] += copies.count(0)
            c[3] += len(copies) - copies.count(0) - copies.count(1)
            codes = r.inbox
            c[1] += codes.count(0) + codes.count(1)
            c[4] += codes.count(3)
            c[5] += codes.count(4)
            c[6] += codes.count(5)

    def _link_stats(self, upto: int | None) -> None:
        """One DiagnosticArray per tick: the team's link figures of that tick (from the agents' records)."""
        T = self.T
        KV, S = T["diagnostic_msgs/msg/KeyValue"], T["diagnostic_msgs/msg/DiagnosticStatus"]
        for t in sorted(t for t in self.stats if upto is None or t <= upto):
            c = self.stats.pop(t)
            offered = int(c[0])
            values = [KV(key=k, value=str(int(v))) for k, v in zip(COUNTED, c, strict=True)]
            values.append(KV(key="drop_rate", value=f"{c[2] / offered:.4f}" if offered else "nan"))
            level = S.OK if not c[2] and not c[4] and not c[5] and not c[6] else S.WARN
            status = S(level=level, name=f"{self.ns[1:]}/links", message=f"tick {t}", hardware_id="", values=values)
            stamp = self._stamp(t)
            self._put(f"{self.ns}/link_stats", DIAG, stamp, T[DIAG](header=self._header(stamp), status=[status]))


# CDR by hand for the messages written many times a step: rosbags' generic serializer took most of the
# recorder's time. Alignment counts from the payload's start, after the 4-byte encapsulation header.
ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR, little endian


def _pad(out: bytearray, n: int) -> None:
    out += b"\0" * (-len(out) % n)


def _cdr_str(out: bytearray, text: str) -> None:
    b = text.encode()
    _pad(out, 4)
    out += struct.pack("<I", len(b) + 1) + b + b"\0"


def cdr_string(text: str) -> bytes:
    """std_msgs/msg/String."""
    out = bytearray()
    _cdr_str(out, text)
    return ENCAPSULATION + bytes(out)


def cdr_array(dims: list[tuple[str, int]], data, cache: bool = True) -> bytes:
    """std_msgs/msg/{Int8,UInt8,Int32}MultiArray: the layout (label and size per dimension) and the data
    (bytes for the 8-bit kinds, a '<i4' array for Int32)."""
    raw = data if isinstance(data, bytes) else data.tobytes()
    count = len(raw) if isinstance(data, bytes) else data.size
    dims = tuple(dims)
    return (_layout_cached(dims) if cache else _layout(dims)) + struct.pack("<I", count) + raw


def _layout(dims: tuple[tuple[str, int], ...]) -> bytes:
    """The encapsulation header, the MultiArrayLayout and data_offset: everything before the data's length."""
    out = bytearray(struct.pack("<I", len(dims)))
    stride, strides = 1, []
    for _, size in reversed(dims):
        stride *= size
        strides.append(stride)
    for (label, size), st in zip(dims, reversed(strides), strict=True):
        _cdr_str(out, label)
        _pad(out, 4)
        out += struct.pack("<II", size, st)
    _pad(out, 4)
    out += struct.pack("<I", 0)  # data_offset
    return ENCAPSULATION + bytes(out)


_layout_cached = functools.lru_cache(maxsize=256)(_layout)  # the layouts that recur every step


class WorldCdr:
    """The /world MarkerArray of an n-defender, m-intruder game as bytes. Its layout is the same every step, so
    it is serialized once (by rosbags) with marked values, and each step writes its numbers at their offsets."""

    TEXT = 72  # the status text, padded to a fixed width

    def __init__(self, n: int, m: int):
        self.shape = (n, m)
        T = typestore().types
        M = T["visualization_msgs/msg/Marker"]
        P, Q, V, C = (T[x] for x in ("geometry_msgs/msg/Point", "geometry_msgs/msg/Quaternion",
                                      "geometry_msgs/msg/Vector3", "std_msgs/msg/ColorRGBA"))

        def header(k: int):
            return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0x5A000000 + k,
                                                                                     nanosec=0x5B000000 + k),
                                            frame_id="world")

        def marker(k: int, ns: str, i: int, kind: int, xy, scale, color, text: str = ""):
            return M(header=header(k), ns=ns, id=i, type=kind, action=0x5C000000 + k,
                     pose=T["geometry_msgs/msg/Pose"](position=P(x=xy[0], y=xy[1], z=0.0),
                                                      orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0)),
                     scale=V(x=scale[0], y=scale[1], z=scale[2]), color=C(r=color[0], g=color[1], b=color[2],
                                                                          a=color[3]),
                     lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), frame_locked=False, points=[],
                     colors=[], texture_resource="",
                     texture=T["sensor_msgs/msg/CompressedImage"](
                         header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                                         frame_id=""), format="", data=np.zeros(0, np.uint8)),
                     uv_coordinates=[], text=text, mesh_resource="",
                     mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
                     mesh_use_embedded_materials=False)

        ball = (0.09, 0.09, 0.09)
        marks = [marker(0, "perimeter", 0, M.CYLINDER, (0.0, 0.0), (2.0, 2.0, 0.002), (0.6, 0.6, 0.6, 0.35))]
        marks += [marker(1 + k, "defenders", k, M.SPHERE, (1e6 + 2 * k, 2e6 + 2 * k), ball, (0.15, 0.35, 0.95, 1.0))
                  for k in range(n)]
        marks += [marker(1 + n + j, "intruders", j, M.SPHERE, (3e6 + 2 * j, 4e6 + 2 * j), ball, (0.9, 0.15, 0.1, 1.0))
                  for j in range(m)]
        marks.append(marker(1 + n + m, "status", 0, M.TEXT_VIEW_FACING, (0.0, 2.2), (0.12, 0.12, 0.12),
                            (1.0, 1.0, 1.0, 1.0), "~" * self.TEXT))
        raw = bytes(typestore().serialize_cdr(T[WORLD](markers=marks), WORLD))

        def at(fmt: str, v) -> int:
            b = struct.pack(fmt, v)
            if raw.count(b) != 1:
                raise RuntimeError(f"world template: marker value {v!r} found {raw.count(b)} times")
            return raw.index(b)

        k_all = range(n + m + 2)
        self.sec = [at("<I", 0x5A000000 + k) for k in k_all]
        self.nsec = [at("<I", 0x5B000000 + k) for k in k_all]
        self.action = [at("<i", 0x5C000000 + k) for k in k_all]
        self.dx = [at("<d", 1e6 + 2 * k) for k in range(n)]
        self.dy = [at("<d", 2e6 + 2 * k) for k in range(n)]
        self.ix = [at("<d", 3e6 + 2 * j) for j in range(m)]
        self.iy = [at("<d", 4e6 + 2 * j) for j in range(m)]
        self.text = raw.index(b"~" * self.TEXT)
        self.template = bytearray(raw)
        for off in (self.action[0], self.action[-1]):
            struct.pack_into("<i", self.template, off, M.ADD)
        self.ADD, self.DELETE = M.ADD, M.DELETE

    def fill(self, stamp: int, text: str, dx, dy, d_alive, p, i_alive) -> bytes:
        b = bytearray(self.template)
        sec, nsec = stamp // 10**9, stamp % 10**9
        for o in self.sec:
            struct.pack_into("<I", b, o, sec)
        for o in self.nsec:
            struct.pack_into("<I", b, o, nsec)
        add, delete = self.ADD, self.DELETE
        for k in range(len(self.dx)):
            struct.pack_into("<d", b, self.dx[k], dx[k])
            struct.pack_into("<d", b, self.dy[k], dy[k])
            struct.pack_into("<i", b, self.action[1 + k], add if d_alive[k] else delete)
        n = len(self.dx)
        for j in range(len(self.ix)):
            struct.pack_into("<d", b, self.ix[j], p[j, 0])
            struct.pack_into("<d", b, self.iy[j], p[j, 1])
            struct.pack_into("<i", b, self.action[1 + n + j], add if i_alive[j] else delete)
        t = text.encode()[: self.TEXT].ljust(self.TEXT)
        b[self.text:self.text + self.TEXT] = t
        return bytes(b)


def main(argv: list[str] | None = None) -> None:
    """The writer process: msgpack frames on stdin until it closes, then the bag is closed and its figures
    printed as one JSON line."""
    ap = argparse.ArgumentParser(prog="python -m agentnet.record", description=main.__doc__)
    ap.add_argument("bag", type=Path)
    ap.add_argument("--team", required=True)
    ap.add_argument("--realtime", action="store_true")
    args = ap.parse_args(argv)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the simulator ends the bag
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    w = BagWriter(args.bag, args.team, args.realtime)
    unpacker = msgpack.Unpacker(raw=False, strict_map_key=False, max_buffer_size=64 << 20)
    stdin = sys.stdin.buffer
    while chunk := stdin.read1(1 << 16):
        unpacker.feed(chunk)
        for f in unpacker:
            w.frame(f)
    print(json.dumps(w.close()), flush=True)


if __name__ == "__main__":
    main()
