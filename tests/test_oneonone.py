"""The closed-form 1-vs-1 solution against brute force and against simulated games."""

import numpy as np
import pytest

from sim.game import State, step
from sim.oneonone import (
    EPS,
    arc,
    best_breach,
    chase,
    defender_wins,
    heading,
    pair_values,
    solve,
    value,
    wrap,
)


def random_states(rng, n, r_lo=1.02, r_hi=4.0):
    phi = rng.uniform(-np.pi, np.pi, n)
    theta = rng.uniform(-np.pi, np.pi, n)
    r = rng.uniform(r_lo, r_hi, n)
    return phi, np.stack([r * np.cos(theta), r * np.sin(theta)], -1)


def brute_value(phi, p, grid=20001):
    """max over a fine grid of reachable breaching points of arc - distance."""
    r = np.hypot(p[:, 0], p[:, 1])
    theta = np.arctan2(p[:, 1], p[:, 0])
    half = np.arccos(1.0 / r)
    beta = theta[:, None] + np.linspace(-1.0, 1.0, grid)[None, :] * half[:, None]
    dist = np.sqrt(r[:, None] ** 2 + 1 - 2 * r[:, None] * np.cos(beta - theta[:, None]))
    return (arc(phi[:, None], beta) - dist).max(1), 2 * half / (grid - 1)


def margin_at(phi, p, beta):
    return arc(phi, beta) - np.hypot(p[..., 0] - np.cos(beta), p[..., 1] - np.sin(beta))


def test_value_matches_brute_force():
    rng = np.random.default_rng(0)
    phi, p = random_states(rng, 600)
    V = value(phi, p)
    Vb, spacing = brute_value(phi, p)
    # V is an exact max, so no grid point beats it; the grid misses it by at most slope * spacing.
    assert np.all(V >= Vb - 1e-9)
    assert np.all(V - Vb <= 2 * spacing + 1e-9)


def test_antipode_cases_both_directions():
    """States where the point opposite the defender is reachable and optimal, on either side."""
    rng = np.random.default_rng(1)
    n = 400
    # Defender roughly opposite the intruder, far intruder: the antipode is in the reachable interval.
    theta = rng.uniform(-np.pi, np.pi, n)
    r = rng.uniform(1.5, 6.0, n)
    phi = theta + np.pi + rng.uniform(-1.2, 1.2, n)
    p = np.stack([r * np.cos(theta), r * np.sin(theta)], -1)
    V, beta = solve(phi, p)
    half = np.arccos(1 / r)
    off = wrap(phi + np.pi - theta)
    anti_opt = (np.abs(off) <= half) & (np.abs(wrap(beta - (phi + np.pi))) < 1e-12)
    # Both directions around the circle are represented, and the antipode is optimal in many.
    assert (anti_opt & (off > 0)).sum() > 20 and (anti_opt & (off < 0)).sum() > 20
    Vb, spacing = brute_value(phi, p)
    assert np.all(V >= Vb - 1e-9) and np.all(V - Vb <= 2 * spacing + 1e-9)
    # Only looking at the two tangent points would underestimate V there, and the unwrapped
    # textbook formula |theta - phi| + acos(1/r) - sqrt(r^2 - 1) would overestimate it.
    d_tan = np.sqrt(r * r - 1)
    tangents = np.maximum(arc(phi, theta - half), arc(phi, theta + half)) - d_tan
    assert np.all(V[anti_opt] >= tangents[anti_opt] - 1e-12)
    assert np.mean(V[anti_opt] > tangents[anti_opt] + 1e-3) > 0.5
    textbook = np.abs(wrap(theta - phi)) + half - d_tan
    assert np.all(textbook[anti_opt] >= V[anti_opt] - 1e-12)


def test_best_breach_is_reachable_and_attains_value():
    rng = np.random.default_rng(2)
    phi, p = random_states(rng, 500)
    V = value(phi, p)
    beta = best_breach(phi, p)
    r = np.hypot(p[:, 0], p[:, 1])
    assert np.all(np.abs(wrap(beta - np.arctan2(p[:, 1], p[:, 0]))) <= np.arccos(1 / r) + 1e-12)
    np.testing.assert_allclose(margin_at(phi, p, beta), V, atol=1e-9)


def test_pair_values_matches_solve():
    rng = np.random.default_rng(3)
    phi = rng.uniform(-10, 10, (20, 5))  # unwrapped angles too
    _, p = random_states(rng, 20 * 7)
    p = p.reshape(20, 7, 2)
    V = pair_values(phi, p)
    V2, _ = solve(phi[:, :, None], p[:, None, :, :])
    np.testing.assert_allclose(V, V2, atol=1e-12)


def simulate_1v1(phi, p, max_steps=1500, target=heading):
    """Defender runs to the intruder's current best breach (sim.oneonone.heading); the intruder
    plays sim.game's rule."""
    B = len(phi)
    s = State(phi[:, None].copy(), np.ones((B, 1), bool), p[:, None, :].copy(), np.ones((B, 1), bool))
    for _ in range(max_steps):
        if s.done.all():
            break
        act = np.where(s.i_alive[:, 0], chase(s.phi[:, 0], target(s.phi[:, 0], s.p[:, 0]), 0.005), 0)
        step(s, act[:, None])
    assert s.done.all()
    return s.captures == 1


def test_defender_wins_matches_simulation():
    rng = np.random.default_rng(4)
    phi, p = random_states(rng, 600, 1.05, 3.0)
    V = value(phi, p)
    far = np.abs(V - EPS) > 0.02
    phi, p, V = phi[far][:400], p[far][:400], V[far][:400]
    wins = defender_wins(phi, p)
    assert 0.2 < wins.mean() < 0.8  # both outcomes well represented
    captured = simulate_1v1(phi, p)
    agreement = (captured == wins).mean()
    print(f"1-vs-1 agreement on {len(V)} states with |V - eps| > 0.02: {agreement:.4f}")
    assert agreement >= 0.99


def test_defender_wins_matches_simulation_far_intruders():
    """Beyond r = sqrt(1 + (pi - eps)^2) ~ 3.2 (never reached in the game, where r <= 3) the
    defender can win where the intruder's best point is the one opposite it. There the static V
    is only a lower bound: while the intruder aims at the moving antipode,
    dV/dt = 1 - r |sin(phi - theta)| / |p + d| >= 0 whatever the defender does, so a few states
    just below the barrier are lost (0.7% of 4930 in a larger run). heading() makes V rise as
    slowly as possible; the old tie-break (the sign of wrap(+-pi), rounding noise) loses many more.
    """
    rng = np.random.default_rng(6)
    phi, p = random_states(rng, 800, 3.0, 4.0)
    V = value(phi, p)
    far = np.abs(V - EPS) > 0.02
    phi, p, V = phi[far][:400], p[far][:400], V[far][:400]
    _, beta = solve(phi, p)
    anti = np.abs(np.abs(wrap(beta - phi)) - np.pi) < 1e-9
    assert anti.mean() > 0.2 and (anti & (V < EPS)).sum() > 20  # winnable antipode cases present
    wins = defender_wins(phi, p)
    agreement = (simulate_1v1(phi, p, 3000) == wins).mean()
    naive = (simulate_1v1(phi, p, 3000, target=lambda f, q: solve(f, q)[1]) == wins).mean()
    print(f"1-vs-1 agreement, r in [3, 4], {len(V)} states: {agreement:.4f} (best-point tie-break: {naive:.4f})")
    assert agreement >= 0.98 and agreement > naive + 0.01


def test_heading_lowers_value():
    """One defender step toward heading() lowers V, including where the best point is opposite."""
    rng = np.random.default_rng(7)
    phi, p = random_states(rng, 2000, 1.05, 4.0)
    V, beta = solve(phi, p)
    h = heading(phi, p)
    anti = np.abs(np.abs(wrap(beta - phi)) - np.pi) < 1e-9
    assert anti.sum() > 100
    np.testing.assert_array_equal(h[~anti], beta[~anti])
    dt = 1e-4
    step_dir = np.sign(wrap(h - phi))
    V_next, _ = solve(phi + step_dir * dt, p)
    moved = np.abs(wrap(h - phi)) > 2 * dt  # not already on the spot
    assert np.all(V_next[moved] < V[moved])


def test_chase_moves_along_shorter_arc():
    phi = np.array([0.0, 0.0, 0.0, 3.0])
    beta = np.array([0.5, -0.5, 0.001, -3.0])  # last one: shorter way is counter-clockwise across pi
    np.testing.assert_array_equal(chase(phi, beta, 0.005), [1, -1, 0, 1])


@pytest.mark.parametrize(
    "phi, p, msg",
    [
        (0.0, [0.5, 0.0], "outside the unit disc"),
        (0.0, [1.0, 0.0], "outside the unit disc"),
        (np.nan, [2.0, 0.0], "NaN"),
        (0.0, [np.nan, 2.0], "NaN"),
        (0.0, [2.0, 0.0, 1.0], "shape"),
        (np.zeros(3), np.full((4, 2), 2.0), "broadcast"),
        (0.0, 2.0, "shape"),
    ],
)
def test_bad_inputs(phi, p, msg):
    with pytest.raises(ValueError, match=msg):
        value(phi, p)


def test_bad_eps():
    with pytest.raises(ValueError, match="eps"):
        defender_wins(0.0, [2.0, 0.0], eps=-0.1)
    with pytest.raises(ValueError, match="eps"):
        defender_wins(0.0, [2.0, 0.0], eps=np.nan)
