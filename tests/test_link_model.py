"""The one link model (sim.link): its batched and per-message views agree, its rates are the configured
ones, and a lockstep run through real agent processes plays exactly the games `trainer eval` plays with the
same link settings."""

import json
import os

import numpy as np
import pytest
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
    sc = parse({"model": str(tiny_model), "team": team, "n": n, "games": games, "seed": seed, "link": link},
               f"{team}.toml")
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
