"""The matching expert: maximum cardinality, best total margin, exact assignment, and games."""

import expert_reference as plain
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

import sim.expert
from sim.expert import _hungarian, assign, expert_actions
from sim.oneonone import EPS, chase, heading, pair_values
from sim.rollout import rollout


def random_team(rng, B, N, M, r_lo=1.05, r_hi=3.0, p_mask=0.8):
    phi = rng.uniform(-np.pi, np.pi, (B, N))
    theta = rng.uniform(-np.pi, np.pi, (B, M))
    r = rng.uniform(r_lo, r_hi, (B, M))
    p = np.stack([r * np.cos(theta), r * np.sin(theta)], -1)
    dm = rng.random((B, N)) < p_mask
    im = rng.random((B, M)) < p_mask
    return phi, p, dm, im


SIZES = [(1, 1), (1, 4), (4, 1), (2, 5), (5, 2), (3, 7), (7, 3), (6, 9), (9, 6), (9, 9), (12, 15)]


@pytest.mark.parametrize("N, M", SIZES)
def test_matching_is_maximum_and_margin_optimal(N, M):
    rng = np.random.default_rng(N * 100 + M)
    B = 60
    phi, p, dm, im = random_team(rng, B, N, M)
    p[~im] = np.nan  # masked slots may hold garbage
    j = assign(phi, p, dm, im)
    assert j.shape == (B, N)
    V = pair_values(phi, np.where(im[..., None], p, 2.0))
    win = (V < EPS) & dm[:, :, None] & im[:, None, :]
    for b in range(B):
        rows = np.flatnonzero(j[b] >= 0)
        cols = j[b, rows]
        # A valid matching on win edges: distinct intruders, live agents only.
        assert len(set(cols)) == len(cols)
        assert win[b, rows, cols].all()
        # Cardinality equals scipy's maximum bipartite matching.
        ref = maximum_bipartite_matching(csr_matrix(win[b].astype(np.int8)), perm_type="column")
        assert len(rows) == (ref >= 0).sum()
        # The total margin is scipy's optimum on the same cost (cardinality first, then margin).
        margin = np.where(win[b], EPS - V[b], 0.0)
        big = 1.0 + max(N, M) * margin.max()
        cost = np.where(win[b], -(big + margin), 0.0)
        r_, c_ = linear_sum_assignment(cost)
        assert cost[rows, cols].sum() == pytest.approx(cost[r_, c_].sum(), abs=1e-9)
        assert margin[rows, cols].sum() == pytest.approx(margin[r_, c_][win[b, r_, c_]].sum(), abs=1e-9)


@pytest.mark.parametrize("K", [1, 2, 5, 9, 16])
def test_hungarian_is_exact(K):
    rng = np.random.default_rng(K)
    cost = rng.normal(size=(200, K, K))
    cost[rng.random(cost.shape) < 0.5] = 0.0  # many ties, as in the expert's cost
    cost[:50] = np.round(cost[:50])  # integer costs: heavy ties
    col = _hungarian(cost)
    np.testing.assert_array_equal(col, plain.hungarian(cost))
    assert all(len(set(c)) == K for c in col)  # a permutation
    ours = np.take_along_axis(cost, col[..., None], 2).sum((1, 2))
    ref = np.array([c[linear_sum_assignment(c)].sum() for c in cost])
    np.testing.assert_allclose(ours, ref, atol=1e-9)


@pytest.mark.parametrize("N, M", [(9, 9), (3, 7), (7, 3), (12, 15)])
def test_fast_expert_matches_the_plain_one_tie_for_tie(N, M):
    # Swapping two defenders that run the same way round leaves the total margin unchanged, so
    # many states have exactly tied optima and rounding picks the label: exact agreement needs
    # the same arithmetic, which is what this checks.
    rng = np.random.default_rng(7 * N + M)
    phi, p, dm, im = random_team(rng, 600, N, M)
    V = plain.pair_values(phi, p)
    np.testing.assert_array_equal(pair_values(phi, p), V)
    for masks in [(None, None), (dm, im)]:
        np.testing.assert_array_equal(assign(phi, p, *masks), plain.assign(phi, p, *masks))
    win = V < EPS
    margin = np.where(win, EPS - V, 0.0)
    K = max(N, M)
    cost = np.zeros((600, K, K))
    cost[:, :N, :M] = np.where(win, -(1.0 + K * margin.max() + margin), 0.0)
    np.testing.assert_array_equal(_hungarian(cost), plain.hungarian(cost))


def test_chunked_and_unchunked_give_identical_results(monkeypatch):
    rng = np.random.default_rng(8)
    phi, p, dm, im = random_team(rng, 1000, 9, 9)
    whole = assign(phi, p, dm, im), *expert_actions(phi, p, dm, im)
    assert 1000 <= sim.expert.CHUNK  # one chunk above
    for chunk in (1, 37, 256):
        monkeypatch.setattr(sim.expert, "CHUNK", chunk)
        for got, want in zip((assign(phi, p, dm, im), *expert_actions(phi, p, dm, im)), whole, strict=True):
            np.testing.assert_array_equal(got, want)


def test_expert_actions_chase_matched_intruder_and_others_hold():
    rng = np.random.default_rng(5)
    phi, p, dm, im = random_team(rng, 200, 6, 4)
    act, employed = expert_actions(phi, p, dm, im)
    j = assign(phi, p, dm, im)
    np.testing.assert_array_equal(employed, j >= 0)
    assert np.all(act[~employed] == 0) and np.isin(act, [-1, 0, 1]).all()
    pj = np.take_along_axis(p, np.maximum(j, 0)[..., None], 1)
    np.testing.assert_array_equal(act[employed], chase(phi, heading(phi, pj), 0.005)[employed])


def test_unbatched_and_empty_inputs():
    j = assign(np.array([0.0, np.pi]), np.array([[2.0, 0.0], [-1.2, 0.0]]))
    assert j.tolist() == [0, 1]
    assert assign(np.zeros(3), np.zeros((0, 2))).tolist() == [-1, -1, -1]
    assert assign(np.zeros((2, 0)), np.full((2, 3, 2), 2.0)).shape == (2, 0)


@pytest.mark.parametrize("n, seed", [(1, 3), (2, 4), (3, 7), (4, 5), (5, 1)])
def test_rollout_expert_plays_the_plain_reference_experts_games(n, seed):
    """sim.rollout's expert (the column trainer eval and the simulator report) against the expert played
    another way: one game at a time, each step's matching from the plain reference solver (conftest)."""
    from conftest import reference_expert

    games = 4
    np.testing.assert_array_equal(rollout(n, seed, games=games).captures, reference_expert(n, seed, games))


def test_expert_games_capture_at_least_initial_matching():
    ok, total = 0, 0
    for n in range(1, 16):
        res = rollout(n, seed=11, games=12)
        ok += int((res.captures >= res.initial_matching).sum())
        total += len(res.captures)
        assert np.all(res.captures + res.breaches == n)
    assert ok / total >= 0.98, f"{ok}/{total}"


@pytest.mark.parametrize(
    "args, msg",
    [
        ((np.zeros(2), np.full((2, 3, 2), 2.0)), "leading dimensions"),
        ((np.zeros((2, 2)), np.full((2, 3), 2.0)), "shape"),
        ((np.float64(0.0), np.full((3, 2), 2.0)), "shape"),
        ((np.zeros(2), np.full((3, 2), 0.5)), "outside the unit disc"),
        ((np.array([0.0, np.nan]), np.full((3, 2), 2.0)), "NaN"),
        ((np.zeros(2), np.array([[2.0, np.nan]])), "NaN"),
        ((np.zeros(2), np.full((3, 2), 2.0), np.ones(3, bool)), "defender_mask"),
        ((np.zeros(2), np.full((3, 2), 2.0), None, np.ones(2, bool)), "intruder_mask"),
    ],
)
def test_bad_inputs(args, msg):
    with pytest.raises(ValueError, match=msg):
        assign(*args)
    with pytest.raises(ValueError, match=msg):
        expert_actions(*args)
