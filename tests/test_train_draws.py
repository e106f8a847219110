"""Training draws its links for each purpose of a step (comm-dropout and the radio on the states, each relay round,
the history behind stale messages) from keys of their own (sim.link.train_draws): no two purposes, steps, groups
or rounds of a run share a draw, so their loss masks are independent."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

import trainer.train as tt
from sim.link import DELIVER, RELAY, STALE, train_draws
from trainer.train import TrainConfig


def test_no_two_purposes_steps_groups_or_rounds_share_a_draw(monkeypatch):
    used: dict[tuple, set] = defaultdict(set)  # (game, link step) -> the draws (one lost() call each) that used it
    caller: list = [None]
    made = iter(range(1 << 30))

    class Spy(tt.TeamLinks):
        def __init__(self, spec, seed, games, n):
            super().__init__(spec, seed, games, n)
            self.games = np.asarray(games).tolist()

        def lost(self, step, rows=slice(None)):
            who = (caller[0], next(made))  # every call is one purpose's draw of one step
            for g in self.games:
                used[g, step].add(who)
            return super().lost(step, rows)

    monkeypatch.setattr(tt, "TeamLinks", Spy)
    cfg = TrainConfig(comm_dropout=0.3, relay=True, rounds=3, radio="disc:0.5-2.0", iters=20)
    stale = TrainConfig(comm_dropout=0.3, latency_ms="20-100", max_age=4)
    rng = np.random.default_rng(0)
    depth = set()
    for it in range(12):
        for group, B in enumerate((16, 9, 16, 5)):  # groups of other sizes, as --max-agents makes them
            phi = rng.uniform(0, 2 * np.pi, (B, 4))
            caller[0] = "deliver"
            tt.delivered(cfg, it, group, phi)
            caller[0] = "relay"  # each round its own draw
            depth.add(len(tt.relay_rounds(cfg, it, group, phi)))
            caller[0] = "stale"  # each history step its own draw
            tt.ages(stale, it, group, np.ones((B, stale.max_age + 1), bool), 4)
    assert depth == {1, 2, 3}
    shared = {k: v for k, v in used.items() if len(v) > 1}
    assert not shared, f"{len(shared)} (game, link step) draws are shared, e.g. {next(iter(shared.items()))}"
    assert len(used) > 4000


def test_draw_keys_are_distinct_and_a_slot_keeps_its_game():
    steps = {train_draws(p, it, 0, 1, r)[1] for p in (DELIVER, RELAY, STALE) for it in range(200) for r in range(12)}
    assert len(steps) == 3 * 200 * 12
    assert max(steps) < 1 << 56  # (step << 4) + draw stays within 64 bits
    g0, _ = train_draws(DELIVER, 5, 3, 8)
    g1, _ = train_draws(RELAY, 9, 3, 8, 2)
    assert g0.tolist() == g1.tolist()  # a state slot is one game in every purpose: its disc range stays
    assert not set(train_draws(DELIVER, 5, 2, 1 << 20)[0].tolist()) & set(g0.tolist())  # groups never overlap
