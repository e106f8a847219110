"""What a run is in ROS 2 messages: its topics, their standard types, their stamps and their bytes (CDR).

One mapping, whatever carries the messages: a recorded bag (agentnet/record.py hands them to
agentnet/splitbag.py) and live ROS 2 topics are to show the same run the same way. So RunMessages knows nothing
of files or of the pipe: it is told what happens, in the simulator's words (the same calls as the simulator's
Recorder, with the tick's wall-clock stamp), and hands each message to `emit(topic, msgtype, stamp_ns, data)`.
It needs rosbags' typestore and numpy, and no ROS. Topics, inbox and action codes: docs/recording.md.

Time stamps: in lockstep, tick k is stamped k * DT seconds (one game time unit = one second, so 100 ticks
per simulated second, from 0 at the run's first tick); in realtime, the wall clock when the tick went out.
"""

from __future__ import annotations

import json
import re
import time
from collections import defaultdict
from collections.abc import Callable

import numpy as np

from agentnet import wire
from agentnet.ros_types import BYTES, CODES, DIAG, ROWS, STRING, WORLD, typestore
from agentnet.rosbags_fast import WorldCdr, cdr_array, cdr_string
from sim.game import DT

DT_NS = round(DT * 1e9)  # lockstep: the stamp of one tick
NO_ACTION, OUT = 2, 3  # /actions codes besides -1, 0, +1: in play but no action came (held); out of play
ACTIONS_LABEL = "agent (-1, 0, +1: the action; 2: none came, held; 3: out of play)"
DECISION_LABEL = ",".join(wire.DECISION_FIELDS)
COUNTED = ("offered", "delivered", "dropped", "duplicated", "late", "out_of_range", "missed")  # link_stats


class LinkCounts:
    """The team's link figures per tick (COUNTED, in that order), summed over the agents' records: the one count
    of the bag's and live ROS 2 topics' link_stats and of the Foxglove view's links. A tick's figures are held
    until `due` says its records are likely in (they ride on the actions, so some come a tick late)."""

    def __init__(self):
        self.stats: dict[int, np.ndarray] = defaultdict(lambda: np.zeros(len(COUNTED), np.int64))

    def add(self, tick: int, r: wire.Rec) -> None:
        """One agent's record of `tick` (>= 0): its links' decisions and what its inbox read."""
        c = self.stats[tick]
        copies = r.decisions[2::5]
        c[0] += len(copies)
        c[2] += copies.count(0)
        c[3] += len(copies) - copies.count(0) - copies.count(1)
        codes = r.inbox
        c[1] += codes.count(0) + codes.count(1)
        c[4] += codes.count(3)
        c[5] += codes.count(4)
        c[6] += codes.count(5)

    def due(self, upto: int | None) -> list[tuple[int, np.ndarray]]:
        """The figures of every tick up to `upto` (None: all), in tick order, taken out."""
        return [(t, self.stats.pop(t)) for t in sorted(t for t in self.stats if upto is None or t <= upto)]


def link_figures(c: np.ndarray) -> dict:
    """One tick's counts as a dict: COUNTED, and drop_rate (dropped / offered; None when nothing was offered)."""
    offered = int(c[0])
    return {**{k: int(v) for k, v in zip(COUNTED, c, strict=True)},
            "drop_rate": float(c[2]) / offered if offered else None}

Emit = Callable[[str, str, int, bytes], None]  # (topic, msgtype, stamp in ns, CDR bytes)


def ros_name(topic: str) -> str:
    """A topic as a valid ROS 2 name, the same in a bag and live: a character other than a letter, digit, '_' or
    '/' becomes '_', and a name part that starts with a digit gets a leading '_' (the launcher's teams are
    `<scenario>-<pid>`: its bag and live topics read /crash_restart_4242/world)."""
    return re.sub(r"/(?=\d)", "/_", re.sub(r"[^A-Za-z0-9_/]", "_", topic))


class Stamps:
    """A tick's stamp, the same in a bag and in every live view: in lockstep tick k is k * DT_NS; in realtime the
    wall clock when the tick went out (kept for the last 1000 ticks)."""

    def __init__(self, realtime: bool = False):
        self.realtime = realtime
        self.wall: dict[int, int] = {}  # realtime: tick -> its stamp

    def went_out(self, tick: int, wall: int) -> None:
        if self.realtime:
            self.wall[tick] = wall
            for t in [t for t in self.wall if t < tick - 1000]:
                del self.wall[t]

    def __call__(self, tick: int) -> int:
        if not self.realtime:
            return tick * DT_NS
        return self.wall.get(tick) or time.time_ns()

    def final(self, tick: int, wall: int) -> int:
        """The world after a game's last step (`tick` is that step's): just before the next tick (the next game's
        first), so it sorts after this game's last step."""
        return self(tick + 1) - 1000 if not self.realtime else wall


class RunMessages:
    """A run's events in, its ROS 2 messages out through `emit`, in the order they are to be written.

    `team` names the topics (/<team>/...). An agent's record is read off the wire here (wire.unpack_act): a
    malformed one is dropped and counted in `malformed`. Call `close` at the run's end: it emits the link
    statistics still held back (those of a tick wait until its agents' records are likely in)."""

    def __init__(self, team: str, emit: Emit, realtime: bool = False):
        self.ns, self.realtime, self.emit = ros_name(f"/{team}"), realtime, emit
        self._stamp = Stamps(realtime)
        self.links = LinkCounts()
        self.malformed = 0  # agents' records that failed the wire checks (dropped)
        ts = typestore()
        self.T = ts.types
        self.ser = ts.serialize_cdr
        self._world: WorldCdr | None = None

    def _put(self, topic: str, msgtype: str, stamp: int, msg) -> None:
        self.emit(topic, msgtype, stamp, self.ser(msg, msgtype))

    def _string(self, topic: str, stamp: int, obj) -> None:
        self.emit(topic, STRING, stamp, cdr_string(json.dumps(obj, separators=(",", ":"))))

    def _header(self, stamp: int):
        T = self.T
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=stamp // 10**9,
                                                                                 nanosec=stamp % 10**9),
                                        frame_id="world")

    def meta(self, scenario: dict, manifest: dict | None) -> None:
        """The run's settings and the model's manifest, once at the start."""
        self._string(f"{self.ns}/scenario", 0 if not self.realtime else time.time_ns(), scenario)
        self._string(f"{self.ns}/model/manifest", 0 if not self.realtime else time.time_ns(), manifest)

    def event(self, ev: dict, tick: int) -> None:
        self._string(f"{self.ns}/events", self._stamp(max(tick, 0)), {**ev, "tick": tick})

    # The world: one MarkerArray per step, a marker per defender, intruder and the perimeter ------------------

    def _draw(self, stamp: int, text: str, phi, d_alive, p, i_alive) -> None:
        if self._world is None or self._world.shape != (len(phi), len(p)):
            self._world = WorldCdr(len(phi), len(p))
        data = self._world.fill(stamp, text, np.cos(phi), np.sin(phi), d_alive, p, i_alive)
        self.emit(f"{self.ns}/world", WORLD, stamp, data)

    def tick(self, tick: int, wall: int, game: int, index: int, step: int, phi, d_alive, p, i_alive) -> None:
        """The world at `tick`, before its step (`wall`: when the tick went out, in ns since the epoch)."""
        self._stamp.went_out(tick, wall)
        self._draw(self._stamp(tick), f"tick {tick} game {game} index {index} step {step}", phi, d_alive, p,
                   i_alive)
        self._link_stats(tick - 2)  # the records of earlier ticks are in by now

    def final(self, tick: int, wall: int, game: int, index: int, step: int, phi, d_alive, p, i_alive,
              summary: dict) -> None:
        """The world after a game's last step (`tick` is that step's), and the game's figures."""
        stamp = self._stamp.final(tick, wall)
        self._draw(stamp, f"tick {tick + 1} game {game} index {index} step {step} final", phi, d_alive, p, i_alive)
        self._link_stats(tick - 1)
        self.event({"event": "game_end", "game": game, "index": index, **summary}, tick)

    def stepped(self, tick: int, acts: dict[int, int], missing: list[int], captured: list[int],
                intruders_out: list[int], captures: int, breaches: int, game: int, step: int, d_alive) -> None:
        """The actions of `tick` (`d_alive`: who was in play) and what the step did."""
        stamp = self._stamp(tick)
        a = np.where(d_alive, NO_ACTION, OUT).astype(np.int8)
        for i, v in acts.items():
            a[i] = v
        self.emit(f"{self.ns}/actions", CODES, stamp, cdr_array([(ACTIONS_LABEL, len(a))], a))
        where = {"game": game, "step": step}
        if captured:
            self.event({"event": "capture", "defenders": captured, "intruders_out": intruders_out,
                        "count": len(captured), **where}, tick)
        if breaches:
            self.event({"event": "breach", "count": breaches, **where}, tick)
        if missing:
            self.event({"event": "no_action", "agents": missing, **where}, tick)

    def close(self) -> None:
        """The run's end: the link statistics not emitted yet."""
        self._link_stats(None)

    # What the agents' links decided -----------------------------------------------------------------------

    def act(self, agent: int, payload: bytes) -> None:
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
            self.emit(f"{base}/msg", BYTES, stamp, cdr_array([("byte", len(r.message))], r.message))
        if r.inbox:
            self.emit(f"{base}/inbox", CODES, stamp, cdr_array([("sender", len(r.inbox))], r.inbox))
        d = r.decisions  # written even when empty: the records' numbers then show that none is missing
        label = f"decision (record {r.seq} of {r.process})"
        self.emit(f"{base}/link_decisions", ROWS, stamp,
                  cdr_array([(label, len(d) // 5), (DECISION_LABEL, 5)], np.asarray(d, "<i4"), cache=False))
        if tick >= 0:
            self.links.add(tick, r)

    def _link_stats(self, upto: int | None) -> None:
        """One DiagnosticArray per tick: the team's link figures of that tick (from the agents' records)."""
        T = self.T
        KV, S = T["diagnostic_msgs/msg/KeyValue"], T["diagnostic_msgs/msg/DiagnosticStatus"]
        for t, c in self.links.due(upto):
            offered = int(c[0])
            values = [KV(key=k, value=str(int(v))) for k, v in zip(COUNTED, c, strict=True)]
            values.append(KV(key="drop_rate", value=f"{c[2] / offered:.4f}" if offered else "nan"))
            level = S.OK if not c[2] and not c[4] and not c[5] and not c[6] else S.WARN
            status = S(level=level, name=f"{self.ns[1:]}/links", message=f"tick {t}", hardware_id="", values=values)
            stamp = self._stamp(t)
            self._put(f"{self.ns}/link_stats", DIAG, stamp, T[DIAG](header=self._header(stamp), status=[status]))
