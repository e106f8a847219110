"""An agent process: `agentnet run --id 3`, or a container that hosts several defenders, `--id 0-4`.

Like a ROS 2 component container, one process hosts K defenders (agentnet/agent.py) that are each,
on the wire and in every report, the agent it would be alone: its own liveliness token alive/<id>,
its own msg/<id> and act/<id> publishers and obs/<id> subscriber, its own inbound emulated links
with the same seeded draws, its own counters and end-of-game report. Only the `process` field of
its status and reports says which process hosts it.

What the agents share is the process: one model, one Zenoh session, one lock and these threads.
- Zenoh's thread runs the obs, ctl and liveliness callbacks (indirect=False): decode, hand to the
  agents, wake the main thread when there is work.
- A thread of its own drains teammates' messages from a Zenoh channel: each message is decoded
  once and offered to every hosted agent that listens, through that agent's link from the sender.
- The main thread runs psi once for every hosted agent that has its observation (it waits, a few
  ms at most, until all the hosted agents in play have theirs), and mu once for every agent whose
  messages are in, then publishes. A hosted teammate's message is handed over in-process (its
  receiver's link still decides its fate); only remote teammates need the wire for it.
A thread that dies of an unexpected exception (a callback, the message thread, the main loop) logs its name and
the exception and ends the process with CRASH_EXIT: the simulator sees the agents leave and the launcher's report
shows the exit code, rather than a deaf process that still looks alive. Bad wire data is no such exception: it is
dropped and counted where it is decoded.
One session per container, not one per hosted agent: the router then fans a message out once per
process, not once per agent, and the process wakes once per delivery batch, not K times.
With robot I/O on ROS 2 (`--io ros2`, agentnet/ros_io.py) each hosted agent's observation comes from its
robot's pose and detections topics instead of obs/<id>, and its action goes out as the robot's cmd; teammates'
messages, ctl, liveliness, statuses and reports stay on Zenoh.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time

import numpy as np
import torch
import zenoh

from agentnet import wire
from agentnet.agent import MODEL_CPU, Agent
from agentnet.batch import msg_batch, obs_batch
from agentnet.forkserver import name_thread
from agentnet.link import LinkSpec
from agentnet.model import Model
from agentnet.zconf import ZenohOptions, effective_mode, open_session
from sim.radio import RadioSpec

log = logging.getLogger("agentnet.agent")
BLOCK = zenoh.CongestionControl.BLOCK  # never drop silently under load: losses are the link emulation's job
POLL_S = 0.5  # the main loop wakes at least this often (signals, parent check)
# The simulator puts a tick's observations back to back; psi waits this long at most for the hosted
# agents in play to have theirs, so it runs once for all of them (only a lost observation makes it wait).
GATHER_S = 0.01
INF = float("inf")
# The exit code of a container one of whose threads died of an unexpected exception (EX_SOFTWARE): the launcher's
# report shows it under agent_exit_codes, and the simulator sees the agents' liveliness tokens go.
CRASH_EXIT = 70


def id_list(ids: list[int]) -> str:
    """0,1,2,3,7 -> '0-3,7' (for logs)."""
    out, run = [], []
    for i in sorted(ids) + [None]:
        if run and (i is None or i != run[-1] + 1):
            out.append(str(run[0]) if len(run) == 1 else f"{run[0]}-{run[-1]}")
            run = []
        if i is not None:
            run.append(i)
    return ",".join(out)


class Container:
    def __init__(self, ids: list[int], model: Model, team: str = "default", zopts: ZenohOptions | None = None,
                 link: LinkSpec | None = None, seed: int = 0, parent_pid: int | None = None,
                 radio: RadioSpec | None = None, ros=None):
        if not ids or len(set(ids)) != len(ids):
            raise ValueError(f"a container hosts one or more distinct agent ids, got {ids}")
        self.model = model
        self.width = model.width
        self.keys = wire.Keys(team)
        self.key_ids: dict[str, int] = {}  # msg/<id> key -> id, for the keys seen so far
        self.zopts = zopts or ZenohOptions()
        self.parent_pid = parent_pid
        self.process = f"{socket.gethostname()}:{os.getpid()}"
        facts = {"model": str(model.path), "width": self.width, "fov": model.fov, "pid": os.getpid(),
                 "process": self.process}
        unsubscribe_out = effective_mode(self.zopts) == "client"
        self.agents = [Agent(i, self.width, link, seed, facts, unsubscribe_out, radio) for i in sorted(ids)]
        self.by_id = {a.id: a for a in self.agents}
        self.ros_spec = ros  # agentnet.ros_io.RosSpec: robot I/O through ROS 2
        self.ros = None  # its AgentRos, while the process runs
        for a in self.agents:
            a.via_ros = ros is not None
        self.lock = threading.Lock()  # guards the agents and the state below; never held across a zenoh call
        self.wake = threading.Event()
        self.sleep_until = 0.0
        self.stop = False
        self.gather_until = INF
        self.msgs = None  # the msg/* subscriber, while any hosted agent listens
        self.msgs_closing: threading.Event | None = None  # set before self.msgs is undeclared: its pump may end
        self.subscribed = False
        self.exit = os._exit  # how a dead thread ends the process (a test replaces it)
        self.dying = threading.Lock()

    @property
    def label(self) -> str:
        return f"agent {self.agents[0].id}" if len(self.agents) == 1 else f"agents {id_list(list(self.by_id))}"

    # Threads that die --------------------------------------------------------------------------------------

    def _die(self, thread: str, e: BaseException) -> None:
        """A thread of this process died of an unexpected exception: say which and why, and exit at once with
        CRASH_EXIT. A process that lives on without its pump, its callbacks or its loop is a deaf agent that
        the simulator and the launcher's report would still count as up; an exit is a crash they both see.
        Bad wire data never gets here: it is dropped and counted where it is decoded."""
        if not self.dying.acquire(blocking=False):
            return  # another thread is already taking the process down
        log.critical("%s: thread %r died: %s: %s; exiting with code %d", self.label, thread, type(e).__name__, e,
                     CRASH_EXIT, exc_info=e)
        for h in logging.getLogger().handlers + log.handlers:
            try:
                h.flush()
            except Exception:  # the exit must happen whatever the log does
                pass
        self.exit(CRASH_EXIT)

    def _guarded(self, thread: str, fn):
        """fn, run on another thread (zenoh's callbacks): any exception out of it ends the process (_die)."""
        def run(*args):
            try:
                fn(*args)
            except BaseException as e:  # every death is loud
                self._die(thread, e)
        return run

    # Zenoh side (callbacks and the message thread) ------------------------------------------------------

    def _wake_if_due(self) -> None:
        if (self.stop or any(a.due() for a in self.agents) or self._obs_ready(time.monotonic())
                or any(a.want_msgs for a in self.agents) != self.subscribed or self._next_timer() < self.sleep_until):
            self.wake.set()

    def _on_obs(self, a: Agent, s: zenoh.Sample) -> None:
        payload = s.payload.to_bytes()
        with self.lock:
            a.observe(payload)
            self._wake_if_due()

    def _on_ctl(self, s: zenoh.Sample) -> None:
        payload = s.payload.to_bytes()
        with self.lock:
            try:
                m = wire.unpack_ctl(payload)
            except wire.WireError as e:
                for a in self.agents:
                    a.drop(e.reason, "ctl")
                return
            for a in self.agents:
                a.ctl(m)
            self._wake_if_due()

    def _on_alive(self, s: zenoh.Sample) -> None:
        key, up = str(s.key_expr), s.kind == zenoh.SampleKind.PUT
        with self.lock:
            for a in self.agents:
                a.alive(key, up)
            self._wake_if_due()

    def _subscribe_msgs(self, z: zenoh.Session):
        """Teammates' messages come through a zenoh channel, drained by a thread of their own: zenoh's network
        thread never waits for the GIL, and one wake-up takes every message that has arrived. REMOTE: the
        hosted agents' own messages are handed over in-process."""
        sub = z.declare_subscriber(self.keys.msg("*"), zenoh.handlers.FifoChannel(1024),
                                   allowed_origin=zenoh.Locality.REMOTE)
        self.msgs_closing = closing = threading.Event()
        threading.Thread(target=self._pump, args=(sub.handler, closing), daemon=True, name="msgs").start()
        return sub

    def _unsubscribe_msgs(self) -> None:
        self.msgs_closing.set()  # first: the pump's ZError that follows is the end, not a death
        self.msgs.undeclare()
        self.msgs = None

    def _pump(self, handler, closing: threading.Event) -> None:
        name_thread("msgs")  # its CPU apart from the main thread's in top -H and benchmarks/profile_agent.py
        try:
            while True:
                batch = [handler.recv()]
                while (s := handler.try_recv()) is not None:
                    batch.append(s)
                now = time.monotonic()
                with self.lock:
                    for s in batch:
                        self._msg(str(s.key_expr), s.payload.to_bytes(), now)
                    self._wake_if_due()
        except zenoh.ZError as e:
            if not closing.is_set():  # the channel closed under a subscriber still in use: deaf from now on
                self._die("msgs", e)
        except BaseException as e:  # every death is loud
            self._die("msgs", e)

    def _msg(self, key: str, payload: bytes, arrived: float) -> None:
        """A message from another process: decoded once, offered to every hosted agent that listens."""
        hearing = [a for a in self.agents if a.want_msgs]
        if not hearing:
            return
        try:
            s = self.key_ids.get(key)
            if s is None:
                s = wire.parse_id(key)
                if len(self.key_ids) < wire.MAX_AGENTS:  # the team's keys, parsed once; a bad key is never kept
                    self.key_ids[key] = s
            tick, m = wire.unpack_msg(payload, self.width)
        except wire.WireError as e:
            for a in hearing:
                a.drop(e.reason, f"msg on {key}")
            return
        for a in hearing:
            a.offer(s, tick, m, arrived)

    def _signal(self, signum, frame) -> None:
        # Only a flag: the handler runs on the main thread, which may be inside wake.wait() holding the event's
        # lock, so wake.set() here can deadlock. The loop wakes at least every POLL_S and sees it.
        self.stop = True

    # Observations, gathered ---------------------------------------------------------------------------

    def _obs_ready(self, now: float) -> bool:
        """Observations to take: every hosted agent in play has its observation of the newest tick, or the
        gathering time is up."""
        pending = [a.next_obs for a in self.agents if a.next_obs is not None]
        if not pending:
            return False
        if self.gather_until == INF:
            self.gather_until = now + GATHER_S
        if now >= self.gather_until:
            return True
        newest = max(pending, key=lambda o: o.tick)
        return all(a.has_tick(newest.tick) for a in self.agents if newest.roster >> a.id & 1)

    def _next_timer(self) -> float:
        t = min(a.next_timer() for a in self.agents)
        if self.ros is not None:
            t = min(t, self.ros.next_timer())
        return min(t, self.gather_until) if any(a.next_obs is not None for a in self.agents) else t

    # The process -----------------------------------------------------------------------------------------

    def run(self) -> int:
        torch.set_num_threads(1)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._signal)
        k = self.keys
        t0 = time.monotonic()
        with open_session(self.zopts) as z:
            cb = zenoh.handlers.Callback
            self.z = z
            self.msgs = self._subscribe_msgs(z)
            self.subscribed = True
            on_obs = self._guarded("obs callback", self._on_obs)
            subs = [] if self.ros_spec is not None else [
                z.declare_subscriber(k.obs(a.id), cb(lambda s, a=a: on_obs(a, s), indirect=False))
                for a in self.agents]
            subs += [z.declare_subscriber(k.ctl, cb(self._guarded("ctl callback", self._on_ctl), indirect=False)),
                     z.liveliness().declare_subscriber(
                         k.alive("*"), cb(self._guarded("liveliness callback", self._on_alive), indirect=False),
                         history=True)]
            # Messages are not express, so the router may batch them; actions are (the simulator waits on them).
            pubs = {a.id: {"msg": z.declare_publisher(k.msg(a.id), congestion_control=BLOCK),
                           "act": z.declare_publisher(k.act(a.id), express=True, congestion_control=BLOCK)}
                    for a in self.agents}
            self._warm_up()  # before the liveliness tokens: the first game's first tick must not pay for it
            if self.ros_spec is not None:  # before them too: the simulator waits for the topics once it sees us
                from agentnet.ros_io import AgentRos

                try:
                    self.ros = AgentRos(self.agents, self.ros_spec, self.lock, self._wake_if_due, self._die)
                except BaseException as e:  # loud, and before the message thread dies of the session's close
                    self._die("ros start", e)
                    return CRASH_EXIT
            tokens = [z.liveliness().declare_token(k.alive(a.id)) for a in self.agents]
            log.info("%s up in %.2fs: team %s, model %s (width %d, fov %d), zid %s, process %s", self.label,
                     time.monotonic() - t0, k.team, self.model.path, self.width, self.model.fov, z.zid(),
                     self.process)
            with self.lock:
                for a in self.agents:
                    a.status()
            try:
                with torch.inference_mode():
                    self._loop(pubs)
            except BaseException as e:  # psi, mu, timers, publishing: the main thread died
                self._die("main", e)
                return CRASH_EXIT  # only where self.exit returns (a test)
            finally:
                if self.msgs_closing is not None:
                    self.msgs_closing.set()
                for t in tokens:
                    t.undeclare()
                for s in subs + ([self.msgs] if self.msgs is not None else []):
                    s.undeclare()
                if self.ros is not None:
                    self.ros.close()
        for a in self.agents:
            a.summary()
        return 0

    def _warm_up(self) -> None:
        """A few psi and mu calls at playing shapes: TorchScript's first calls (it profiles, then optimizes) took
        longer than a 100 ms tick, so every agent missed the first tick of a realtime run."""
        K, w = len(self.agents), self.width
        with torch.inference_mode():
            for m in (1, 3, 8):
                own, intr, seen = obs_batch([(np.array([1.0, 0.0], np.float32), np.full((m, 2), 2.0, np.float32))] * K)
                if self.model.relay:
                    said = self.model.psi(own, intr, seen, *msg_batch([[bytes(w)] * 4] * K, w))
                else:
                    said = self.model.psi(own, intr, seen)
                self.model.mu(own, intr, seen, *msg_batch([[bytes(said[0].tolist())] * 4] * K, w))

    def _loop(self, pubs: dict) -> None:
        next_poll = time.monotonic() + POLL_S
        while not self.stop:
            with self.lock:
                now = time.monotonic()
                for a in self.agents:
                    a.timers(now)
                if self.ros is not None:
                    self.ros.timers(now)
                if self._obs_ready(now):
                    self._take_observations(now)
                self._act()
                # Messages first: remote teammates wait on them, the simulator waits on the actions after them.
                out = sorted(((a.id, kind, payload) for a in self.agents for kind, payload in a.outbox),
                             key=lambda x: x[1] != "msg")
                acks = [(a, a.start_ack) for a in self.agents if a.start_ack is not None]
                cmds = []
                for a in self.agents:
                    a.outbox = []
                    a.start_ack = None
                    for tick, action, own in a.cmds:
                        self.ros.acted(a.id, tick, action, own)
                    a.cmds = []
                if self.ros is not None:
                    cmds, self.ros.cmds = self.ros.cmds, []
                want = any(a.want_msgs for a in self.agents)
                self.stop = self.stop or any(a.shutdown for a in self.agents)
                self.sleep_until = min(next_poll, self._next_timer())
                self.wake.clear()
            if cmds:  # the robots' commands first: in lockstep the simulator waits on them
                self.ros.publish(cmds)
            for i, kind, payload in out:
                pubs[i][kind].put(payload)
            if want != (self.msgs is not None):
                self._resubscribe(want)
            if acks:  # after the subscription: the router has it before the simulator sees these
                with self.lock:
                    payloads = [(a.id, a.start_ack_payload(g)) for a, g in acks]
                for i, payload in payloads:
                    pubs[i]["act"].put(payload)
            if not out and not cmds:
                self.wake.wait(max(self.sleep_until - time.monotonic(), 0.0))
            if time.monotonic() >= next_poll:
                next_poll = time.monotonic() + POLL_S
                if self.parent_pid is not None and os.getppid() != self.parent_pid:
                    log.warning("%s: parent %d is gone, exiting", self.label, self.parent_pid)
                    self.stop = True

    def _resubscribe(self, want: bool) -> None:
        """When no hosted defender is in play the process stops hearing msg/* until the next game: fewer
        deliveries on a busy host."""
        if want:
            self.msgs = self._subscribe_msgs(self.z)
        else:
            self._unsubscribe_msgs()
        with self.lock:
            self.subscribed = want

    def _take_observations(self, now: float) -> None:
        """Start the tick of every agent with an observation; psi once for those that play it."""
        t0 = time.perf_counter()
        players = []
        for a in self.agents:
            if a.next_obs is not None:
                o, a.next_obs = a.next_obs, None
                if a.take_obs(o, now):
                    players.append(a)
        self.gather_until = INF
        if players and self.width:
            own, intr, seen = obs_batch([a.obs for a in players])
            heard = msg_batch([a.heard_before() for a in players], self.width) if self.model.relay else ()
            c = time.thread_time()
            said = self.model.psi(own, intr, seen, *heard).numpy()  # a relay's psi also reads the tick before's
            MODEL_CPU[0] += time.thread_time() - c
            for a, m in zip(players, said, strict=True):
                a.said(m.tobytes(), now)
            # Hosted teammates hear these now, each through its own link from the sender, as if over the wire.
            for s in players:
                for r in self.agents:
                    if r is not s and r.want_msgs:
                        r.offer(s.id, s.tick, s.own_msg, now)
        dt = time.perf_counter() - t0
        for a in players:
            a.tick_times.append(dt)

    def _act(self) -> None:
        """mu once for every agent whose messages are in (or whose deadline passed)."""
        ready = [a for a in self.agents if a.ready(time.monotonic())]
        if not ready:
            return
        t0 = time.perf_counter()
        own, intr, seen = obs_batch([a.obs for a in ready])
        msgs, mmask = msg_batch([a.heard() for a in ready], self.width)
        c = time.thread_time()
        actions = self.model.mu(own, intr, seen, msgs, mmask).numpy()
        MODEL_CPU[0] += time.thread_time() - c
        dt = time.perf_counter() - t0
        for a, action in zip(ready, np.asarray(actions).tolist(), strict=True):
            a.act(int(action))
            a.tick_times[-1] += dt
