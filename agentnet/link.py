"""Lossy-link emulation (DESIGN.md section 6), applied where a message arrives.

Radio loss is per receiver, so a link is one (sender -> receiver) pair with its own seeded draws: a
run is reproducible and one link's losses do not shift another's. Per message, a link
decides drop or deliver, the delay (latency + uniform jitter), a duplicate copy, and a reorder
(the message is held back `reorder_ms` so later ones overtake it).

Loss models:
    independent   each message is dropped with probability `drop`
    gilbert       Gilbert-Elliott: a good state that delivers and a bad state that drops; the chain
                  is set so the long-run loss rate is `drop` and a loss burst lasts `burst` messages
                  on average (p_bad->good = 1/burst, p_good->bad = drop/(1-drop)/burst).
A partition is drop 1.0 between groups.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

LOSS_MODELS = ("independent", "gilbert")


@dataclass(frozen=True)
class LinkSpec:
    drop: float = 0.0  # long-run probability that a message is lost
    loss: str = "independent"  # or "gilbert"
    burst: float = 1.0  # gilbert: mean loss-burst length, in messages
    latency_ms: float = 0.0
    jitter_ms: float = 0.0  # delay is uniform in latency +- jitter (never below 0)
    duplicate: float = 0.0  # probability of a second copy
    reorder: float = 0.0  # probability that a message is held back by reorder_ms
    reorder_ms: float = 20.0

    def validate(self, where: str = "link") -> LinkSpec:
        """Raise ValueError naming the field (`where`.field) for a bad value."""
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "loss":
                if v not in LOSS_MODELS:
                    raise ValueError(f"{where}.loss must be one of {', '.join(LOSS_MODELS)}, got {v!r}")
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or v != v:
                raise ValueError(f"{where}.{f.name} must be a number, got {v!r}")
        for name in ("drop", "duplicate", "reorder"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{where}.{name} must be in [0, 1], got {getattr(self, name)!r}")
        for name in ("latency_ms", "jitter_ms", "reorder_ms"):
            if not 0.0 <= getattr(self, name) <= 60_000:
                raise ValueError(f"{where}.{name} must be in [0, 60000] ms, got {getattr(self, name)!r}")
        if self.burst < 1.0:
            raise ValueError(f"{where}.burst must be >= 1 message, got {self.burst!r}")
        if self.loss == "gilbert" and self.drop < 1.0 and self.drop / (1.0 - self.drop) > self.burst:
            need = self.drop / (1.0 - self.drop)
            raise ValueError(f"{where}.burst must be >= drop/(1-drop) = {need:.3g} for gilbert loss at "
                             f"drop {self.drop}, got {self.burst!r}")
        return self

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict, where: str = "link") -> LinkSpec:
        names = {f.name for f in fields(cls)}
        for k in d:
            if k not in names:
                raise ValueError(f"{where}.{k} is not a link setting (known: {', '.join(sorted(names))})")
        return cls(**d).validate(where)


RULE_KEYS = ("from", "to")


def resolve(base: LinkSpec, rules: list[dict], sender: int, receiver: int) -> LinkSpec:
    """The spec of link sender -> receiver: `base`, then every matching rule in order.
    A rule is {"from": [ids] (absent: all), "to": [ids] (absent: all), <LinkSpec fields>}."""
    spec = base
    for r in rules:
        if ("from" in r and sender not in r["from"]) or ("to" in r and receiver not in r["to"]):
            continue
        spec = replace(spec, **{k: v for k, v in r.items() if k not in RULE_KEYS})
    return spec


def check_rules(rules: list, where: str = "links") -> list[dict]:
    """Validate link rules (scenario or ctl); raise ValueError naming the field."""
    if not isinstance(rules, list):
        raise ValueError(f"{where} must be a list of link rules")
    for n, r in enumerate(rules):
        w = f"{where}[{n}]"
        if not isinstance(r, dict):
            raise ValueError(f"{w} must be a table")
        for k in RULE_KEYS:
            if k in r and (not isinstance(r[k], list)
                           or not all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in r[k])):
                raise ValueError(f"{w}.{k} must be a list of agent ids")
        LinkSpec.from_dict({k: v for k, v in r.items() if k not in RULE_KEYS}, w)
        resolve(LinkSpec(), [r], 0, 0).validate(w)
    return rules


_M64 = (1 << 64) - 1
AT_ONCE = (0.0,)  # Link.offer: one copy, no delay


def _mix(x: int) -> int:
    """splitmix64's finalizer: a well-spread 64-bit hash."""
    x = (x + 0x9E3779B97F4A7C15) & _M64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _M64
    return x ^ (x >> 31)


class Link:
    """One emulated (sender -> receiver) link.

    Every random draw is a hash of (seed, sender, receiver, tick, draw), so the fate of the message of
    tick t never depends on which other messages the receiver happened to see (a consumed or restarted
    agent, a late joiner). The Gilbert-Elliott chain steps once per tick, over skipped ticks too.
    """

    CATCH_UP = 10_000  # a chain further behind than this restarts from its long-run state

    def __init__(self, spec: LinkSpec, seed: int, sender: int, receiver: int):
        self.spec = spec  # sets self.clean too
        self.key = _mix(_mix(_mix(seed & _M64) ^ (sender + 1)) ^ (receiver + 1) << 8)
        self.bad = False  # Gilbert-Elliott state at state_tick
        self.state_tick = -1
        self.auto = 0  # the next tick for offer() calls that give none
        self.offered = 0
        self.dropped = 0
        self.duplicated = 0
        self.expected = 0.0  # sum of the configured drop over offered messages

    @property
    def spec(self) -> LinkSpec:
        return self._spec

    @spec.setter
    def spec(self, spec: LinkSpec) -> None:
        self._spec = spec
        # A perfect link (most of them, most runs) delivers one copy at once without a draw.
        self.clean = not (spec.drop or spec.latency_ms or spec.jitter_ms or spec.reorder or spec.duplicate)

    def _u(self, tick: int, draw: int) -> float:
        return _mix(self.key ^ _mix((tick << 4) + draw)) / 18446744073709551616.0  # 2**64

    def _lost(self, tick: int) -> bool:
        s = self.spec
        if s.loss == "independent":
            return s.drop > 0.0 and self._u(tick, 0) < s.drop  # a clean link needs no draw (u < 0 never holds)
        if s.drop >= 1.0 or s.drop <= 0.0:
            self.bad, self.state_tick = s.drop >= 1.0, max(self.state_tick, tick)
            return self.bad
        if tick > self.state_tick:
            go_bad, stay_bad = s.drop / (1.0 - s.drop) / s.burst, 1.0 - 1.0 / s.burst
            first = max(self.state_tick + 1, tick - self.CATCH_UP)
            if first > self.state_tick + 1:
                self.bad = self._u(first, 1) < s.drop
            for t in range(first, tick + 1):
                self.bad = self._u(t, 0) < (stay_bad if self.bad else go_bad)
            self.state_tick = tick
        return self.bad

    def _delay(self, tick: int, copy: int) -> float:
        s = self.spec
        d = s.latency_ms
        if s.jitter_ms:
            d += (2.0 * self._u(tick, 2 + 2 * copy) - 1.0) * s.jitter_ms
        if s.reorder and self._u(tick, 3 + 2 * copy) < s.reorder:
            d += s.reorder_ms
        return max(d, 0.0) / 1000.0

    def offer(self, tick: int | None = None) -> tuple[float, ...]:
        """The message of `tick` arrives: the delays (s) of the copies to deliver; () when it is lost."""
        if tick is None:
            tick = self.auto
        self.auto = tick + 1
        self.offered += 1
        if self.clean:
            if self._spec.loss != "independent":
                self._lost(tick)  # keeps the chain's state in step (never a loss at drop 0)
            return AT_ONCE
        self.expected += self.spec.drop
        if self._lost(tick):
            self.dropped += 1
            return ()
        s = self.spec
        if not (s.latency_ms or s.jitter_ms or s.reorder or s.duplicate):
            return AT_ONCE  # no extra draws
        copies = (self._delay(tick, 0),)
        if s.duplicate and self._u(tick, 1) < s.duplicate:
            self.duplicated += 1
            copies += (self._delay(tick, 1),)
        return copies


class Inbound:
    """All links into one receiver: a default spec plus rules, links made on first use."""

    def __init__(self, receiver: int, seed: int = 0, base: LinkSpec | None = None, rules: list[dict] | None = None):
        self.receiver = receiver
        self.seed = seed
        self.base = base or LinkSpec()
        self.rules = rules or []
        self.links: dict[int, Link] = {}

    def configure(self, base: LinkSpec, rules: list[dict], seed: int | None = None) -> None:
        """New settings; existing links keep their chain state and counters (a mid-run change)."""
        self.base, self.rules = base, rules
        if seed is not None and seed != self.seed:
            self.seed, self.links = seed, {}
        for s, link in self.links.items():
            link.spec = resolve(base, rules, s, self.receiver)

    def link(self, sender: int) -> Link:
        link = self.links.get(sender)
        if link is None:
            link = Link(resolve(self.base, self.rules, sender, self.receiver), self.seed, sender, self.receiver)
            self.links[sender] = link
        return link

    def stats(self) -> dict:
        offered = sum(x.offered for x in self.links.values())
        dropped = sum(x.dropped for x in self.links.values())
        return {"offered": offered, "dropped": dropped,
                "expected_drops": sum(x.expected for x in self.links.values()),
                "duplicated": sum(x.duplicated for x in self.links.values()),
                "per_sender": {str(s): [x.offered, x.dropped] for s, x in sorted(self.links.items())}}
