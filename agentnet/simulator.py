"""The simulator service (docs/design.md, sections 6-7): seeded games played with agent processes over Zenoh.

Plays game i of size n under seed S (sim.game.initial_states, the same games as trainer eval), one
game at a time. Each tick it publishes every defender in play its observation (exactly
sim.observe.observe, as float32) on obs/<id>, collects act/<id> (a missing action is hold), steps the
game and tells consumed defenders they are out (ctl). Liveliness shows deaths and joins. It measures
steps/s and per-step latency, gathers the agents' message counters, and returns the results dict of
docs/design.md, section 7 with the expert's captures on the same games beside the team's.

Modes: lockstep (wait for every live agent's action, up to a deadline; reproducible) and realtime
(step at a fixed rate with whatever actions arrived).

With io "ros2" it stands in for the robots on ROS 2 (agentnet/ros_io.py, docs/ros2.md): each in-play robot's
detections and pose go out on its topics instead of obs/<id>, and its cmd comes back as its action; statuses,
reports, ctl and liveliness stay on Zenoh. A ROS observation carries no roster, so in lockstep every live agent
acknowledges each ctl "out" before the next tick's poses go out.

It lives in the runtime so that `sim` stays a pure game library (numpy/scipy only); the caller opens
the session (agentnet.zconf), so the service itself has no network settings.
"""

from __future__ import annotations

import json
import logging
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from agentnet import wire
from agentnet.settings import Play, play_of, played_age, problems
from agentnet.tap import Tap
from sim.game import DT, initial_states, step
from sim.observe import check_fov, observe
from sim.radio import BIN, BINS, RadioSpec
from sim.report import size_entry
from sim.rollout import rollout

log = logging.getLogger("agentnet.sim")
BLOCK = zenoh.CongestionControl.BLOCK  # observations, actions and ctl are never dropped under load

TAP_KEYS = {"writer": "bag", "ROS 2 topics": "ros2", "Foxglove view": "foxglove"}  # the report's entries
STATE_EVERY_S = 0.5  # while waiting for agents, the ctl snapshot is re-sent this often
MISSED_WARN = 0.01  # a run where more of the awaited actions missed their tick says so (report, summary)
IO = ("zenoh", "ros2")
MATCH_POLL_S = 0.02  # how often the ROS 2 stand-in looks again whether a robot's topics are matched


@dataclass(kw_only=True)
class SimConfig(Play):
    """A simulator run: what it plays and how (Play, declared once in agentnet.settings), for which team,
    through which links."""

    team: str
    fov: int | None = None  # None: what the agents' models observe with (their status says it)
    link: dict = field(default_factory=dict)  # default link settings for the agents, LinkSpec fields
    links: list = field(default_factory=list)  # per-link rules
    link_seed: int | None = None  # default: seed
    radio: dict = field(default_factory=dict)  # the agents' radio (sim.radio.RadioSpec fields); empty: none
    expect: list[int] | None = None  # agents to wait for before the first game (default 0..n-1)
    record: bool = False  # keep the trajectory (phi, d_alive, p, i_alive) for plots
    bag: str | None = None  # record the run as a rosbag2 (MCAP) in this new folder (agentnet/record.py)
    ros2: bool = False  # publish the run live on ROS 2 topics, as the bag holds it (agentnet/ros_live.py)
    foxglove: int | None = None  # serve a live Foxglove view on this port (agentnet/foxglove_live.py)
    shutdown: bool = True  # tell the agents to exit at the end
    run_id: str | None = None
    io: str = "zenoh"  # the robots' side: obs/act on Zenoh, or "ros2": a stand-in on ROS 2 topics (ros_io.py)
    ros: dict = field(default_factory=dict)  # with io ros2: agentnet.ros_io.RosSpec fields (prefix, frame, unit_m)

    def validate(self) -> SimConfig:
        if self.fov is not None:
            check_fov(self.fov)
        bad = problems(play_of(self))
        if self.n is None:
            bad.insert(0, "n is missing")
        if bad:
            raise ValueError("; ".join(bad))
        if self.radio:
            RadioSpec.from_dict(self.radio, "radio")
        if any(not 0 <= i < self.n for i in self.expect or []):
            raise ValueError(f"expect holds ids outside 0..{self.n - 1}")
        if self.io not in IO:
            raise ValueError(f"io must be {' or '.join(IO)}, got {self.io!r}")
        if self.io == "ros2" and self.radio:
            raise ValueError("--radio with --io ros2: the emulated radio reads every defender's true position from "
                             "obs/<id>, and ROS 2 topics carry none; run the radio on Zenoh I/O")
        return self


class SimService:
    """One run of `games` games with the agents of `team`. Use `run()` once."""

    def __init__(self, session: zenoh.Session, cfg: SimConfig,
                 on_step: Callable[[SimService, int, int], None] | None = None,
                 progress: Callable[[int, int], None] | None = None, meta: dict | None = None):
        self.z = session
        self.cfg = cfg.validate()
        self.meta = meta  # for a recorded run: {"scenario": ..., "manifest": ...}, written once at the start
        self.bag = None  # the Recorder of a recorded run
        self.taps: list = []  # everything the run is told to (agentnet/tap.py): the Recorder, live views
        self.keys = wire.Keys(cfg.team)
        self.on_step = on_step  # called before each step's observations: (service, game, step)
        self.progress = progress  # called after each game: (games done, games)
        self.run_id = cfg.run_id or f"{cfg.team}-{time.time_ns()}"
        self.cv = threading.Condition()
        self.alive: set[int] = set()
        self.peers: dict[int, int] = {}
        self.info: dict[int, dict] = {}  # agent -> latest status (model facts)
        self.synced: dict[int, str] = {}  # live agent -> run id of the snapshot it acknowledged
        self.game_ack: dict[int, int] = {}  # agent -> last game start it acknowledged
        self.reports: dict[int, dict] = {}  # agent -> latest report (counters of this run)
        self.earlier: list[dict] = []  # the last report of each agent process that a restart replaced
        self.acts: dict[int, int] = {}
        self.awaited: set[int] = set()
        self.tick = -1
        self.seq = 0
        self.ctl_seq = 0  # seq of the latest state snapshot
        self.drops: Counter = Counter()
        self.old_wire: dict[str, str] = {}  # key -> why, for payloads from an agent of wire version 1
        self.missing: Counter = Counter()  # agent -> ticks it gave no action in time
        self.awaited_total = 0  # actions awaited over the run (one per live agent in play per tick)
        self.events: list[dict] = []
        self.faults: list[dict] = []
        self.need_state = False
        self.over = False
        self.rt_next: float | None = None  # realtime: when the next tick goes out
        self.game = -1
        self.game_step = 0
        self.game_start: list[int] | None = None  # [first tick, index] of the game being played
        self.link = dict(cfg.link)
        self.links = list(cfg.links)
        self.standin = None  # io ros2: the robots' stand-in on ROS 2 (agentnet.ros_io.StandIn)
        self.out_ack: dict[int, int] = {}  # io ros2: agent -> the latest ctl "out" seq it acknowledged

    # Zenoh callbacks (network thread): decode, update, notify; never block -----------------------------

    def _on_act(self, s: zenoh.Sample) -> None:
        try:
            i = wire.parse_id(str(s.key_expr))
            payload = s.payload.to_bytes()
            a = wire.unpack_act(payload, rec=not self.taps)  # a record is checked where it is read
            if i >= self.cfg.n:
                raise wire.WireError("unknown_id", str(s.key_expr))
        except wire.WireError as e:
            with self.cv:
                self.drops[e.reason] += 1
                if e.reason == "old_wire":
                    self.old_wire.setdefault(str(s.key_expr), str(e))
                    self.cv.notify_all()
            return
        if self.taps and (a.action is not None or (a.info is not None and "sent" in a.info)):
            for t in self.taps:  # an action or a report: the tap's process reads its record
                t.act(i, payload)
        with self.cv:
            if self.peers.get(i) != a.peers:
                self.peers[i] = a.peers
                self.cv.notify_all()  # the mesh changed: wait_ready may be done
            if a.info is not None:
                run = a.info.get("run")
                if "sent" in a.info:  # a report
                    if run == self.run_id:
                        old = self.reports.get(i)
                        if old is not None and old.get("process") != a.info.get("process"):
                            self.earlier.append({"agent": i, **old})  # a restarted agent counts from 0 again
                        self.reports[i] = a.info
                else:  # a status: model facts, or a game start acknowledged
                    if "model" in a.info:
                        self.info[i] = a.info
                    self.synced[i] = run
                    if run == self.run_id and "game" in a.info:
                        self.game_ack[i] = a.info["game"]
                    if run == self.run_id and wire._is_int(a.info.get("out")):
                        self.out_ack[i] = a.info["out"]
                self.cv.notify_all()
            if a.action is None or self.standin is not None:  # on ROS I/O an action counts as its cmd
                return
            self._take_act(i, a.tick, a.action)

    def _on_cmd(self, i: int, tick: int, action: int) -> None:
        """Robot i's cmd on ROS 2 (the executor's thread), read back as an action."""
        with self.cv:
            self._take_act(i, tick, action)

    def _on_bad_cmd(self, i: int, reason: str) -> None:
        """A cmd that is not an action (wrong frame, not finite): dropped, counted as malformed."""
        with self.cv:
            self.drops["malformed"] += 1
        log.debug("robot %d: cmd dropped: %s", i, reason)

    def _take_act(self, i: int, tick: int, action: int) -> None:
        """Under self.cv: agent i's action for `tick`."""
        if tick != self.tick or i not in self.awaited:
            self.drops["late_act" if tick < self.tick else "unexpected_act"] += 1
        elif i in self.acts:
            self.drops["duplicate_act"] += 1
        else:
            self.acts[i] = action
            if len(self.acts) >= len(self.awaited):
                self.cv.notify_all()

    def _on_alive(self, s: zenoh.Sample) -> None:
        try:
            i = wire.parse_id(str(s.key_expr))
        except wire.WireError as e:
            with self.cv:
                self.drops[e.reason] += 1
            return
        up = s.kind == zenoh.SampleKind.PUT
        with self.cv:
            if up:
                self.alive.add(i)
                self.need_state = True  # a (re)joining agent needs the current snapshot
            else:
                self.alive.discard(i)
                self.awaited.discard(i)
                self.synced.pop(i, None)
            if not self.over:  # the leaves after the shutdown are no news
                ev = {"agent": i, "event": "join" if up else "leave", "tick": self.tick, "game": self.game,
                      "step": self.game_step}
                self.events.append(ev)
                for t in self.taps:
                    t.event(ev, self.tick)
            self.cv.notify_all()
        log.info("agent %d %s (tick %d)", i, "joined" if up else "left", self.tick)

    # ctl ------------------------------------------------------------------------------------------------

    def _ctl(self, kind: str, **fields) -> int:
        self.seq += 1
        self.z.put(self.keys.ctl, wire.pack_ctl(kind, self.seq, **fields), express=True, congestion_control=BLOCK)
        return self.seq

    def publish_state(self) -> None:
        """Send the full snapshot (protocol + links); observations name the snapshot they need."""
        c = self.cfg
        self.need_state = False
        self.ctl_seq = self._ctl("state", run=self.run_id, mode=c.mode, comm_deadline_ms=c.comm_deadline_ms,
                                 max_age=played_age(c, self.link, self.links),  # auto: reads the slowest link
                                 tick_ms=c.tick_ms, link=self.link, links=self.links,
                                 link_seed=c.seed if c.link_seed is None else c.link_seed,
                                 game_start=self.game_start, radio=c.radio, record=bool(self.taps))

    def set_links(self, link: dict | None = None, links: list | None = None) -> None:
        """Change the agents' link settings from the next tick on (a fault)."""
        if link is not None:
            self.link = dict(link)
        if links is not None:
            self.links = list(links)
        self.publish_state()

    def record_fault(self, fault: dict) -> None:
        self.faults.append({**fault, "applied_tick": self.tick + 1, "applied_game": self.game,
                            "applied_step": self.game_step})
        for t in self.taps:
            t.event({"event": "fault", **self.faults[-1]}, self.tick + 1)

    def _ready(self, ids: set[int]) -> bool:
        """All `ids` alive with the current snapshot, and every live agent hears every other."""
        if not ids <= self.alive or any(self.synced.get(i) != self.run_id for i in ids):
            return False
        everyone = self.alive & set(range(self.cfg.n))
        if any(wire.mask(everyone - {a}) & ~self.peers.get(a, 0) for a in everyone):
            return False
        return self.standin is None or self.standin.matched(ids)  # else a robot's first messages are lost

    def wait_ready(self, ids, timeout: float) -> bool:
        """Wait until `ids` are ready (re-sending the snapshot now and then); False at the timeout."""
        ids = set(ids)
        end = time.monotonic() + timeout
        next_state = 0.0
        while True:
            now = time.monotonic()
            if now >= next_state or self.need_state:
                self.publish_state()
                next_state = now + STATE_EVERY_S
            with self.cv:
                if self.old_wire:  # that agent will never understand our observations: say so, now
                    key, why = next(iter(self.old_wire.items()))
                    raise wire.VersionError(f"{key}: {why}")
                if self._ready(ids):
                    return True
                if now >= end:
                    return False
                # ROS discovery notifies nobody: look again soon
                self.cv.wait(min(end, next_state, now + MATCH_POLL_S if self.standin is not None else end) - now)

    # The run -----------------------------------------------------------------------------------------------

    def run(self) -> dict:
        c, k = self.cfg, self.keys
        cb = zenoh.handlers.Callback
        subs = [self.z.declare_subscriber(k.act("*"), cb(self._on_act, indirect=False)),
                self.z.liveliness().declare_subscriber(k.alive("*"), cb(self._on_alive, indirect=False), history=True)]
        if c.io == "ros2":
            from agentnet.ros_io import RosSpec, StandIn

            self.standin = StandIn(RosSpec(**c.ros), c.n, self._on_cmd, self._on_bad_cmd)
            pubs = []
        else:
            pubs = [self.z.declare_publisher(k.obs(i), express=True, congestion_control=BLOCK) for i in range(c.n)]
        try:
            self._open_taps()
            out = self._run(pubs)
        finally:
            for s in subs + pubs:
                s.undeclare()
            if self.standin is not None:
                self.standin.close()
            closed = [(t, t.close()) for t in self.taps]
        for t, figures in closed:
            if figures.get("error"):
                log.error("%s stopped early: %s", t.name, figures["error"])
            out[TAP_KEYS[t.name]] = figures
        return out

    def _open_taps(self) -> None:
        """The run's taps (agentnet/tap.py), each its own process: the bag, live ROS 2 topics, a Foxglove view."""
        c = self.cfg
        realtime = ["--realtime"] if c.mode == "realtime" else []
        if c.bag:
            from agentnet.record import Recorder

            self.bag = Recorder(Path(c.bag), c.team, realtime=c.mode == "realtime")
            self.taps.append(self.bag)
        if c.ros2:
            self.taps.append(Tap([sys.executable, "-m", "agentnet.ros_live", "--team", c.team, *realtime],
                                 "ROS 2 topics"))
        if c.foxglove is not None:
            self.taps.append(Tap([sys.executable, "-m", "agentnet.foxglove_live", "--team", c.team, "--port",
                                  str(c.foxglove), *realtime], "Foxglove view"))

    def _run(self, pubs) -> dict:
        c = self.cfg
        expect = set(range(c.n) if c.expect is None else c.expect)
        t_start = time.monotonic()
        if not self.wait_ready(expect, c.start_timeout_s):
            with self.cv:
                missing = sorted(expect - self.alive)
                unsynced = sorted(i for i in expect & self.alive if self.synced.get(i) != self.run_id)
            if not self.alive:
                raise TimeoutError(f"no agent of team {c.team} came alive within {c.start_timeout_s:g} s")
            log.warning("start timeout: missing agents %s, not synced %s; starting anyway", missing, unsynced)
            self.events.append({"event": "start_timeout", "missing": missing, "unsynced": unsynced})
        if c.fov is None:  # Play.fov's default: the models'
            with self.cv:
                fovs = sorted({int(i["fov"]) for i in self.info.values() if "fov" in i})
            if len(fovs) != 1:
                raise ValueError(f"no fov given, and the agents' models observe with {fovs or 'no fov they said'}: "
                                 "give one (--fov)")
            c.fov = check_fov(fovs[0])
        startup_s = time.monotonic() - t_start
        indices = list(range(c.first_index, c.first_index + c.games))
        for t in self.taps:  # before the first game: its first step is shown too
            ready = t.wait_ready()
            if ready.get("url"):
                log.info("%s: %s", t.name, ready["url"])
        meta = self.meta or {"scenario": None, "manifest": _manifest(self.info)}
        for t in self.taps:
            t.meta({"config": asdict(c), "scenario": meta.get("scenario")}, meta.get("manifest"))
        per_game, lat, traj = [], [], []
        steps_total, play_s, fault_s, cpu_s = 0, 0.0, 0.0, 0.0
        max_steps = c.max_steps
        for g, index in enumerate(indices):
            state = initial_states(c.n, c.seed, [index])
            self.game, self.game_step = g, 0
            # The links key a message by (game index, step), so agents learn which tick is the game's first.
            self.game_start = [self.tick + 1, index]
            self._ctl("start", game=g, index=index, n=c.n, tick=self.tick + 1)
            log.info("game %d (index %d) starts at tick %d", g, index, self.tick + 1)
            for t in self.taps:
                t.event({"event": "game_start", "game": g, "index": index}, self.tick + 1)
            self._wait_start(g)
            self.rt_next = None
            frames = [self._frame(state)] if c.record else None
            t0, c0 = time.monotonic(), time.process_time()
            steps = 0
            while steps < max_steps and not state.done[0]:
                self.game_step = steps
                if self.on_step is not None:
                    tf = time.monotonic()
                    self.on_step(self, g, steps)
                    fault_s += time.monotonic() - tf  # restarts may wait for an agent: not play time
                if self.need_state:
                    self.publish_state()
                lat.append(self._tick(state, pubs))
                steps += 1
                if c.record:
                    frames.append(self._frame(state))
            play_s += time.monotonic() - t0
            cpu_s += time.process_time() - c0
            steps_total += steps
            per_game.append({"index": index, "policy": int(state.captures[0]), "breaches": int(state.breaches[0]),
                             "steps": steps})
            for t in self.taps:
                t.final(self.tick, g, index, steps, state.phi[0], state.d_alive[0], state.p[0],
                               state.i_alive[0], {k: per_game[-1][k] for k in ("policy", "breaches", "steps")})
            if c.record:
                traj.append(frames)
            self._ctl("end", game=g)
            if self.progress is not None:
                self.progress(g + 1, c.games)
        self._collect_reports()
        self.over = True
        if c.shutdown:
            self._ctl("shutdown")
        expert = rollout(c.n, c.seed, indices=indices, policy="expert", max_time=c.max_steps * DT).captures
        for pg, e in zip(per_game, expert, strict=True):
            pg["expert"] = int(e)
        for t in self.taps:
            t.event({"event": "run_end", "per_game": per_game}, self.tick)
        out = self._results(per_game, lat, steps_total, play_s - fault_s, startup_s)
        out["fault_wait_s"] = round(fault_s, 3)
        # cpu_s is the hosting process's: count each process once (agents in one container share it)
        per_proc: dict[str, tuple[float, float]] = {}
        for i, r in [*self.reports.items(), *((r["agent"], r) for r in self.earlier)]:
            p = str(r.get("process", f"agent {i}"))
            cpu, model = per_proc.get(p, (0.0, 0.0))
            per_proc[p] = (max(cpu, _num(r.get("cpu_s"))), max(model, _num(r.get("model_cpu_s"))))
        agents_cpu = sum(c for c, _ in per_proc.values())
        model_cpu = sum(m for _, m in per_proc.values())
        # CPU time per step of the simulator process and of all agents: other load on the machine moves it far
        # less than steps/s
        out["cpu_ms_per_step"] = {"simulator": 1000 * cpu_s / max(steps_total, 1),
                                  "agents": 1000 * agents_cpu / max(steps_total, 1),
                                  "agents_model": 1000 * model_cpu / max(steps_total, 1)}  # psi and mu's part
        if c.record:
            out["traj"] = _stack(traj)
        return out

    def _wait_start(self, g: int, timeout: float = 2.0) -> None:
        """Every live, synced agent acknowledges the game start once it listens to msg/* again (a consumed
        defender stops listening until the next game), so no first-step message is missed."""
        with self.cv:
            ok = self.cv.wait_for(lambda: all(self.game_ack.get(i) == g for i in self.alive
                                              if self.synced.get(i) == self.run_id), timeout=timeout)
        if not ok:
            log.warning("game %d: not every agent acknowledged the start within %.1f s", g, timeout)

    def _frame(self, state) -> tuple:
        return (state.phi[0].copy(), state.d_alive[0].copy(), state.p[0].copy(), state.i_alive[0].copy())

    def _tick(self, state, pubs) -> float:
        """Publish observations, gather actions, step. Returns the step latency (s)."""
        c = self.cfg
        ob = observe(state.phi, state.d_alive, state.p, state.i_alive, c.fov)
        in_play = np.flatnonzero(state.d_alive[0])
        roster = wire.mask(in_play)
        own = ob.own[0].astype("<f4")
        intr = ob.intr[0].astype("<f4")
        team = state.phi[0].astype("<f4").tobytes()  # for the agents' emulated radio, never their policy
        seen = ob.intr_mask[0]
        with self.cv:
            self.tick += 1
            self.acts = {}
            self.awaited = set(in_play.tolist()) & self.alive
        tick = self.tick
        if c.mode == "realtime":  # a fixed schedule: tick k goes out at start + k / rate, whatever the agents do
            period, now = 1.0 / c.rate_hz, time.monotonic()
            if self.rt_next is None or now > self.rt_next + period:
                self.rt_next = now  # first tick of a game, or too far behind: start the schedule again
            elif now < self.rt_next:
                time.sleep(self.rt_next - now)
        for t in self.taps:  # stamped now: in realtime, when the tick goes out
            t.tick(tick, self.game, self.game_start[1], self.game_step, state.phi[0], state.d_alive[0],
                          state.p[0], state.i_alive[0])
        t0 = time.monotonic()
        if self.standin is not None:
            for i in in_play:
                self.standin.publish(i, tick, own[i], intr[i][seen[i]])
        else:
            for i in in_play:
                pubs[i].put(wire.pack_obs(tick, self.game, True, roster, self.ctl_seq, own[i].tobytes(),
                                          intr[i][seen[i]].tobytes(), team))
        if c.mode == "lockstep":
            end = t0 + c.act_deadline_ms / 1000.0
            with self.cv:
                self.cv.wait_for(lambda: len(self.acts) >= len(self.awaited), timeout=end - t0)
                latency = time.monotonic() - t0
        else:
            self.rt_next += period
            with self.cv:
                self.cv.wait_for(lambda: len(self.acts) >= len(self.awaited), timeout=self.rt_next - t0)
                latency = time.monotonic() - t0
        with self.cv:  # the counters and events are shared with the callbacks: updated under this one lock
            acts = dict(self.acts)
            missing = self.awaited - set(acts)
            self.awaited_total += len(self.awaited)
            self.awaited = set()
            if missing:
                self.drops["missing_act"] += len(missing)
                self.missing.update(missing)
                if len(self.events) < 200:
                    self.events.append({"event": "no_action", "agents": sorted(missing), "tick": tick,
                                        "game": self.game, "step": self.game_step})
        if missing:
            log.debug("tick %d: no action from %s (hold)", tick, sorted(missing))
        a = np.zeros((1, c.n), np.int64)
        for i, v in acts.items():
            a[0, i] = v
        before = state.d_alive[0].copy()
        i_before, caps, brs = state.i_alive[0].copy(), int(state.captures[0]), int(state.breaches[0])
        step(state, a)
        out = np.flatnonzero(before & ~state.d_alive[0])
        if out.size:
            seq = self._ctl("out", ids=out.tolist(), tick=tick)
            if self.standin is not None and c.mode == "lockstep":
                self._wait_out_acks(seq)
        for t in self.taps:
            t.stepped(tick, acts, sorted(missing), out.tolist(),
                             np.flatnonzero(i_before & ~state.i_alive[0]).tolist(), int(state.captures[0]) - caps,
                             int(state.breaches[0]) - brs, self.game, self.game_step, before)
        return latency

    def _wait_out_acks(self, seq: int) -> None:
        """ROS lockstep: a ROS observation carries no roster, so every live agent must know who is out before the
        next tick's poses go out (on another transport than the ctl, they could overtake it)."""
        with self.cv:
            ok = self.cv.wait_for(lambda: all(self.out_ack.get(i, -1) >= seq for i in self.alive
                                              if self.synced.get(i) == self.run_id),
                                  timeout=self.cfg.act_deadline_ms / 1000.0)
        if not ok:
            log.warning("tick %d: not every agent acknowledged ctl out %d in time", self.tick, seq)

    def _collect_reports(self, timeout: float = 2.0) -> None:
        """Agents answer each ctl end with their counters so far; wait for every live agent's answer to the
        last one (an agent killed earlier keeps its last report)."""
        with self.cv:
            ok = self.cv.wait_for(lambda: all(self.reports.get(i, {}).get("game") == self.game for i in self.alive
                                              if self.synced.get(i) == self.run_id), timeout=timeout)
        if not ok:
            log.warning("not every agent reported its counters for the last game within %.1f s", timeout)

    def _results(self, per_game, lat, steps_total, play_s, startup_s) -> dict:
        c = self.cfg
        reps = self.reports
        tot = Counter()
        with self.cv:  # a late action may still be counted on zenoh's thread
            drops = Counter(self.drops)
        for r in [*reps.values(), *self.earlier]:
            for key in ("sent", "sent_bytes", "delivered", "link_offered", "link_dropped", "link_duplicated"):
                tot[key] += int(r.get(key, 0))
            tot["link_expected_drops"] += float(r.get("link_expected_drops", 0.0))
            drops.update({k: int(v) for k, v in r.get("drops", {}).items()})
        bins = np.zeros((2, BINS), np.int64)  # expected, delivered teammate messages by distance
        for r in [*reps.values(), *self.earlier]:
            rb = r.get("radio_bins")
            if isinstance(rb, dict):
                for j, key in enumerate(("expected", "delivered")):
                    v = rb.get(key)
                    if isinstance(v, list) and len(v) == BINS and all(type(x) is int for x in v):
                        bins[j] += np.asarray(v)
        infos = list(self.info.values())
        models = sorted({str(i.get("model")) for i in infos})
        widths = sorted({int(i.get("width", -1)) for i in infos})
        fovs = sorted({int(i.get("fov", -1)) for i in infos})
        if fovs and fovs != [c.fov]:
            log.warning("agents' models were trained with fov %s but the simulator observes with fov %d", fovs, c.fov)
        lat_ms = np.asarray(lat) * 1000.0 if lat else np.zeros(1)
        offered = tot["link_offered"]
        malformed_reasons = ("malformed", "oversized", "width", "unknown_id", "own_id")
        missed = sum(self.missing.values())
        width = widths[0] if len(widths) == 1 else widths
        return {
            "model": models[0] if len(models) == 1 else models,
            "fov": c.fov,
            "width": width,
            "drop": float(self.cfg.link.get("drop", 0.0)),
            "seed": c.seed,
            "team": c.team,
            "mode": c.mode,
            "rate_hz": c.rate_hz if c.mode == "realtime" else None,
            "tick_ms": c.tick_ms,
            "max_age": played_age(c, self.link, self.links),  # as played: auto resolved
            "results": [size_entry(c.n, per_game)],
            "steps": steps_total,
            "steps_per_s": steps_total / play_s if play_s > 0 else None,
            "p50_ms": float(np.percentile(lat_ms, 50)),
            "p99_ms": float(np.percentile(lat_ms, 99)),
            "startup_s": startup_s,
            "msgs_sent": tot["sent"],
            "msgs_delivered": tot["delivered"],
            "bytes_per_msg": tot["sent_bytes"] / tot["sent"] if tot["sent"] else None,
            "malformed": sum(drops[r] for r in malformed_reasons),
            "drops": dict(sorted(drops.items())),
            "missing_acts": {str(i): n for i, n in sorted(self.missing.items())},
            # the share of awaited actions that missed their tick: above MISSED_WARN, a run measures compute
            "missed_action_share": missed / self.awaited_total if self.awaited_total else 0.0,
            "warnings": _warnings(c.mode, missed, self.awaited_total),
            "link": {
                "configured": self.cfg.link, "rules": self.cfg.links,
                "offered": offered, "dropped": tot["link_dropped"], "duplicated": tot["link_duplicated"],
                "configured_drop_rate": tot["link_expected_drops"] / offered if offered else None,
                "measured_drop_rate": tot["link_dropped"] / offered if offered else None,
            },
            "radio": {
                "configured": c.radio or None,
                # every teammate message an agent awaited, and how many it read, by chord distance (game units)
                "by_distance": [{"d": [round(k * BIN, 3), round((k + 1) * BIN, 3)], "expected": int(bins[0, k]),
                                 "delivered": int(bins[1, k]),
                                 "fraction": float(bins[1, k] / bins[0, k]) if bins[0, k] else None}
                                for k in range(BINS)],
            },
            "faults": self.faults,
            "events": self.events,
            "agents": {str(i): reps[i] for i in sorted(reps)},
            # a restarted agent's earlier process: its last report (the totals above include it)
            "earlier_agents": self.earlier,
            "processes": _processes(self.info, reps),
        }


def _warnings(mode: str, missed: int, awaited: int) -> list[str]:
    """What the report must say about the run's own trustworthiness."""
    if not awaited or missed / awaited <= MISSED_WARN:
        return []
    why = ("the machine did not keep up with rate_hz, so the captures measure missed compute as much as "
           "the links; lower --rate or use lockstep" if mode == "realtime" else
           "agents missed act_deadline_ms; the captures measure that as much as the links")
    return [f"{100 * missed / awaited:.1f} % of actions missed their tick ({missed} of {awaited}): {why}"]


def _manifest(info: dict[int, dict]) -> dict | None:
    """The manifest of the model the agents said they run, when this machine can read it; else their facts."""
    facts = next(iter(info.values()), None)
    if facts is None:
        return None
    try:
        return json.loads((Path(str(facts.get("model"))) / "manifest.json").read_text())
    except (OSError, ValueError):
        return {k: facts.get(k) for k in ("model", "width", "fov")}


def _processes(info: dict[int, dict], reports: dict[int, dict]) -> dict[str, list[int]]:
    """Which process hosts which agents, as they said in their statuses and reports (latest wins)."""
    where = {i: str(r["process"]) for d in (info, reports) for i, r in d.items() if "process" in r}
    out: dict[str, list[int]] = {}
    for i in sorted(where):
        out.setdefault(where[i], []).append(i)
    return out


def _stack(games: list[list[tuple]]) -> dict:
    """Per-game frame lists -> phi (T+1, G, N), d_alive, p (T+1, G, M, 2), i_alive; short games hold
    their last frame."""
    T = max(len(f) for f in games)
    out = {}
    for j, name in enumerate(("phi", "d_alive", "p", "i_alive")):
        cols = [np.stack([fr[j] for fr in f] + [f[-1][j]] * (T - len(f))) for f in games]
        out[name] = np.stack(cols, 1)
    return out


def _num(x) -> float:
    """A CPU figure from an agent's report (wire data): a finite number >= 0, else 0."""
    return float(x) if type(x) in (int, float) and 0.0 <= x < float("inf") else 0.0
