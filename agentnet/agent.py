"""One defender as the runtime plays it (docs/design.md, section 6), without the process around it.

An Agent holds everything that makes a defender itself on the wire and in reports: its id, its
inbound emulated links (agentnet.link.Inbound: their fates, delayed copies and counters), the game and
step each tick belongs to (the links' draws are keyed by them), the teammates it hears alive,
the ctl snapshot it plays under, its message box, its counters and its end-of-game report. It opens
no Zenoh session and calls no network: the Container (agentnet/container.py) that hosts it, alone or
with others in one process, feeds it what arrives, runs psi and mu for all its agents in batches, and
publishes what the agent queues in `outbox` on the agent's own keys.

Per tick: take obs/<id>, queue psi's w-byte message for msg/<id>, gather the step's messages of the
teammates in play that liveliness says are alive until the comm deadline, then mu on what arrived
(own message included) gives the action for act/<id>.

Emulated links act where a message arrives. In lockstep, a message the link drops (or delays past
the deadline) ends the wait for it at once: the outcome is what a real loss gives at the deadline,
without sitting the deadline out.

Every method runs under the container's lock.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from agentnet import wire
from agentnet.link import Inbound, LinkSpec, check_rules
from agentnet.wire import DROPPED, LATE, MISSED, RADIO, READ, READ_OLDER  # wire.INBOX codes
from sim import radio as radio_model
from sim.link import TICK_MS, Inbox
from sim.radio import BIN, BINS, RadioSpec

# CPU seconds this process has spent in psi and mu (the container adds to it): like time.process_time(), one
# figure for every agent the process hosts, reported beside it so that the model's share of the CPU is known.
MODEL_CPU = [0.0]

log = logging.getLogger("agentnet.agent")
CTL_WAIT_S = 1.0  # how long an observation may wait for the ctl snapshot it names


@dataclass
class Protocol:
    """Step-protocol settings, sent by the simulator in each ctl state snapshot."""

    mode: str = "lockstep"
    comm_deadline_s: float = 0.5
    max_age: int = 0  # use a teammate's message up to this many ticks old
    tick_ms: float = TICK_MS  # lockstep: what a tick stands for; link delays count in ticks of it


class Agent:
    def __init__(self, agent_id: int, width: int, link: LinkSpec | None = None, seed: int = 0,
                 facts: dict | None = None, unsubscribe_out: bool = False, radio: RadioSpec | None = None):
        if not 0 <= agent_id < wire.MAX_AGENTS:
            raise ValueError(f"agent id must be in 0..{wire.MAX_AGENTS - 1}, got {agent_id}")
        self.id = agent_id
        self.width = width
        self.facts = dict(facts or {})  # model facts and the hosting process, sent with every status
        self.cli_link = (link or LinkSpec()).validate("--link")
        self.cli_radio = radio.validate("--radio") if radio is not None else None
        self.radio = self.cli_radio  # the ctl snapshot's, when it names one
        self.proto = Protocol()
        self.inbound = Inbound(agent_id, seed, self.cli_link)
        self.live: set[int] = set()  # teammates whose liveliness token is up
        self.peers = 0  # ... as a bit mask (wire.mask(self.live)), kept with it: every action carries it
        self.mates: tuple[int, list[int]] = (0, [])  # the last tick's teammates in play: mask, ids
        self.state_seq = -1
        self.run_id = None
        self.totals: Counter = Counter()  # every drop, for the exit summary
        self.outbox: list[tuple[str, bytes]] = []  # ("msg" | "act", payload), published by the container
        self.shutdown = False  # the simulator said so
        # Through a router, a re-declared subscriber is in place before the simulator sees the game-start
        # acknowledgement that follows it; between peers it would race the teammates' first messages.
        self.unsubscribe_out = unsubscribe_out
        self.recording = False  # the ctl snapshot says the run is recorded: actions carry wire.Rec
        # Robot I/O through ROS 2 (agentnet/ros_io.py): observations come from the robot's topics, actions go
        # out as its cmd (queued in `cmds` as (tick, action, own xy)); the roster comes from ctl "out".
        self.via_ros = False
        self.cmds: list[tuple[int, int, np.ndarray]] = []
        self.out: set[int] = set()  # defenders consumed in this game (ctl "out"); a game start clears it
        self.in_game = True  # between a game's start and its end (no simulator at all: always)
        self.starts_seen = 0  # ctl game starts so far: a robot's input timeout is armed anew in each game
        self._new_run()

    def _new_run(self) -> None:
        """Ticks and counters start again with each simulator run."""
        self.drops: Counter = Counter()
        self.sent = self.sent_bytes = self.delivered = self.acted = 0
        self.tick_times: list[float] = []
        self.cpu0: float | None = None  # process CPU time at the run's first observation
        self.model_cpu0 = 0.0  # MODEL_CPU then
        self.last_tick = self.game = -1
        self.box: dict[int, dict[int, bytes]] = {}  # tick -> sender -> message (pruning touches a few ticks)
        # Which of those mu reads (sim.link.Inbox, the rule rollouts and training use): when each can be read,
        # and the radio's verdict on each tick's messages.
        self.mail = Inbox(self.proto.max_age, (wire.MAX_AGENTS,))
        self.starts: list[tuple[int, int]] = []  # (first tick, game index) of the latest games, newest last
        self.inbound.clear()
        self.lost: dict[int, dict[int, int]] = {}  # tick -> sender whose message was lost -> why (wire.INBOX code)
        self.dist: np.ndarray | None = None  # chord distance to every defender this tick (with a radio)
        self.bins = np.zeros((2, BINS), np.int64)  # awaited and read teammate messages, by distance
        self.before: tuple[int, list[bytes]] = (-1, [])  # (tick, the messages mu read then): a relay's psi input
        self.rec_seq = 0  # records sent this run (a recorded run)
        self.inbox = b""  # a recorded run: the last tick's wire.INBOX code per sender
        self.held_obs: tuple | None = None  # (give up at, obs) waiting for the ctl snapshot it names
        self.next_obs: wire.Obs | None = None  # an observation for the container to take
        self.want_msgs = True  # a consumed defender stops hearing msg/* until the next game
        self.start_ack: int | None = None  # a game start to acknowledge (once the container listens)
        self._idle()

    def _idle(self) -> None:
        self.tick = -1
        self.obs: tuple[np.ndarray, np.ndarray] | None = None  # (own, intr) of the tick being played
        self.expected: set[int] = set()  # teammates whose message this tick counts
        self.waiting: set[int] = set()  # ... of which nothing has arrived or been lost yet
        self.deadline = 0.0
        self.own_msg = b""

    def drop(self, reason: str, what: str) -> None:
        self.drops[reason] += 1
        self.totals[reason] += 1
        if log.isEnabledFor(logging.DEBUG):
            log.debug("agent %d drops %s: %s", self.id, what, reason)

    def due(self) -> bool:
        """Work for the container's main thread, apart from observations and timers."""
        return bool(self.outbox or self.cmds or self.shutdown or (self.obs is not None and not self.waiting)
                    or self.start_ack is not None)

    # Liveliness and ctl ------------------------------------------------------------------------------

    def peers_mask(self) -> int:
        return self.peers

    def status(self, info: bool = True) -> None:
        extra = {**self.facts, "run": self.run_id} if info else None
        self.outbox.append(("act", wire.pack_act(self.last_tick, None, self.peers_mask(), extra)))

    def start_ack_payload(self, game: int) -> bytes:
        return wire.pack_act(self.last_tick, None, self.peers_mask(), {"run": self.run_id, "game": game})

    def alive(self, key: str, up: bool) -> None:
        try:
            i = wire.parse_id(key)
        except wire.WireError:
            self.drop("unknown_id", f"liveliness {key}")
            return
        if i == self.id or (i in self.live) == up:
            return
        if up:
            self.live.add(i)
            self.peers |= 1 << i
        else:
            self.live.discard(i)
            self.peers &= ~(1 << i)
            self.expected.discard(i)
            self.waiting.discard(i)
        log.info("agent %d: teammate %d %s", self.id, i, "joined" if up else "left")
        self.status(info=False)

    def ctl(self, m: dict) -> None:
        """A decoded ctl message (wire.unpack_ctl)."""
        kind = m["type"]
        if kind == "state":
            self._state(m)
        elif kind == "start":  # ticks run on across games, so nothing needs clearing
            log.debug("agent %d: game %s starts", self.id, m.get("game"))
            self._game_start(m.get("tick"), m.get("index"))
            self.want_msgs, self.start_ack = True, m.get("game")
            self.out, self.in_game = set(), True
            self.starts_seen += 1
        elif kind == "out":
            ids = m.get("ids", ())
            if self.id in ids:
                log.info("agent %d: consumed at tick %s", self.id, m.get("tick"))
                self.want_msgs = not self.unsubscribe_out
            if self.via_ros:
                # No roster comes with a ROS observation: the consumed are known from here. The simulator waits
                # for this acknowledgement before the next tick's poses, so no observation overtakes it.
                if isinstance(ids, list) and all(wire._is_int(i) and 0 <= i < wire.MAX_AGENTS for i in ids):
                    self.out.update(ids)
                else:
                    self.drop("malformed", f"ctl out ids {ids!r}")
                self.outbox.append(("act", wire.pack_act(self.last_tick, None, self.peers_mask(),
                                                         {"run": self.run_id, "out": m["seq"]})))
        elif kind == "end":
            self.in_game = False
            self._report(m.get("game"))
        elif kind == "shutdown":
            log.info("agent %d: simulator shutdown", self.id)
            self.shutdown = True

    def _game_start(self, tick, index) -> None:
        """A game (index `index`) starts at `tick`: the links key the messages of its ticks by (index, step)."""
        if not (wire._is_int(tick) and wire._is_int(index) and tick >= 0 and index >= 0):
            if tick is not None or index is not None:
                self.drop("malformed", f"game start tick {tick!r} index {index!r}")
            return
        if (tick, index) not in self.starts:
            self.starts = [*self.starts[-3:], (tick, index)]
            self.starts.sort()

    def game_step(self, tick: int) -> tuple[int, int]:
        """The (game index, step within it) of `tick`; (0, tick) before any game is known."""
        for first, index in reversed(self.starts):
            if tick >= first:
                return index, tick - first
        return 0, tick

    def _state(self, m: dict) -> None:
        """A full ctl snapshot from the simulator: protocol, links, run id."""
        if m["seq"] <= self.state_seq and m.get("run") == self.run_id:
            return
        try:
            mode = m.get("mode", "lockstep")
            if mode not in ("lockstep", "realtime"):
                raise ValueError(f"mode {mode!r}")
            proto = Protocol(mode, float(m.get("comm_deadline_ms", 500)) / 1000.0,
                             int(m.get("max_age", Protocol.max_age)), float(m.get("tick_ms", Protocol.tick_ms)))
            if not proto.tick_ms > 0 or proto.max_age < 0:
                raise ValueError(f"tick_ms {proto.tick_ms}, max_age {proto.max_age}")
            base = LinkSpec.from_dict({**self.cli_link.to_dict(), **m.get("link", {})}, "ctl.link")
            rules = check_rules(list(m.get("links", [])), "ctl.links")
            seed = m.get("link_seed", self.inbound.seed)
            if not isinstance(seed, int):
                raise ValueError("link_seed")
            radio = RadioSpec.from_dict(m["radio"], "ctl.radio") if m.get("radio") else self.cli_radio
        except (ValueError, TypeError) as e:
            self.drop("malformed", f"ctl state ({e})")
            return
        if m.get("run") != self.run_id:
            self.run_id = m.get("run")
            self.inbound = Inbound(self.id, seed, base, rules)
            self._new_run()
        else:
            self.inbound.configure(base, rules, seed)
        self.recording = m.get("record") is True
        if self.recording and self.inbound.log is None:
            self.inbound.log = []
        elif not self.recording:
            self.inbound.log = None
        start = m.get("game_start")
        if isinstance(start, list) and len(start) == 2:
            self._game_start(*start)
        self.state_seq = m["seq"]
        self.proto = proto
        self.mail.max_age = proto.max_age
        self.radio = radio
        log.debug("agent %d: ctl state %d: %s, link %s, %d rules", self.id, m["seq"], proto, base, len(rules))
        self.status()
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
        if self.bins.any():
            info["radio_bins"] = {"expected": self.bins[0].tolist(), "delivered": self.bins[1].tolist()}
        if "process" in self.facts:
            info["process"] = self.facts["process"]
        if self.cpu0 is not None:  # the hosting process's CPU time: agents in one process share it
            info["cpu_s"] = time.process_time() - self.cpu0
            info["model_cpu_s"] = MODEL_CPU[0] - self.model_cpu0
        if self.tick_times:
            t = np.asarray(self.tick_times) * 1000
            info["compute_ms_p50"] = float(np.percentile(t, 50))
            info["compute_ms_p99"] = float(np.percentile(t, 99))
        rec = None
        if self.recording:  # the decisions since the last action go with the counters that include them
            rec = self._rec(b"", b"")
            info["rec_seq"] = rec.seq
        self.outbox.append(("act", wire.pack_act(self.last_tick, None, self.peers_mask(), info, rec)))

    # Observations -----------------------------------------------------------------------------------

    def observe(self, payload: bytes) -> None:
        """Check and hand over an observation (the container takes it)."""
        try:
            o = wire.unpack_obs(payload)
        except wire.WireError as e:
            if e.reason == "old_wire" and not self.drops["old_wire"]:
                log.error("agent %d: the simulator's observations are dropped: %s", self.id, e)
            self.drop(e.reason, "obs")
            return
        newest = max(self.last_tick, self.next_obs.tick if self.next_obs is not None else -1)
        if o.tick <= newest:
            self.drop("stale", f"obs tick {o.tick}")
            return
        if o.ctl_seq > self.state_seq:
            if self.held_obs is not None:
                self.drop("ctl_missing", f"obs tick {self.held_obs[1].tick}")
            self.held_obs = (time.monotonic() + CTL_WAIT_S, o)
            return
        if self.next_obs is not None:
            self.drop("overtaken", f"obs tick {self.next_obs.tick}")
        self.next_obs = o

    def observe_ros(self, o: wire.Obs) -> bool:
        """An observation built from the robot's topics (agentnet/ros_io.py): it never waits for a ctl snapshot.
        False when it is dropped (its tick is not after the last one)."""
        newest = max(self.last_tick, self.next_obs.tick if self.next_obs is not None else -1)
        if o.tick <= newest:
            self.drop("same_tick", f"pose of tick {o.tick}: not after tick {newest}")
            return False
        if self.next_obs is not None:
            self.drop("overtaken", f"obs tick {self.next_obs.tick}")
        self.next_obs = o
        return True

    def game_of(self, tick: int) -> int:
        """A game number for an observation of `tick` (its index: only compared with others)."""
        return self.game_step(tick)[0]

    def out_ids(self) -> set[int]:
        return self.out

    def has_tick(self, tick: int) -> bool:
        """An observation of `tick` (or later) arrived: taken, to be taken, or held for its ctl snapshot."""
        return (self.last_tick >= tick or (self.next_obs is not None and self.next_obs.tick >= tick)
                or (self.held_obs is not None and self.held_obs[1].tick >= tick))

    def take_obs(self, o: wire.Obs, now: float) -> bool:
        """Start tick o.tick. True when this defender plays it (then psi runs on self.obs, if width > 0)."""
        # An observation lost (should never happen). A robot's poses need not come every tick: not counted.
        if o.game == self.game and o.tick != self.last_tick + 1 and not self.via_ros:
            self.drop("obs_gap", f"obs tick {o.tick} after {self.last_tick}")
        if self.obs is not None:  # realtime: a newer tick overtook the one still waiting
            self.drop("overtaken", f"own tick {self.tick}")
        self.game, self.last_tick = o.game, o.tick
        if self.cpu0 is None:
            self.cpu0, self.model_cpu0 = time.process_time(), MODEL_CPU[0]
        self._idle()
        if not o.alive:
            return False
        own = np.frombuffer(o.own, dtype="<f4").astype(np.float32)
        intr = np.frombuffer(o.intr, dtype="<f4").astype(np.float32).reshape(-1, 2)
        if not (np.isfinite(own).all() and np.isfinite(intr).all()):
            self.drop("malformed", f"obs tick {o.tick}: not finite")
            return False
        self.tick, self.obs, self.deadline = o.tick, (own, intr), now + self.proto.comm_deadline_s
        self._prune(o.tick)
        self.dist = None
        if self.width:
            mates = o.roster & self.peers & ~(1 << self.id)
            if mates != self.mates[0]:  # most ticks: the same teammates as the last one
                self.mates = (mates, wire.ids(mates))
            self.expected = set(self.mates[1])
            if self.radio is not None:
                self._radio(o)
            self.waiting = self.expected.difference(self.lost.get(o.tick, ()), self.box.get(o.tick, ()))
        return True

    def _radio(self, o: wire.Obs) -> None:
        """The radio's verdict on every sender's message of this tick, from the true positions the simulator
        sent (sim.radio, keyed like the links). Messages already in from senders out of reach are dropped;
        the rest of those are not awaited."""
        if o.team is None or len(o.team) // 4 <= self.id:
            self.drop("no_positions", f"obs tick {o.tick}: no team positions for the radio")
            return
        phi = np.frombuffer(o.team, dtype="<f4").astype(np.float64)
        if not np.isfinite(phi).all():
            self.drop("malformed", f"obs tick {o.tick}: team positions not finite")
            return
        game, step = self.game_step(o.tick)
        self.dist, ok = radio_model.into(self.radio, self.inbound.seed, game, step, self.id, phi, self.width)
        reach = np.zeros(wire.MAX_AGENTS, bool)
        reach[:len(ok)] = ok
        self.mail.rule(o.tick, reach)  # the inbox now reads none of those; what is left here is counting
        box = self.box.get(o.tick, {})
        for s in self.expected:
            if not reach[s]:
                self.lost.setdefault(o.tick, {})[s] = RADIO
                if s in box:
                    self.drop("radio", f"msg from {s} tick {o.tick} (out of reach)")

    def said(self, message: bytes, now: float) -> None:
        """psi's message for the tick being played: queue it for msg/<id>."""
        self.own_msg = message
        payload = wire.pack_msg(self.tick, message)
        self.outbox.append(("msg", payload))
        self.sent += 1
        self.sent_bytes += len(payload)
        if self.proto.mode == "lockstep":
            self._late_pending(now)

    def _prune(self, tick: int) -> None:
        oldest = tick - self.proto.max_age
        for t in [t for t in self.box if t < oldest]:
            del self.box[t]
        self.mail.prune(tick)
        for t in [t for t in self.lost if t < tick]:
            del self.lost[t]

    # Messages ---------------------------------------------------------------------------------------

    def offer(self, s: int, tick: int, m: bytes, arrived: float) -> None:
        """Teammate s's (decoded) message of `tick` reaches this defender: through its link from s."""
        if s == self.id:
            self.drop("own_id", f"msg from {s} from another session")
            return
        if tick < self.last_tick - self.proto.max_age or tick > self.last_tick + 1000:
            self.drop("stale" if tick <= self.last_tick else "future", f"msg from {s} tick {tick}")
            return
        game, step = self.game_step(tick)
        if self.proto.mode == "lockstep":  # latency in ticks: the message is read k ticks after its own
            k = self.inbound.arrival(s, game, step, tick, self.proto.tick_ms)
            if k is None:
                self.drop("link_drop", f"msg from {s} tick {tick}")
                self._lose(s, tick, DROPPED)
            else:
                if k:
                    self._lose(s, tick, LATE)  # not lost: on its way, so not awaited at its own tick
                self._deliver(s, tick, m, k)
            return
        now = self.inbound.offer(s, game, step, tick, m, arrived)
        if now is None:
            self.drop("link_drop", f"msg from {s} tick {tick}")
            self._lose(s, tick, DROPPED)
            return
        for _ in range(now):
            self._deliver(s, tick, m)
        if self.inbound.pending and self.proto.mode == "lockstep" and tick == self.tick and self.obs is not None:
            self._late_pending(time.monotonic())

    def _lose(self, s: int, tick: int, why: int) -> None:
        self.lost.setdefault(tick, {})[s] = why
        if tick == self.tick:
            self.waiting.discard(s)

    def _deliver(self, s: int, tick: int, m: bytes, ticks: int = 0) -> None:
        """s's message of `tick` is through its link: mu may read it `ticks` ticks later (lockstep latency)."""
        if not self.mail.reached(tick, s):  # the radio's verdict on that tick is known: out of reach
            self.drop("radio", f"msg from {s} tick {tick} (out of reach)")
            self._lose(s, tick, RADIO)
            return
        box = self.box.get(tick)
        if box is not None and s in box:
            self.drop("duplicate", f"msg from {s} tick {tick}")
            return
        if self.proto.max_age:
            if tick < self.last_tick - self.proto.max_age:
                self.drop("too_old", f"msg from {s} tick {tick}")
                return
        elif tick < self.last_tick or (tick == self.last_tick and self.obs is None):  # acted on that tick already
            self.drop("stale", f"msg from {s} tick {tick}")
            return
        if box is None:
            box = self.box[tick] = {}
        box[s] = m
        self.mail.arrive(tick, s, ticks)
        if tick == self.tick:
            self.waiting.discard(s)

    def _late_pending(self, now: float) -> None:
        """Lockstep: a delayed copy due after this tick's deadline will be late; count it now."""
        for s in self.inbound.late(self.tick, self.deadline):
            self.drop("late", f"msg from {s} tick {self.tick} (due after the deadline)")
            self._lose(s, self.tick, LATE)

    def next_timer(self) -> float:
        t = self.inbound.next_due()
        if self.obs is not None and self.waiting:
            t = min(t, self.deadline)
        if self.held_obs is not None:
            t = min(t, self.held_obs[0])
        return t

    def timers(self, now: float) -> None:
        for s, tick, m in self.inbound.due(now):
            self._deliver(s, tick, m)
        if self.held_obs is not None and self.held_obs[0] <= now:
            o, self.held_obs = self.held_obs[1], None
            self.drop("ctl_missing", f"ctl {o.ctl_seq} for obs tick {o.tick}; using the last one")
            if self.next_obs is None:
                self.next_obs = o

    # Acting -----------------------------------------------------------------------------------------

    def ready(self, now: float) -> bool:
        """Every awaited message is in (or lost), or the comm deadline passed: mu can run."""
        return self.obs is not None and (not self.waiting or now >= self.deadline)

    def heard(self) -> list[bytes]:
        """The messages mu reads this tick: in id order, the agent's own at its place, as the team network
        sums them."""
        out = []
        lost = self.lost.get(self.tick, {})
        senders = sorted(self.expected | {self.id})
        first = self.tick - self.game_step(self.tick)[1]  # never a message of the game before
        got = self.mail.read(self.tick, first).tolist()  # the tick of each sender's message mu reads, -1: none
        codes = bytearray(b"\xff" * (senders[-1] + 1)) if self.recording else None  # -1: not awaited
        for s in senders:
            m = self.own_msg if s == self.id else self.box.get(got[s], {}).get(s)
            if m is not None:
                out.append(m)
            elif s not in lost:
                self.drop("missed", f"msg from {s} tick {self.tick}: deadline")
            if codes is not None and s != self.id:
                codes[s] = (READ if got[s] == self.tick else READ_OLDER) if m is not None else lost.get(s, MISSED)
            if self.dist is not None and s != self.id and s < len(self.dist):
                k = min(int(self.dist[s] / BIN), BINS - 1)
                self.bins[0, k] += 1
                self.bins[1, k] += m is not None
        self.delivered += len(out) - 1
        self.before = (self.tick, out)
        if codes is not None:
            self.inbox = bytes(codes)
        return out

    def heard_before(self) -> list[bytes]:
        """A relay's psi input: the messages mu read at the previous tick of this game (its own included),
        none at a game's first step."""
        tick, msgs = self.before
        if tick != self.tick - 1 or self.game_step(self.tick)[1] == 0:
            return []
        return msgs

    def _rec(self, message: bytes, inbox: bytes) -> wire.Rec:
        """A recorded run: this record, with the links' decisions since the last one (at most MAX_DECISIONS;
        the rest go with the next)."""
        log = self.inbound.log
        take, self.inbound.log = log[:wire.MAX_DECISIONS], log[wire.MAX_DECISIONS:]
        flat: list[int] = []
        for s, tick, copies in take:
            us = [round(d * 1e6) for d in copies[:2]]
            flat += [s, tick, len(copies), *us, *[-1] * (2 - len(us))]
        self.rec_seq += 1
        return wire.Rec(str(self.facts.get("process", "")), self.rec_seq, message, inbox, flat)

    def act(self, action: int) -> None:
        """mu's action for the tick being played: queue it for act/<id>."""
        rec = self._rec(self.own_msg, self.inbox) if self.recording else None
        if self.via_ros:
            self.cmds.append((self.tick, action, self.obs[0]))
        if not self.via_ros or rec is not None:  # on ROS I/O, act/<id> only carries a recorded run's records
            self.outbox.append(("act", wire.pack_act(self.tick, action, self.peers_mask(), None, rec)))
        self.acted += 1
        self.obs = None
        self.waiting = set()

    def summary(self) -> None:
        st = self.inbound.stats()
        log.info("agent %d exits: %d ticks acted, %d msgs sent, %d heard; link offered %d dropped %d; drops %s",
                 self.id, self.acted, self.sent, self.delivered, st["offered"], st["dropped"],
                 dict(self.totals) or "none")
