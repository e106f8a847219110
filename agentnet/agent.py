"""One defender's daemon: `agentnet run --id I --model DIR` (DESIGN.md section 6).

Per tick: take obs/<id>, publish psi's w-byte message on msg/<id>, gather the step's messages of
the teammates in play that liveliness says are alive until the comm deadline, run mu on what
arrived (own message included) and publish the action on act/<id>.

Threads. Teammates' messages arrive through a zenoh channel drained by a thread of its own; the
observation, ctl and liveliness callbacks run on zenoh's thread (indirect=False). Both decode, run
the link emulation and file what arrived under one lock, and wake the main thread only when there
is work: an observation to take, the last awaited message in, an earlier timer. The main thread
runs psi and mu (under the lock, which is never held across a put) and publishes. So a step costs
about two main-thread wake-ups, not one per message.

Emulated links (agentnet.link) act where a message arrives. In lockstep, a message the link drops
(or delays past the deadline) ends the wait for it at once: the outcome is what a real loss gives at
the deadline, without sitting the deadline out.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import os
import signal
import threading
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np
import torch
import zenoh

from agentnet import wire
from agentnet.link import Inbound, LinkSpec, check_rules
from agentnet.model import Model
from agentnet.zconf import ZenohOptions, effective_mode, open_session

log = logging.getLogger("agentnet.agent")
BLOCK = zenoh.CongestionControl.BLOCK  # never drop silently under load: losses are the link emulation's job
CTL_WAIT_S = 1.0  # how long an observation may wait for the ctl snapshot it names
POLL_S = 0.5  # the main loop wakes at least this often (signals, parent check)


@dataclass
class Protocol:
    """Step-protocol settings, sent by the simulator in each ctl state snapshot."""

    mode: str = "lockstep"
    comm_deadline_s: float = 0.5
    max_age: int = 0  # realtime: use a teammate's message up to this many ticks old


class Agent:
    def __init__(self, agent_id: int, model: Model, team: str = "default", zopts: ZenohOptions | None = None,
                 link: LinkSpec | None = None, seed: int = 0, parent_pid: int | None = None):
        if not 0 <= agent_id < wire.MAX_AGENTS:
            raise ValueError(f"agent id must be in 0..{wire.MAX_AGENTS - 1}, got {agent_id}")
        self.id = agent_id
        self.model = model
        self.width = model.width
        self.keys = wire.Keys(team)
        self.zopts = zopts or ZenohOptions()
        self.cli_link = (link or LinkSpec()).validate("--link")
        self.parent_pid = parent_pid
        self.lock = threading.Lock()  # guards the state below; never held across a zenoh call
        self.wake = threading.Event()
        self.sleep_until = 0.0
        self.stop = False
        self.proto = Protocol()
        self.inbound = Inbound(agent_id, seed, self.cli_link)
        self.live: set[int] = set()  # teammates whose liveliness token is up
        self.state_seq = -1
        self.run_id = None
        self.totals: Counter = Counter()  # every drop, for the exit summary
        self.outbox: list[tuple[str, bytes]] = []  # ("msg" | "act", payload), published by the main thread
        self.msgs = None  # the msg/* subscriber, while this defender is in play
        self.subscribed = False
        # Through a router, a re-declared subscriber is in place before the simulator sees the game-start
        # acknowledgement that follows it; between peers it would race the teammates' first messages.
        self.unsubscribe_out = effective_mode(self.zopts) == "client"
        self._new_run()

    def _new_run(self) -> None:
        """Ticks and counters start again with each simulator run."""
        self.drops: Counter = Counter()
        self.sent = self.sent_bytes = self.delivered = self.acted = 0
        self.tick_times: list[float] = []
        self.cpu0: float | None = None  # process CPU time at the run's first observation
        self.last_tick = self.game = -1
        self.box: dict[int, dict[int, bytes]] = {}  # sender -> tick -> message
        self.pending: list = []  # heap of (due, n, sender, tick, message): delayed copies
        self.order = itertools.count()  # n: ties in the heap go in arrival order
        self.lost: dict[int, set[int]] = {}  # tick -> senders whose message the link dropped or made late
        self.held_obs: tuple | None = None  # (give up at, obs) waiting for the ctl snapshot it names
        self.next_obs: wire.Obs | None = None  # an observation for the main thread to take
        self.want_msgs = True  # a consumed defender unsubscribes from msg/* until the next game
        self.start_ack: int | None = None  # a game start to acknowledge (once subscribed)
        self._idle()

    def _idle(self) -> None:
        self.tick = -1
        self.obs = None  # (own, intr, seen) of the tick being played, until its action is out
        self.expected: set[int] = set()  # teammates whose message this tick counts
        self.waiting: set[int] = set()  # ... of which nothing has arrived or been lost yet
        self.deadline = 0.0
        self.own_msg = b""

    # Zenoh side -----------------------------------------------------------------------------------------

    def _event(self, fn, *args) -> None:
        with self.lock:
            fn(*args)
            self._wake_if_due()

    def _on_obs(self, s: zenoh.Sample) -> None:
        self._event(self._obs, s.payload.to_bytes())

    def _subscribe_msgs(self, z: zenoh.Session):
        """Teammates' messages come through a zenoh channel, drained by a thread of their own: zenoh's network
        thread never waits for the GIL, and one wake-up takes every message that has arrived."""
        sub = z.declare_subscriber(self.keys.msg("*"), zenoh.handlers.FifoChannel(1024),
                                   allowed_origin=zenoh.Locality.REMOTE)
        threading.Thread(target=self._pump, args=(sub.handler,), daemon=True, name="msgs").start()
        return sub

    def _pump(self, handler) -> None:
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
        except zenoh.ZError:  # undeclared: the channel is closed
            pass

    def _wake_if_due(self) -> None:
        if (self.next_obs is not None or self.outbox or self.stop or (self.obs is not None and not self.waiting)
                or self.start_ack is not None or self.want_msgs != self.subscribed
                or self._next_timer() < self.sleep_until):
            self.wake.set()

    def _on_ctl(self, s: zenoh.Sample) -> None:
        self._event(self._ctl, s.payload.to_bytes())

    def _on_alive(self, s: zenoh.Sample) -> None:
        self._event(self._alive, str(s.key_expr), s.kind == zenoh.SampleKind.PUT)

    def _signal(self, signum, frame) -> None:
        # Only a flag: the handler runs on the main thread, which may be inside wake.wait() holding the event's
        # lock, so wake.set() here can deadlock. The loop wakes at least every POLL_S and sees it.
        self.stop = True

    # The daemon ------------------------------------------------------------------------------------------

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
            subs = [
                z.declare_subscriber(k.obs(self.id), cb(self._on_obs, indirect=False)),
                z.declare_subscriber(k.ctl, cb(self._on_ctl, indirect=False)),
                z.liveliness().declare_subscriber(k.alive("*"), cb(self._on_alive, indirect=False), history=True),
            ]
            # Messages are not express, so the router may batch them; actions are (the simulator waits on them).
            pubs = {"msg": z.declare_publisher(k.msg(self.id), congestion_control=BLOCK),
                    "act": z.declare_publisher(k.act(self.id), express=True, congestion_control=BLOCK)}
            token = z.liveliness().declare_token(k.alive(self.id))
            log.info("agent %d up in %.2fs: team %s, model %s (width %d, fov %d), zid %s", self.id,
                     time.monotonic() - t0, k.team, self.model.path, self.width, self.model.fov, z.zid())
            with self.lock:
                self._status()
            try:
                with torch.inference_mode():
                    self._loop(pubs)
            finally:
                token.undeclare()
                for s in subs + ([self.msgs] if self.msgs is not None else []):
                    s.undeclare()
        self._summary()
        return 0

    def _loop(self, pubs: dict) -> None:
        next_poll = time.monotonic() + POLL_S
        while not self.stop:
            with self.lock:
                now = time.monotonic()
                self._timers(now)
                if self.next_obs is not None:
                    o, self.next_obs = self.next_obs, None
                    self._take_obs(o)
                self._maybe_act()
                out, self.outbox = self.outbox, []
                want, ack, self.start_ack = self.want_msgs, self.start_ack, None
                self.sleep_until = min(next_poll, self._next_timer())
                self.wake.clear()
            for kind, payload in out:
                pubs[kind].put(payload)
            if want != (self.msgs is not None):
                self._resubscribe(want)
            if ack is not None:  # after the subscription: the router has it before the simulator sees this
                with self.lock:
                    payload = wire.pack_act(self.last_tick, None, self.peers_mask(), {"run": self.run_id, "game": ack})
                pubs["act"].put(payload)
            if not out:
                self.wake.wait(max(self.sleep_until - time.monotonic(), 0.0))
            if time.monotonic() >= next_poll:
                next_poll = time.monotonic() + POLL_S
                if self.parent_pid is not None and os.getppid() != self.parent_pid:
                    log.warning("agent %d: parent %d is gone, exiting", self.id, self.parent_pid)
                    self.stop = True

    def _resubscribe(self, want: bool) -> None:
        """A consumed defender stops hearing msg/* until the next game: fewer deliveries on a busy host."""
        if want:
            self.msgs = self._subscribe_msgs(self.z)
        else:
            self.msgs.undeclare()
            self.msgs = None
        with self.lock:
            self.subscribed = want

    def _drop(self, reason: str, what: str) -> None:
        self.drops[reason] += 1
        self.totals[reason] += 1
        if log.isEnabledFor(logging.DEBUG):
            log.debug("agent %d drops %s: %s", self.id, what, reason)

    # Liveliness and ctl (callbacks, under the lock) -------------------------------------------------------

    def peers_mask(self) -> int:
        return wire.mask(self.live)

    def _status(self, info: bool = True) -> None:
        extra = {"model": str(self.model.path), "width": self.width, "fov": self.model.fov, "pid": os.getpid(),
                 "run": self.run_id} if info else None
        self.outbox.append(("act", wire.pack_act(self.last_tick, None, self.peers_mask(), extra)))

    def _alive(self, key: str, up: bool) -> None:
        try:
            i = wire.parse_id(key)
        except wire.WireError:
            self._drop("unknown_id", f"liveliness {key}")
            return
        if i == self.id or (i in self.live) == up:
            return
        if up:
            self.live.add(i)
        else:
            self.live.discard(i)
            self.expected.discard(i)
            self.waiting.discard(i)
        log.info("agent %d: teammate %d %s", self.id, i, "joined" if up else "left")
        self._status(info=False)

    def _ctl(self, payload: bytes) -> None:
        try:
            m = wire.unpack_ctl(payload)
        except wire.WireError as e:
            self._drop(e.reason, "ctl")
            return
        kind = m["type"]
        if kind == "state":
            self._state(m)
        elif kind == "start":  # ticks run on across games, so nothing needs clearing
            log.debug("agent %d: game %s starts", self.id, m.get("game"))
            self.want_msgs, self.start_ack = True, m.get("game")
        elif kind == "out":
            if self.id in m.get("ids", ()):
                log.info("agent %d: consumed at tick %s", self.id, m.get("tick"))
                self.want_msgs = not self.unsubscribe_out
        elif kind == "end":
            self._report(m.get("game"))
        elif kind == "shutdown":
            log.info("agent %d: simulator shutdown", self.id)
            self.stop = True

    def _state(self, m: dict) -> None:
        """A full ctl snapshot from the simulator: protocol, links, run id."""
        if m["seq"] <= self.state_seq and m.get("run") == self.run_id:
            return
        try:
            mode = m.get("mode", "lockstep")
            if mode not in ("lockstep", "realtime"):
                raise ValueError(f"mode {mode!r}")
            proto = Protocol(mode, float(m.get("comm_deadline_ms", 500)) / 1000.0, int(m.get("max_age", 0)))
            base = LinkSpec.from_dict({**self.cli_link.to_dict(), **m.get("link", {})}, "ctl.link")
            rules = check_rules(list(m.get("links", [])), "ctl.links")
            seed = m.get("link_seed", self.inbound.seed)
            if not isinstance(seed, int):
                raise ValueError("link_seed")
        except (ValueError, TypeError) as e:
            self._drop("malformed", f"ctl state ({e})")
            return
        if m.get("run") != self.run_id:
            self.run_id = m.get("run")
            self._new_run()
            self.inbound = Inbound(self.id, seed, base, rules)
        else:
            self.inbound.configure(base, rules, seed)
        self.state_seq = m["seq"]
        self.proto = proto
        log.debug("agent %d: ctl state %d: %s, link %s, %d rules", self.id, m["seq"], proto, base, len(rules))
        self._status()
        if self.held_obs is not None and self.held_obs[1].ctl_seq <= self.state_seq:
            self.next_obs, self.held_obs = self.held_obs[1], None

    def _report(self, game) -> None:
        """The run's counters so far, answering the end of `game`."""
        st = self.inbound.stats()
        info = {"run": self.run_id, "game": game, "sent": self.sent, "sent_bytes": self.sent_bytes,
                "delivered": self.delivered, "acted": self.acted, "link_offered": st["offered"],
                "link_dropped": st["dropped"], "link_expected_drops": st["expected_drops"],
                "link_duplicated": st["duplicated"],
                "links": st["per_sender"], "drops": dict(self.drops)}
        if self.cpu0 is not None:
            info["cpu_s"] = time.process_time() - self.cpu0
        if self.tick_times:
            t = np.asarray(self.tick_times) * 1000
            info["compute_ms_p50"] = float(np.percentile(t, 50))
            info["compute_ms_p99"] = float(np.percentile(t, 99))
        self.outbox.append(("act", wire.pack_act(self.last_tick, None, self.peers_mask(), info)))

    # Observations -----------------------------------------------------------------------------------------

    def _obs(self, payload: bytes) -> None:
        """Callback: check and hand over an observation (the main thread takes it)."""
        try:
            o = wire.unpack_obs(payload)
        except wire.WireError as e:
            self._drop(e.reason, "obs")
            return
        newest = max(self.last_tick, self.next_obs.tick if self.next_obs is not None else -1)
        if o.tick <= newest:
            self._drop("stale", f"obs tick {o.tick}")
            return
        if o.ctl_seq > self.state_seq:
            if self.held_obs is not None:
                self._drop("ctl_missing", f"obs tick {self.held_obs[1].tick}")
            self.held_obs = (time.monotonic() + CTL_WAIT_S, o)
            return
        if self.next_obs is not None:
            self._drop("overtaken", f"obs tick {self.next_obs.tick}")
        self.next_obs = o

    def _take_obs(self, o: wire.Obs) -> None:
        """Main thread: start tick o.tick, run psi, queue the message."""
        t0 = time.perf_counter()
        if o.game == self.game and o.tick != self.last_tick + 1:  # an observation lost (should never happen)
            self._drop("obs_gap", f"obs tick {o.tick} after {self.last_tick}")
        if self.obs is not None:  # realtime: a newer tick overtook the one still waiting
            self._drop("overtaken", f"own tick {self.tick}")
        self.game, self.last_tick = o.game, o.tick
        if self.cpu0 is None:
            self.cpu0 = time.process_time()
        self._idle()
        if not o.alive:
            return
        own = torch.frombuffer(bytearray(o.own), dtype=torch.float32).view(1, 2)
        n = len(o.intr) // 8
        intr = torch.frombuffer(bytearray(o.intr), dtype=torch.float32).view(1, n, 2) if n else torch.zeros(1, 0, 2)
        if not (torch.isfinite(own).all() and torch.isfinite(intr).all()):
            self._drop("malformed", f"obs tick {o.tick}: not finite")
            return
        seen = torch.ones(1, n, dtype=torch.bool)
        now = time.monotonic()
        self.tick, self.obs, self.deadline = o.tick, (own, intr, seen), now + self.proto.comm_deadline_s
        self._prune(o.tick)
        if self.width:
            self.expected = set(wire.ids(o.roster & self.peers_mask())) - {self.id}
            lost = self.lost.get(o.tick, ())
            self.waiting = {s for s in self.expected if s not in lost and o.tick not in self.box.get(s, ())}
            self.own_msg = self.model.psi(own, intr, seen).numpy().tobytes()
            payload = wire.pack_msg(o.tick, self.own_msg)
            self.outbox.append(("msg", payload))
            self.sent += 1
            self.sent_bytes += len(payload)
            if self.proto.mode == "lockstep":
                self._late_pending(now)
        self.tick_times.append(time.perf_counter() - t0)

    def _prune(self, tick: int) -> None:
        oldest = tick - self.proto.max_age
        for box in self.box.values():
            for t in [t for t in box if t < oldest]:
                del box[t]
        for t in [t for t in self.lost if t < tick]:
            del self.lost[t]

    # Messages (callbacks, under the lock) ------------------------------------------------------------------

    def _msg(self, key: str, payload: bytes, arrived: float) -> None:
        try:
            s = wire.parse_id(key)
            tick, m = wire.unpack_msg(payload, self.width)
        except wire.WireError as e:
            self._drop(e.reason, f"msg on {key}")
            return
        if s == self.id:
            self._drop("own_id", f"msg on {key} from another session")
            return
        if tick < self.last_tick - self.proto.max_age or tick > self.last_tick + 1000:
            self._drop("stale" if tick <= self.last_tick else "future", f"msg from {s} tick {tick}")
            return
        copies = self.inbound.link(s).offer(tick)
        if not copies:
            self._drop("link_drop", f"msg from {s} tick {tick}")
            self._lose(s, tick)
            return
        for d in copies:
            if d == 0.0:
                self._deliver(s, tick, m)
            else:
                heapq.heappush(self.pending, (arrived + d, next(self.order), s, tick, m))
        if self.pending and self.proto.mode == "lockstep" and tick == self.tick and self.obs is not None:
            self._late_pending(time.monotonic())

    def _lose(self, s: int, tick: int) -> None:
        self.lost.setdefault(tick, set()).add(s)
        if tick == self.tick:
            self.waiting.discard(s)

    def _deliver(self, s: int, tick: int, m: bytes) -> None:
        box = self.box.setdefault(s, {})
        if tick in box:
            self._drop("duplicate", f"msg from {s} tick {tick}")
            return
        if self.proto.max_age:
            if tick < self.last_tick - self.proto.max_age:
                self._drop("too_old", f"msg from {s} tick {tick}")
                return
        elif tick < self.last_tick or (tick == self.last_tick and self.obs is None):  # acted on that tick already
            self._drop("stale", f"msg from {s} tick {tick}")
            return
        box[tick] = m
        if tick == self.tick:
            self.waiting.discard(s)

    def _late_pending(self, now: float) -> None:
        """Lockstep: a delayed copy due after this tick's deadline will be late; count it now."""
        keep = []
        for item in self.pending:
            due, _, s, tick, _m = item
            if tick == self.tick and due > self.deadline:
                self._drop("late", f"msg from {s} tick {tick} (due {1000 * (due - now):.1f} ms from now)")
                self._lose(s, tick)
            else:
                keep.append(item)
        if len(keep) != len(self.pending):
            self.pending = keep
            heapq.heapify(self.pending)

    def _next_timer(self) -> float:
        t = self.pending[0][0] if self.pending else float("inf")
        if self.obs is not None and self.waiting:
            t = min(t, self.deadline)
        if self.held_obs is not None:
            t = min(t, self.held_obs[0])
        return t

    def _timers(self, now: float) -> None:
        while self.pending and self.pending[0][0] <= now:
            _, _, s, tick, m = heapq.heappop(self.pending)
            self._deliver(s, tick, m)
        if self.held_obs is not None and self.held_obs[0] <= now:
            o, self.held_obs = self.held_obs[1], None
            self._drop("ctl_missing", f"ctl {o.ctl_seq} for obs tick {o.tick}; using the last one")
            if self.next_obs is None:
                self.next_obs = o

    # Acting (main thread) ----------------------------------------------------------------------------------

    def _heard(self, s: int) -> bytes | None:
        box = self.box.get(s)
        if not box:
            return None
        if self.tick in box:
            return box[self.tick]
        if self.proto.max_age:
            t = max((t for t in box if t <= self.tick), default=None)
            if t is not None and t >= self.tick - self.proto.max_age:
                return box[t]
        return None

    def _maybe_act(self) -> None:
        if self.obs is None or (self.waiting and time.monotonic() < self.deadline):
            return
        t0 = time.perf_counter()
        own, intr, seen = self.obs
        heard = []  # in id order, the agent's own message at its place, as the team network sums them
        lost = self.lost.get(self.tick, ())
        for s in sorted(self.expected | {self.id}):
            m = self.own_msg if s == self.id else self._heard(s)
            if m is not None:
                heard.append(m)
            elif s not in lost:
                self._drop("missed", f"msg from {s} tick {self.tick}: deadline")
        self.delivered += len(heard) - 1
        if self.width:
            msgs = torch.frombuffer(bytearray(b"".join(heard)), dtype=torch.uint8).view(1, len(heard), self.width)
        else:
            msgs = torch.zeros(1, 1, 0, dtype=torch.uint8)
        mmask = torch.ones(1, msgs.shape[1], dtype=torch.bool)
        action = int(self.model.mu(own, intr, seen, msgs, mmask)[0])
        self.outbox.append(("act", wire.pack_act(self.tick, action, self.peers_mask())))
        self.acted += 1
        self.tick_times[-1] += time.perf_counter() - t0
        self.obs = None
        self.waiting = set()

    def _summary(self) -> None:
        st = self.inbound.stats()
        log.info("agent %d exits: %d ticks acted, %d msgs sent, %d heard; link offered %d dropped %d; drops %s",
                 self.id, self.acted, self.sent, self.delivered, st["offered"], st["dropped"],
                 dict(self.totals) or "none")
