"""The runtime's emulated links (docs/design.md, section 6), applied where a message arrives.

What a link does to a message (loss, bursts, duplicates, delays) is decided by sim.link, the project's
one link model, keyed by (link seed, game index, step within the game, sender, receiver): a lockstep run
draws the very deliveries `trainer eval` draws for the same games. This module keeps what only the
runtime has: per-link rules and mid-run faults (a partition is drop 1.0 between groups), the wall-clock
timers of delayed copies, and the counters of every link.
"""

from __future__ import annotations

import heapq
import itertools
from dataclasses import replace

from sim import link as model
from sim.link import LOSS_MODELS, LinkSpec

__all__ = ["LOSS_MODELS", "LinkSpec", "Link", "Inbound", "resolve", "check_rules"]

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


AT_ONCE = (0.0,)  # Link.offer: one copy, no delay


class Link:
    """One emulated (sender -> receiver) link: sim.link's fates and this link's counters."""

    def __init__(self, spec: LinkSpec, seed: int, sender: int, receiver: int):
        self.fate = model.Link(spec, seed, sender, receiver)
        self.spec = spec  # sets self.clean too
        self.offered = 0
        self.dropped = 0
        self.duplicated = 0
        self.expected = 0.0  # sum of the configured drop over offered messages

    @property
    def spec(self) -> LinkSpec:
        return self.fate.spec

    @spec.setter
    def spec(self, spec: LinkSpec) -> None:
        # A changed link draws as if it had always had the new spec (its chain restarts from the game's start).
        self.fate.spec, self.fate.at = spec, -1
        # A perfect link (most of them, most runs) delivers one copy at once without a draw.
        self.clean = not spec.drop and spec.instant

    def offer(self, game: int, step: int) -> tuple[float, ...]:
        """The message of `step` of game `game` arrives: the delays (s) of its copies; () when it is lost."""
        self.offered += 1
        if self.clean:
            return AT_ONCE
        self.expected += self.spec.drop
        copies = self.fate.copies(game, step)
        if not copies:
            self.dropped += 1
        elif len(copies) > 1:
            self.duplicated += 1
        return copies


class Inbound:
    """All links into one receiver (a default spec plus rules; links made on first use) and the delayed
    copies on their way through them."""

    def __init__(self, receiver: int, seed: int = 0, base: LinkSpec | None = None, rules: list[dict] | None = None):
        self.receiver = receiver
        self.seed = seed
        self.base = base or LinkSpec()
        self.rules = rules or []
        self.links: dict[int, Link] = {}
        self.pending: list = []  # heap of (due, n, sender, tick, message): delayed copies
        self.order = itertools.count()  # n: ties in the heap go in arrival order
        self.log: list | None = None  # a recorded run: (sender, tick, copies' delays) of every offer, in order

    def configure(self, base: LinkSpec, rules: list[dict], seed: int | None = None) -> None:
        """New settings; existing links keep their counters (a mid-run change)."""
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

    def offer(self, sender: int, game: int, step: int, tick: int, msg: bytes, arrived: float) -> int | None:
        """sender's message of `tick` (step `step` of game index `game`) arrives at `arrived` (monotonic s):
        None when its link loses it, else how many copies arrive now (the rest wait for `due`)."""
        copies = self.link(sender).offer(game, step)
        if self.log is not None:
            self.log.append((sender, tick, copies))
        if not copies:
            return None
        now = 0
        for d in copies:
            if d == 0.0:
                now += 1
            else:
                heapq.heappush(self.pending, (arrived + d, next(self.order), sender, tick, msg))
        return now

    def arrival(self, sender: int, game: int, step: int, tick: int, tick_ms: float) -> int | None:
        """Latency in ticks (lockstep): sender's message of `tick` is read `k` ticks later (its first copy;
        sim.link.first_tick); None when its link loses it. No timer: the tick it is read at is the agent's to keep."""
        copies = self.link(sender).offer(game, step)
        if self.log is not None:
            self.log.append((sender, tick, copies))
        k = model.first_tick(copies, tick_ms)
        return None if k < 0 else k

    def next_due(self) -> float:
        return self.pending[0][0] if self.pending else float("inf")

    def due(self, now: float) -> list[tuple[int, int, bytes]]:
        """The delayed copies due by `now`: (sender, tick, message), in order of arrival."""
        out = []
        while self.pending and self.pending[0][0] <= now:
            _, _, s, tick, m = heapq.heappop(self.pending)
            out.append((s, tick, m))
        return out

    def late(self, tick: int, deadline: float) -> list[int]:
        """Lockstep: the senders of the delayed copies of `tick` due after `deadline` (one per copy), taken
        off the queue: they will be late."""
        late, keep = [], []
        for item in self.pending:
            (late if item[3] == tick and item[0] > deadline else keep).append(item)
        if late:
            self.pending = keep
            heapq.heapify(self.pending)
        return [item[2] for item in late]

    def clear(self) -> None:
        self.pending = []

    def stats(self) -> dict:
        offered = sum(x.offered for x in self.links.values())
        dropped = sum(x.dropped for x in self.links.values())
        return {"offered": offered, "dropped": dropped,
                "expected_drops": sum(x.expected for x in self.links.values()),
                "duplicated": sum(x.duplicated for x in self.links.values()),
                "per_sender": {str(s): [x.offered, x.dropped] for s, x in sorted(self.links.items())}}
