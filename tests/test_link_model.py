"""The one link model (sim.link): its batched and per-message views agree, its rates are the configured
ones, and a lockstep run through real agent processes plays exactly the games `trainer eval` plays with the
same link settings."""

import json
import os

import numpy as np
import pytest
from conftest import reference_expert
from typer.testing import CliRunner

from agentnet.launcher import launch
from agentnet.model import load_model
from agentnet.scenario import parse
from sim.link import Link, LinkSpec, TeamLinks
from sim.rollout import rollout
from trainer.cli import app as trainer_app
from trainer.evaluate import team_policy

SPECS = [LinkSpec(drop=0.3), LinkSpec(drop=0.3, loss="gilbert", burst=3.0), LinkSpec(drop=1.0), LinkSpec()]


@pytest.mark.parametrize("spec", SPECS, ids=["independent", "gilbert", "cut", "clean"])
def test_batched_and_per_message_views_agree(spec):
    games, n, steps, seed = [0, 3, 11], 4, 60, 9
    links = TeamLinks(spec, seed, games, n)
    batched = np.stack([links.heard(t) for t in range(steps)])  # (T, B, N, N)
    one = np.ones_like(batched)
    for b, g in enumerate(games):
        for r in range(n):
            for s in range(n):
                if s != r:
                    link = Link(spec, seed, s, r)
                    one[:, b, r, s] = [bool(link.copies(g, t)) for t in range(steps)]
    np.testing.assert_array_equal(batched, one)
    assert batched[:, :, np.arange(n), np.arange(n)].all()  # an agent always has its own message


def test_a_subset_of_games_draws_what_the_whole_batch_draws():
    spec = LinkSpec(drop=0.4, loss="gilbert", burst=4.0)
    full, part = TeamLinks(spec, 2, np.arange(6), 3), TeamLinks(spec, 2, np.arange(6), 3)
    rows = np.array([1, 4])
    for t in range(40):
        np.testing.assert_array_equal(full.heard(t)[rows], part.heard(t, rows))


@pytest.mark.parametrize("drop,burst", [(0.3, 1.0), (0.3, 4.0), (0.6, 8.0)])
def test_batched_rates_and_burst_lengths(drop, burst):
    loss = "independent" if burst == 1.0 else "gilbert"
    links = TeamLinks(LinkSpec(drop=drop, loss=loss, burst=burst), 1, np.arange(40), 5)
    off = ~np.eye(5, dtype=bool)
    lost = np.stack([~links.heard(t)[:, off] for t in range(500)])  # (T, links)
    assert lost.mean() == pytest.approx(drop, abs=0.01)
    starts = (lost[1:] & ~lost[:-1]).sum()  # loss bursts: a bad state's stay, or geometric when independent
    assert lost[1:].sum() / starts == pytest.approx(burst if loss == "gilbert" else 1 / (1 - drop), rel=0.08)


def test_the_seed_and_the_game_change_the_draws():
    spec = LinkSpec(drop=0.5)

    def draws(seed, game):
        return np.stack([TeamLinks(spec, seed, [game], 4).heard(t) for t in range(50)])

    assert np.array_equal(draws(1, 0), draws(1, 0))
    assert not np.array_equal(draws(1, 0), draws(2, 0))
    assert not np.array_equal(draws(1, 0), draws(1, 1))


@pytest.mark.usefixtures("no_leaks")
def test_lockstep_with_bursty_drop_plays_trainer_evals_games(tiny_model, team, tmp_path):
    n, games, seed = 4, 3, 5
    link = {"drop": 0.3, "loss": "gilbert", "burst": 3.0}
    sc = parse({"model": str(tiny_model), "team": team, "n": n, "games": games, "seed": seed, "link": link,
                "agents_per_process": 2}, f"{team}.toml")  # the wire and the in-process handover, 2 processes
    runtime = os.environ.get("ZENOH_RUNTIME")
    run = launch(sc, record=True)
    assert os.environ.get("ZENOH_RUNTIME") == runtime  # a launch leaves the caller's environment as it was
    assert run["link"]["dropped"] > 0.2 * run["link"]["offered"]  # the links really lost messages

    out = tmp_path / "eval.json"
    r = CliRunner().invoke(trainer_app, ["eval", "--model", str(tiny_model), "--sizes", str(n), "--games",
                                         str(games), "--seed", str(seed), "--drop", "0.3", "--loss", "gilbert",
                                         "--burst", "3", "--json", str(out)])
    assert r.exit_code == 0, r.output
    ev = json.loads(out.read_text())["results"][0]["per_game"]
    got = run["results"][0]["per_game"]
    assert [g["policy"] for g in got] == [g["policy"] for g in ev]
    assert [g["expert"] for g in got] == [g["expert"] for g in ev]
    assert [g["expert"] for g in got] == list(reference_expert(n, seed, games))  # the plain solver's expert

    # Game for game, step for step: the same trajectories, and not those of clean links.
    m = load_model(tiny_model)
    spec = LinkSpec(drop=0.3, loss="gilbert", burst=3.0)
    lossy = rollout(n, seed, indices=range(games), policy=team_policy(m.psi, m.mu), fov=m.fov, record=True,
                    link=spec)
    clean = rollout(n, seed, indices=range(games), policy=team_policy(m.psi, m.mu), fov=m.fov, record=True)
    assert run["traj"]["phi"].shape == lossy.traj["phi"].shape
    np.testing.assert_array_equal(run["traj"]["phi"], lossy.traj["phi"])
    assert lossy.traj["phi"].shape != clean.traj["phi"].shape or not np.array_equal(lossy.traj["phi"],
                                                                                     clean.traj["phi"])


# Latency in ticks ----------------------------------------------------------------------------------------

DELAYED = [LinkSpec(latency_ms=50.0, jitter_ms=30.0), LinkSpec(drop=0.3, latency_ms=20.0, jitter_ms=20.0,
                                                                duplicate=0.3, reorder=0.2, reorder_ms=40.0),
           LinkSpec(drop=0.3, loss="gilbert", burst=3.0, jitter_ms=10.0)]


@pytest.mark.parametrize("spec", DELAYED, ids=["jitter", "everything", "gilbert"])
def test_arrival_in_ticks_is_the_same_batched_and_per_message(spec):
    games, n, steps, seed, tick_ms = [0, 5], 4, 40, 3, 20.0
    links = TeamLinks(spec, seed, games, n)
    batched = np.stack([links.arrival(t, tick_ms) for t in range(steps)])  # (T, B, N, N)
    for b, g in enumerate(games):
        for r in range(n):
            for s in range(n):
                want = [0] * steps if s == r else [Link(spec, seed, s, r).arrival(g, t, tick_ms) for t in range(steps)]
                assert batched[:, b, r, s].tolist() == want
    assert (batched >= -1).all() and (batched.max() > 0) and (batched[:, :, 1, 1] == 0).all()
    if spec.drop:
        assert (batched == -1).any()
    if spec.latency_ms == 50.0:  # 20 to 80 ms: read 2 to 4 ticks later (the first tick at or after L)
        off = batched[:, :, ~np.eye(n, dtype=bool)]
        assert off.min() == 2 and off.max() == 4


def test_ticks_of_counts_the_first_tick_at_or_after_the_delay():
    from sim.link import ticks_of

    assert [ticks_of(d, 20.0) for d in (0.0, 0.001, 0.019, 0.020, 0.0200001, 0.059)] == [0, 1, 1, 1, 2, 3]
    np.testing.assert_array_equal(ticks_of(np.array([0.0, 0.02, 0.021]), 20.0), [0, 1, 2])


def test_freshest_reads_the_newest_message_that_has_arrived_within_max_age():
    from sim.link import Inbox

    f = Inbox(3, (1, 2, 2))

    def arr(k):  # one game, receiver 0 hears sender 1 with delay k ticks (-1: lost)
        return np.array([[[0, k], [0, 0]]])

    seen = []
    for t, k in enumerate([2, 0, -1, 3, 1, -1, -1, -1, -1]):
        f.add(t, arr(k))
        seen.append(int(f.read(t)[0, 0, 1]))
        assert f.read(t)[0, 0, 0] == t  # an agent's own message: always this step's
    # step 0's message is read from step 2 on, step 1's at once; step 3's (3 ticks) would be read at 6, but step
    # 4's (1 tick) is fresher and in at 5; at 8, step 4's is 4 steps old: nothing
    assert seen == [-1, 1, 1, 1, 1, 4, 4, 4, -1]


def test_eval_with_latency_reads_older_messages_and_is_reproducible(tiny_model, tmp_path):
    n, games, seed = 4, 3, 2
    m = load_model(tiny_model)
    pol = team_policy(m.psi, m.mu)
    base = rollout(n, seed, indices=range(games), policy=pol, fov=m.fov, record=True)

    def ages(**kw):
        """The rollout with these link settings, and at each step the age (step - the step of the message read,
        -1 for none) of what each receiver reads from each teammate: Observation.heard_step, as the policy got it."""
        seen = []

        def spy(obs):
            assert obs.heard_step is not None and obs.max_age == kw["max_age"]
            off = ~np.eye(n, dtype=bool)[None].repeat(len(obs.rows), 0)
            hs = obs.heard_step[off]
            seen.append((obs.step, np.where(hs >= 0, obs.step - hs, -1)))
            own = obs.heard_step[:, np.arange(n), np.arange(n)]
            assert (own == obs.step).all()  # its own message: always this step's
            return pol(obs)

        res = rollout(n, seed, indices=range(games), policy=spy, fov=m.fov, record=True, tick_ms=20.0, **kw)
        return res, seen

    # No delay, through the inbox (max_age 4: older messages may be read, so one is built): every teammate's
    # message of this very step is read, and the games are those without ticks.
    same, seen = ages(link=LinkSpec(), max_age=4)
    assert all((a == 0).all() for _, a in seen)
    np.testing.assert_array_equal(same.traj["phi"], base.traj["phi"])
    # 10-70 ms at 20 ms ticks: read 1 to 4 steps later (the first tick at or after the delay), never this step's,
    # never past max_age; once a first message is in, each later step reads one
    spec = LinkSpec(latency_ms=40.0, jitter_ms=30.0)
    late, seen = ages(link=spec, max_age=4)
    got = np.concatenate([a for _, a in seen])
    assert set(np.unique(got).tolist()) <= {-1, 1, 2, 3, 4} and {1, 4} <= set(got.tolist())
    assert all((a >= 1).all() for t, a in seen if t >= 4)
    again = rollout(n, seed, indices=range(games), policy=pol, fov=m.fov, record=True, link=spec, tick_ms=20.0,
                    max_age=4)
    np.testing.assert_array_equal(late.traj["phi"], again.traj["phi"])
    # a fixed 100 ms: every teammate's message is read 5 steps after it was said, none sooner
    slow, seen = ages(link=LinkSpec(latency_ms=100.0), max_age=6)
    for t, a in seen:
        assert (a == (5 if t >= 5 else -1)).all(), (t, a)
    assert slow.traj["phi"].shape != base.traj["phi"].shape or not np.array_equal(slow.traj["phi"], base.traj["phi"])
    assert late.traj["phi"].shape != base.traj["phi"].shape or not np.array_equal(late.traj["phi"], base.traj["phi"])

    out = tmp_path / "eval.json"
    r = CliRunner().invoke(trainer_app, ["eval", "--model", str(tiny_model), "--sizes", str(n), "--games", str(games),
                                         "--seed", str(seed), "--latency-ms", "40", "--jitter-ms", "30", "--max-age",
                                         "4", "--json", str(out)])
    assert r.exit_code == 0, r.output
    res = json.loads(out.read_text())
    assert res["tick_ms"] == 20.0 and res["max_age"] == 4 and res["link"]["latency_ms"] == 40.0
    lat = rollout(n, seed, indices=range(games), policy=pol, fov=m.fov, link=spec, tick_ms=20.0, max_age=4)
    assert [g["policy"] for g in res["results"][0]["per_game"]] == lat.captures.tolist()
    bad = CliRunner().invoke(trainer_app, ["eval", "--model", "engineered", "--sizes", "3", "--games", "1",
                                           "--latency-ms", "40"])
    assert bad.exit_code == 2 and "learned models" in bad.output


def test_lockstep_with_latency_in_ticks_plays_trainer_evals_games(tiny_model, team):
    """Delays of 10-70 ms at 20 ms ticks, duplicates, reordering and drop: each agent process reads the freshest
    message that has arrived, up to 4 ticks old, and the launch plays the games `trainer eval` plays."""
    n, games, seed = 4, 3, 8
    link = {"drop": 0.2, "latency_ms": 40.0, "jitter_ms": 30.0, "duplicate": 0.2, "reorder": 0.1, "reorder_ms": 20.0}
    sc = parse({"model": str(tiny_model), "team": team, "n": n, "games": games, "seed": seed, "link": link,
                "max_age": 4, "tick_ms": 20.0, "agents_per_process": 2}, f"{team}.toml")
    run = launch(sc, record=True)
    m = load_model(tiny_model)
    ref = rollout(n, seed, indices=range(games), policy=team_policy(m.psi, m.mu), fov=m.fov, record=True,
                  link=LinkSpec(**link), tick_ms=20.0, max_age=4)
    assert [g["policy"] for g in run["results"][0]["per_game"]] == ref.captures.tolist()
    assert run["traj"]["phi"].shape == ref.traj["phi"].shape
    np.testing.assert_array_equal(run["traj"]["phi"], ref.traj["phi"])
    assert run["missing_acts"] == {} and run["drops"].get("late", 0) == 0  # delays are ticks, not losses
    assert run["link"]["dropped"] > 0 and run["link"]["duplicated"] > 0
    # ... and not the games of a link without delays
    quick = rollout(n, seed, indices=range(games), policy=team_policy(m.psi, m.mu), fov=m.fov, record=True,
                    link=LinkSpec(drop=0.2), tick_ms=20.0, max_age=4)
    assert quick.traj["phi"].shape != ref.traj["phi"].shape or not np.array_equal(quick.traj["phi"], ref.traj["phi"])
