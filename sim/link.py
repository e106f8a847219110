"""What a link does to a message (docs/design.md, section 5): the one place that decides it.

A link is one (sender -> receiver) pair: radio loss is per receiver. Every random draw is a hash of
(seed, game index, step within the game, sender, receiver, draw number), so a message's fate is a pure
function of those: it never depends on which other messages were sent or seen, and every tool that plays
the same games with the same link seed draws the same deliveries. Training's comm-dropout masks,
`trainer eval`, the baselines and the runtime's emulated links all call this module.

Loss models:
    independent   each message is lost with probability `drop`
    gilbert       Gilbert-Elliott: a good state that delivers and a bad state that loses; the chain
                  starts each game in its long-run state, steps once per step, and is set so the
                  long-run loss rate is `drop` and a loss burst lasts `burst` messages on average
                  (p_bad->good = 1/burst, p_good->bad = drop/(1-drop)/burst).
A delivered message may also get a second copy (`duplicate`) and a delay per copy (latency + uniform
jitter, plus `reorder_ms` with probability `reorder`). A realtime runtime waits the delays out on its wall
clock; everywhere else (lockstep runs, `trainer eval`, training) a delay counts in ticks (`ticks_of`).

Two views of the same draws: `TeamLinks` (numpy, every link of a team in B games at once) and `Link`
(one link, plain Python ints, for a runtime that sees one message at a time). A test holds them equal.
`Inbox` is the one rule for which of the arrived messages a receiver reads (the freshest within `max_age`
and its game), with the link's and the radio's verdicts composed there; `train_draws` gives every purpose
of a training step link draws of its own.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from sim.settings import option, problems

LOSS_MODELS = ("independent", "gilbert")
MAX_DELAY_MS = 60_000.0  # a delay beyond a minute is a typo, not a link
TICK_MS = 20.0  # what one lockstep tick stands for by default: 50 Hz


@dataclass(frozen=True)
class LinkSpec:
    """What every link of a run does to a message. Each field's default, help text and limits are declared
    here once: every command's link options, the scenario files' [link] tables and validate() read them."""

    drop: float = option(0.0, "probability that a teammate's message is lost, per receiver (the long-run rate)",
                         min=0.0, max=1.0)
    loss: str = option("independent", "loss model: independent, or gilbert (losses come in bursts)",
                       choices=LOSS_MODELS)
    burst: float = option(1.0, "gilbert: mean length of a loss burst", min=1.0, unit=" messages")
    latency_ms: float = option(0.0, "message delay, ms (in lockstep it counts in ticks of tick_ms)",
                               min=0.0, max=MAX_DELAY_MS, unit=" ms")
    jitter_ms: float = option(0.0, "the delay is uniform in latency +- jitter, ms (never below 0)",
                              min=0.0, max=MAX_DELAY_MS, unit=" ms")
    duplicate: float = option(0.0, "probability that a message arrives twice", min=0.0, max=1.0)
    reorder: float = option(0.0, "probability that a message is held back by reorder_ms, so later ones "
                            "overtake it", min=0.0, max=1.0)
    reorder_ms: float = option(20.0, "how long a reordered message is held back, ms", min=0.0, max=MAX_DELAY_MS,
                               unit=" ms")

    def validate(self, where: str = "link") -> LinkSpec:
        """Raise ValueError naming the field (`where`.field) for a value outside its declared rule."""
        bad = problems(self, name=lambda f: f"{where}.{f}")
        if bad:
            raise ValueError("; ".join(bad))
        if self.loss == "gilbert" and self.drop < 1.0 and self.drop / (1.0 - self.drop) > self.burst:
            need = self.drop / (1.0 - self.drop)
            raise ValueError(f"{where}.burst must be >= drop/(1-drop) = {need:.3g} for gilbert loss at "
                             f"drop {self.drop}, got {self.burst!r}")
        return self

    @property
    def worst_delay_ms(self) -> float:
        """The longest a delivered message can take: latency + jitter, + reorder_ms when it reorders."""
        return self.latency_ms + self.jitter_ms + (self.reorder_ms if self.reorder else 0.0)

    def reach_ticks(self, tick_ms: float) -> int:
        """The ticks the worst-case delay takes (ticks_of): the max_age at which every delivered message can
        still be read when it arrives."""
        return int(ticks_of(self.worst_delay_ms / 1000.0, tick_ms))

    def read_age(self, max_age: int | None, tick_ms: float) -> int:
        """max_age as a run on this link plays it: the one given, or for None (auto) reach_ticks. A max_age
        below the delay reads no delayed message at all; auto is the default wherever max_age is a setting."""
        return self.reach_ticks(tick_ms) if max_age is None else max_age

    @property
    def instant(self) -> bool:
        """One copy, no delay: the fate of a delivered message needs no further draws."""
        return not (self.latency_ms or self.jitter_ms or self.reorder or self.duplicate)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict, where: str = "link") -> LinkSpec:
        names = {f.name for f in fields(cls)}
        for k in d:
            if k not in names:
                raise ValueError(f"{where}.{k} is not a link setting (known: {', '.join(sorted(names))})")
        return cls(**d).validate(where)


# Draws ------------------------------------------------------------------------------------------------
# Written once for Python ints and numpy uint64 arrays alike: the masks keep ints in 64 bits, and numpy's
# uint64 arithmetic wraps.

_M64 = (1 << 64) - 1
LOSS, START, DUPLICATE, JITTER, REORDER = 0, 1, 2, 3, 5  # draw numbers (JITTER, REORDER: + copy)


def _mix(x):
    """splitmix64's finalizer: a well-spread 64-bit hash."""
    x = (x + 0x9E3779B97F4A7C15) & _M64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _M64
    return x ^ (x >> 31)


def link_key(seed, game, sender, receiver):
    """The hash key of one link in one game."""
    return _mix(_mix(_mix(_mix(seed & _M64) ^ game) ^ sender) ^ receiver)


def uniform(key, step, draw: int):
    """Draw number `draw` of a link's `step`: uniform in [0, 1), from the top 53 bits."""
    return (_mix(key ^ _mix((step << 4) + draw)) >> 11) * (1.0 / (1 << 53))


def _chain(spec: LinkSpec) -> tuple[float, float]:
    """Gilbert-Elliott: P(bad next | good now), P(bad next | bad now)."""
    return spec.drop / (1.0 - spec.drop) / spec.burst, 1.0 - 1.0 / spec.burst


# Every link of a team, batched --------------------------------------------------------------------------

class TeamLinks:
    """Every (sender -> receiver) link of a team of n in B games that play the same step together.

    heard(step) -> (B, N_recv, N_send) bool: which messages of that step arrive (the diagonal, an agent's
    own message, always does). A Gilbert-Elliott chain is stepped over every step up to the one asked.
    """

    def __init__(self, spec: LinkSpec, seed: int, games, n: int):
        self.spec = spec.validate()
        g = np.asarray(games, dtype=np.uint64).reshape(-1, 1, 1)
        r = np.arange(n, dtype=np.uint64).reshape(1, n, 1)
        s = np.arange(n, dtype=np.uint64).reshape(1, 1, n)
        with np.errstate(over="ignore"):
            self.key = link_key(np.uint64(seed & _M64), g, s, r)  # (B, N, N)
        self.eye = np.eye(n, dtype=bool)[None]
        self.bad: np.ndarray | None = None  # gilbert: the chain's state at self.at
        self.at = -1

    def _u(self, step: int, draw: int, rows) -> np.ndarray:
        with np.errstate(over="ignore"):
            return uniform(self.key[rows], np.uint64(step), np.uint64(draw))

    def lost(self, step: int, rows=slice(None)) -> np.ndarray:
        """(B', N, N) bool: the links (of games `rows`) that lose the message of `step`."""
        s = self.spec
        shape = self.key[rows].shape
        if s.drop <= 0.0 or s.drop >= 1.0:
            return np.full(shape, s.drop >= 1.0)
        if s.loss == "independent":
            return self._u(step, LOSS, rows) < s.drop
        if self.bad is None or step < self.at:
            self.bad, self.at = np.zeros(self.key.shape, bool), -1
        go_bad, stay_bad = _chain(s)
        for t in range(self.at + 1, step + 1):
            if t == 0:
                self.bad[rows] = self._u(0, START, rows) < s.drop
            else:
                self.bad[rows] = self._u(t, LOSS, rows) < np.where(self.bad[rows], stay_bad, go_bad)
        self.at = step
        return self.bad[rows].copy()

    def heard(self, step: int, rows=slice(None)) -> np.ndarray:
        """(B', N, N) bool [receiver, sender]: the messages of `step` that arrive (own always)."""
        return self.eye | ~self.lost(step, rows)

    def _delay(self, step: int, copy: int, rows) -> np.ndarray:
        """Link._delay for every link at once (the same float operations, so the same values)."""
        s = self.spec
        d = np.full(self.key[rows].shape, float(s.latency_ms))
        if s.jitter_ms:
            d = d + (2.0 * self._u(step, JITTER + copy, rows) - 1.0) * s.jitter_ms
        if s.reorder:
            d = np.where(self._u(step, REORDER + copy, rows) < s.reorder, d + s.reorder_ms, d)
        return np.maximum(d, 0.0) / 1000.0

    def arrival(self, step: int, tick_ms: float, rows=slice(None)) -> np.ndarray:
        """(B', N, N) int [receiver, sender]: in how many ticks the message of `step` arrives (its first
        copy, ticks_of), -1 when it is lost; own: 0."""
        lost = self.lost(step, rows)
        k = np.zeros(lost.shape, np.int64)
        if not self.spec.instant:
            d = self._delay(step, 0, rows)
            if self.spec.duplicate:
                dup = self._u(step, DUPLICATE, rows) < self.spec.duplicate
                d = np.where(dup, np.minimum(d, self._delay(step, 1, rows)), d)
            k = ticks_of(d, tick_ms)
        return np.where(self.eye, 0, np.where(lost, -1, k))


def ticks_of(delay_s, tick_ms: float):
    """Latency in ticks: a message delayed by `delay_s` seconds is read at the first tick at or after it,
    counted from the tick it was sent (0: that tick). The same for floats and arrays."""
    x = np.ceil(np.asarray(delay_s, dtype=np.float64) * 1000.0 / tick_ms - 1e-9).astype(np.int64)
    return x if x.ndim else int(x)


def first_tick(copies: tuple[float, ...], tick_ms: float) -> int:
    """In how many ticks a message whose copies are delayed by `copies` (s) can be read: its first copy's
    (ticks_of); -1 when no copy arrives."""
    if not copies:
        return -1
    # ticks_of's arithmetic on Python floats (IEEE doubles, as numpy's float64): the same ticks, without
    # numpy's cost per call on every message a runtime agent hears (about 3 us each).
    return min(math.ceil(float(d) * 1000.0 / tick_ms - 1e-9) for d in copies)


class Inbox:
    """Which message a receiver reads: the one rule, for a team in B games and for one runtime agent alike.

    Each sender's message of step t is read from step t + k on, k its latency in ticks (0: at once), if the
    link delivered it and the radio reached the receiver when it was sent. At step `step` a receiver reads,
    of each sender, the freshest such message that is at most `max_age` steps old and not from before its
    game began (`first`). Arrays of any shape ending in the sender axis: (B, N_recv, N_send) in a rollout or
    a training batch, (N_send,) in a runtime agent, which learns the fates one message at a time.
    """

    NEVER = np.iinfo(np.int64).max  # the step a lost message may be read from

    def __init__(self, max_age: int, shape: tuple[int, ...]):
        if max_age < 0:
            raise ValueError(f"max_age must be >= 0, got {max_age}")
        self.max_age, self.shape = max_age, tuple(shape)
        self.ready: dict[int, np.ndarray] = {}  # sent step -> the step each message can be read from
        self.reach: dict[int, np.ndarray] = {}  # sent step -> the radio's verdict (absent: no radio, or not known)

    def _ready(self, step: int) -> np.ndarray:
        r = self.ready.get(step)
        if r is None:
            r = self.ready[step] = np.full(self.shape, self.NEVER, np.int64)
        return r

    def add(self, step: int, arrival: np.ndarray, reach: np.ndarray | None = None, rows=None) -> None:
        """Every message of `step` at once: arrival (TeamLinks.arrival, -1 lost) and the radio's verdict, for
        the games `rows` (the others: nothing)."""
        r = self._ready(step)
        ok = arrival >= 0 if reach is None else (arrival >= 0) & reach
        r[slice(None) if rows is None else rows] = np.where(ok, step + arrival, self.NEVER)
        self.prune(step)

    def arrive(self, step: int, sender: int, ticks: int) -> None:
        """One message of `step` got through its link: readable `ticks` later."""
        self._ready(step)[..., sender] = step + ticks

    def rule(self, step: int, reach: np.ndarray) -> None:
        """The radio's verdict on the messages of `step` (bool, the array's shape), known after they arrive."""
        self.reach[step] = reach

    def reached(self, step: int, sender: int) -> bool:
        """False when the radio is known to have missed the receiver with sender's message of `step`."""
        v = self.reach.get(step)
        return v is None or bool(v[..., sender])

    def read(self, step: int, first=0, rows=slice(None)) -> np.ndarray:
        """The sent step of the message each receiver reads from each sender at `step` (-1: none). `first`: the
        step the receiver's game began (an int, or an array that broadcasts against the senders' axis)."""
        out = None
        for t in sorted(self.ready):  # oldest first: a fresher message that is in overrides it
            if t < step - self.max_age or t > step:
                continue
            ok = self.ready[t][rows] <= step
            if t in self.reach:
                ok &= self.reach[t][rows]
            if not np.isscalar(first) or first > 0:
                ok &= t >= first
            out = np.where(ok, t, -1 if out is None else out)
        if out is None:
            out = np.full(np.empty(self.shape)[rows].shape, -1, np.int64)
        return out

    def prune(self, step: int) -> None:
        """Forget what no receiver at `step` or later can read."""
        for d in (self.ready, self.reach):
            for t in [t for t in d if t < step - self.max_age]:
                del d[t]


# Link draws in training --------------------------------------------------------------------------------
# A training step draws links for several purposes: comm-dropout and the radio on its states, each unrolled
# relay round, and the history behind stale messages. Each (purpose, step, round) gets a link step hashed from
# them, and state b of group g is game g * GROUP_GAMES + b, so no two purposes, steps, groups or rounds of one
# run share a draw (hand-built step numbers did: tests/test_train_draws.py). A state slot keeps its game, so a
# disc range drawn per game (sim.radio) stays the slot's in every round.

DELIVER, RELAY, STALE = 1, 2, 3  # the purposes
GROUP_GAMES = 1 << 32


def train_draws(purpose: int, it: int, group: int, B: int, round: int = 0) -> tuple[np.ndarray, int]:
    """(games (B,), link step): where training step `it` draws the links of `purpose` for group `group`'s
    B states (round: a relay round, or a history step). Independent loss only: a Gilbert-Elliott chain would
    step through every link step up to the hashed one."""
    games = group * GROUP_GAMES + np.arange(B, dtype=np.int64)
    step = _mix(_mix(_mix(purpose) ^ it) ^ round) >> 8  # 56 bits: (step << 4) + draw stays within 64
    return games, int(step)


# One link, one message at a time ----------------------------------------------------------------------

class Link:
    """One (sender -> receiver) link, message by message: the same fates as TeamLinks, in Python ints.

    copies(game, step) -> the delays (s) of the copies that arrive; () when the message is lost. The
    Gilbert-Elliott chain of a game is stepped on to the step asked (over skipped steps too), so a
    receiver that misses messages still draws the same fates for the rest.
    """

    def __init__(self, spec: LinkSpec, seed: int, sender: int, receiver: int):
        self.spec = spec
        self.seed, self.sender, self.receiver = seed & _M64, sender, receiver
        self.game: int | None = None
        self.key = 0
        self.bad, self.at = False, -1  # gilbert: the chain's state at step `at` of `game`

    def _key(self, game: int) -> int:
        if game != self.game:
            self.game, self.key, self.at = game, link_key(self.seed, game, self.sender, self.receiver), -1
        return self.key

    def lost(self, game: int, step: int) -> bool:
        s = self.spec
        if s.drop <= 0.0 or s.drop >= 1.0:
            return s.drop >= 1.0
        key = self._key(game)
        if s.loss == "independent":
            return uniform(key, step, LOSS) < s.drop
        if step < self.at:  # an old step (a late message): its state, from the start of the game
            self.at = -1
        go_bad, stay_bad = _chain(s)
        for t in range(self.at + 1, step + 1):
            self.bad = (uniform(key, 0, START) < s.drop if t == 0
                        else uniform(key, t, LOSS) < (stay_bad if self.bad else go_bad))
        self.at = step
        return self.bad

    def _delay(self, key: int, step: int, copy: int) -> float:
        s = self.spec
        d = s.latency_ms
        if s.jitter_ms:
            d += (2.0 * uniform(key, step, JITTER + copy) - 1.0) * s.jitter_ms
        if s.reorder and uniform(key, step, REORDER + copy) < s.reorder:
            d += s.reorder_ms
        return max(d, 0.0) / 1000.0

    def arrival(self, game: int, step: int, tick_ms: float) -> int:
        """TeamLinks.arrival for this one link: ticks until the message of `step` is read, -1 when lost."""
        return first_tick(self.copies(game, step), tick_ms)

    def copies(self, game: int, step: int) -> tuple[float, ...]:
        if self.lost(game, step):
            return ()
        s = self.spec
        if s.instant:
            return (0.0,)
        key = self._key(game)
        out = (self._delay(key, step, 0),)
        if s.duplicate and uniform(key, step, DUPLICATE) < s.duplicate:
            out += (self._delay(key, step, 1),)
        return out
