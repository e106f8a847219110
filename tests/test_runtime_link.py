"""Lossy-link emulation (agentnet.link over sim.link): measured behaviour matches the configured one, seeded."""

import pytest

from agentnet.link import Inbound, Link, LinkSpec, check_rules, resolve
from agentnet.scenario import partition_rules

N = 20000


def run(spec: LinkSpec, n: int = N, seed: int = 1) -> tuple[Link, list]:
    link = Link(spec.validate(), seed, 0, 1)
    return link, [link.offer(0, t) for t in range(n)]


@pytest.mark.parametrize("drop", [0.0, 0.1, 0.3, 0.5, 0.9, 1.0])
def test_independent_drop_rate(drop):
    link, out = run(LinkSpec(drop=drop))
    lost = sum(not c for c in out) / N
    assert abs(lost - drop) < 4 * (drop * (1 - drop) / N) ** 0.5 + 1e-9
    assert link.dropped == sum(not c for c in out) and link.offered == N
    assert link.expected == pytest.approx(drop * N)


@pytest.mark.parametrize("drop,burst", [(0.3, 1.0), (0.3, 5.0), (0.5, 10.0), (0.9, 20.0)])
def test_gilbert_rate_and_burst_length(drop, burst):
    _, out = run(LinkSpec(drop=drop, loss="gilbert", burst=burst), n=200_000)
    lost = [not c for c in out]
    runs, cur = [], 0
    for x in lost:
        if x:
            cur += 1
        elif cur:
            runs.append(cur)
            cur = 0
    assert sum(lost) / len(lost) == pytest.approx(drop, abs=0.02)
    assert sum(runs) / len(runs) == pytest.approx(burst, rel=0.1)


def test_latency_jitter_duplicate_reorder():
    spec = LinkSpec(latency_ms=20, jitter_ms=5, duplicate=0.2, reorder=0.1, reorder_ms=30)
    link, out = run(spec)
    delays = [d for c in out for d in c]
    assert all(c for c in out)  # no loss configured
    assert sum(len(c) == 2 for c in out) / N == pytest.approx(0.2, abs=0.015)
    assert link.duplicated == sum(len(c) == 2 for c in out)
    plain = [d for d in delays if d < 0.04]
    held = [d for d in delays if d >= 0.04]
    assert min(plain) >= 0.015 - 1e-9 and max(plain) <= 0.025 + 1e-9
    assert len(held) / len(delays) == pytest.approx(0.1, abs=0.015)
    assert sum(plain) / len(plain) == pytest.approx(0.020, abs=0.0005)


def test_seeded_and_independent_per_link():
    def pattern(seed, sender):
        link = Link(LinkSpec(drop=0.5), seed, sender, 1)
        return [bool(link.offer(0, t)) for t in range(200)]

    assert pattern(7, 0) == pattern(7, 0)
    assert pattern(7, 0) != pattern(7, 2)
    assert pattern(7, 0) != pattern(8, 0)


@pytest.mark.parametrize("spec", [LinkSpec(drop=0.4), LinkSpec(drop=0.4, loss="gilbert", burst=4.0),
                                  LinkSpec(drop=0.2, jitter_ms=5, duplicate=0.3)])
def test_a_steps_fate_does_not_depend_on_other_messages(spec):
    """A receiver that misses some steps (consumed, restarted, joined late) sees the same fate for the rest,
    and a game's fates do not depend on the games played before it."""
    every, some = Link(spec, 3, 1, 2), Link(spec, 3, 1, 2)
    all_steps = {(g, t): every.offer(g, t) for g in (4, 5) for t in range(300)}
    assert all(some.offer(5, t) == all_steps[5, t] for t in range(0, 300, 7))
    assert [all_steps[4, t] for t in range(300)] != [all_steps[5, t] for t in range(300)]


def test_rules_partitions_and_mid_run_change():
    rules = partition_rules([[0, 1], [2, 3]])
    assert resolve(LinkSpec(drop=0.1), rules, 0, 1).drop == 0.1
    assert resolve(LinkSpec(drop=0.1), rules, 0, 2).drop == 1.0
    assert resolve(LinkSpec(drop=0.1), rules, 3, 1).drop == 1.0
    inbound = Inbound(2, seed=3)
    assert all(inbound.link(0).offer(0, t) for t in range(50))
    inbound.configure(LinkSpec(), rules)
    assert not any(inbound.link(0).offer(0, t) for t in range(50, 100))
    assert all(inbound.link(3).offer(0, t) for t in range(50))
    st = inbound.stats()
    assert (st["offered"], st["dropped"], st["per_sender"]["0"]) == (150, 50, [100, 50])


@pytest.mark.parametrize("kw,field", [
    ({"drop": 1.5}, "link.drop"), ({"drop": -0.1}, "link.drop"), ({"loss": "wild"}, "link.loss"),
    ({"burst": 0.5}, "link.burst"), ({"latency_ms": -1}, "link.latency_ms"), ({"duplicate": 2}, "link.duplicate"),
    ({"drop": 0.9, "loss": "gilbert", "burst": 2}, "link.burst"), ({"jitter_ms": "5"}, "link.jitter_ms"),
])
def test_bad_settings_name_the_field(kw, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        LinkSpec(**kw).validate()


def test_bad_rules():
    with pytest.raises(ValueError, match=r"links\[0\]\.from"):
        check_rules([{"from": [-1], "drop": 1.0}])
    with pytest.raises(ValueError, match=r"links\[1\]\.dorp"):
        check_rules([{"drop": 1.0}, {"dorp": 1.0}])
