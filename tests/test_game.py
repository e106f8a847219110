"""Game rules, intruders, observations (field of view), seeded games, rollouts and the plot."""

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

from sim.baselines import engineered, greedy
from sim.game import State, initial_state, initial_states, intruder_targets, step
from sim.observe import observe, visible
from sim.oneonone import arc, solve
from sim.rollout import rollout


def state(phi, p, d_alive=None, i_alive=None):
    phi = np.atleast_2d(np.asarray(phi, float))
    p = np.asarray(p, float).reshape(phi.shape[0], -1, 2)
    d_alive = np.ones(phi.shape, bool) if d_alive is None else np.atleast_2d(d_alive)
    i_alive = np.ones(p.shape[:2], bool) if i_alive is None else np.atleast_2d(i_alive)
    return State(phi.copy(), d_alive.copy(), p.copy(), i_alive.copy())


# --- seeded games -------------------------------------------------------------------------

def test_same_seed_same_game_and_indices_differ():
    a = initial_states(7, 3, [0, 1, 2])
    b = initial_states(7, 3, [0, 1, 2])
    np.testing.assert_array_equal(a.phi, b.phi)
    np.testing.assert_array_equal(a.p, b.p)
    assert not np.allclose(a.phi[0], a.phi[1]) and not np.allclose(a.p[0], a.p[2])
    # The batch is the same as game-by-game, regardless of which other games are in it.
    phi, p = initial_state(7, 3, 2)
    np.testing.assert_array_equal(initial_states(7, 3, [5, 2]).phi[1], phi)
    np.testing.assert_array_equal(a.p[2], p)
    # Other seeds and sizes give other games.
    assert not np.allclose(initial_state(7, 4, 2)[0], phi)
    assert not np.allclose(initial_state(8, 3, 2)[0][:7], phi)


def test_initial_distribution():
    s = initial_states(15, 0, np.arange(40))
    r = np.hypot(s.p[..., 0], s.p[..., 1])
    assert r.min() >= 1.5 and r.max() <= 3.0
    assert s.phi.min() >= 0 and s.phi.max() < 2 * np.pi
    assert s.d_alive.all() and s.i_alive.all() and (s.captures == 0).all()


@pytest.mark.parametrize(
    "call, msg",
    [
        (lambda: initial_state(-1, 0, 0), "n must be >= 0"),
        (lambda: initial_state(3, -2, 0), "seed must be >= 0"),
        (lambda: initial_state(3, 0, -1), "index must be >= 0"),
        (lambda: initial_state(2.5, 0, 0), "n must be an integer"),
        (lambda: initial_states(3, 0, [[0, 1]]), "1-D"),
        (lambda: initial_states(3, 0, [0.5]), "integers"),
        (lambda: rollout(3, 0, games=-1), "games"),
        (lambda: rollout(3, 0, games=1, fov=90), "fov"),
        (lambda: rollout(3, 0, games=1, dt=0.0), "dt"),
        (lambda: rollout(3, 0, games=1, policy="nope"), "policy"),
        (lambda: observe(np.zeros((1, 1)), np.ones((1, 1), bool), np.full((1, 1, 2), 2.0),
                         np.ones((1, 1), bool), fov=270), "fov"),
    ],
)
def test_bad_arguments(call, msg):
    with pytest.raises(ValueError, match=msg):
        call()


# --- rules --------------------------------------------------------------------------------

def test_defender_moves_at_unit_angular_speed():
    s = state([[0.0, 1.0, 2.0]], [[5.0, 0.0]])
    step(s, np.array([[1, -1, 0]]), dt=0.01)
    np.testing.assert_allclose(s.phi, [[0.01, 0.99, 2.0]])


def test_intruder_moves_at_unit_speed():
    s = initial_states(5, 1, np.arange(4))
    p0 = s.p.copy()
    step(s, np.zeros((4, 5), int), dt=0.01)
    np.testing.assert_allclose(np.linalg.norm(s.p - p0, axis=-1), 0.01, rtol=1e-9)


def test_capture_consumes_both_one_per_defender():
    # Two intruders next to defender 0: it takes the closer one; the other is left for later.
    s = state([[0.0, np.pi]], [[1.05, 0.0], [1.08, 0.02]])
    step(s, np.zeros((1, 2), int), dt=1e-6)
    assert s.captures[0] == 1 and s.d_alive.tolist() == [[False, True]]
    assert s.i_alive.tolist() == [[False, True]]
    # A consumed defender captures nothing more.
    step(s, np.zeros((1, 2), int), dt=1e-6)
    assert s.captures[0] == 1


def test_breach_and_done():
    s = state([[np.pi]], [[1.004, 0.0]])  # defender far away; intruder one step from the disc
    step(s, np.zeros((1, 1), int), dt=0.01)
    assert s.breaches[0] == 1 and s.captures[0] == 0 and s.done[0] and s.d_alive[0, 0]


def test_intruder_target_one_defender_is_the_1v1_optimum():
    rng = np.random.default_rng(0)
    B = 300
    phi = rng.uniform(-np.pi, np.pi, (B, 1))
    th, r = rng.uniform(-np.pi, np.pi, B), rng.uniform(1.05, 4.0, B)
    p = np.stack([r * np.cos(th), r * np.sin(th)], -1)[:, None]
    beta = intruder_targets(phi, np.ones((B, 1), bool), p)
    V, _ = solve(phi, p)
    m = arc(phi, beta) - np.linalg.norm(p - np.stack([np.cos(beta), np.sin(beta)], -1), axis=-1)
    np.testing.assert_allclose(m, V, atol=1e-9)


def test_intruder_target_many_defenders_matches_brute_force():
    rng = np.random.default_rng(1)
    B, N, M = 100, 5, 3
    phi = rng.uniform(-np.pi, np.pi, (B, N))
    alive = rng.random((B, N)) < 0.7
    th, r = rng.uniform(-np.pi, np.pi, (B, M)), rng.uniform(1.05, 4.0, (B, M))
    p = np.stack([r * np.cos(th), r * np.sin(th)], -1)
    beta = intruder_targets(phi, alive, p)

    def margin(b):  # min over live defenders, (B, M, K) for angles b (B, M, K)
        dist = np.linalg.norm(p[..., None, :] - np.stack([np.cos(b), np.sin(b)], -1), axis=-1)
        a = np.abs((b[..., None] - phi[:, None, None, :] + np.pi) % (2 * np.pi) - np.pi)
        return np.where(alive[:, None, None, :], a, np.inf).min(-1) - dist

    half = np.arccos(1 / r)
    grid = th[..., None] + np.linspace(-1, 1, 4001) * half[..., None]
    best = margin(grid).max(-1)
    got = margin(beta[..., None])[..., 0]
    has = alive.any(1)[:, None] & np.ones((1, M), bool)
    assert np.all(np.abs(np.angle(np.exp(1j * (beta - th)))) <= half + 1e-9)  # reachable
    assert np.all(got[has] >= best[has] - 1e-9)  # no grid point is better
    assert np.all(got[has] - best[has] <= 2 * (2 * half[has] / 4000) + 1e-9)


# --- observations -------------------------------------------------------------------------

def test_fov_rules():
    rng = np.random.default_rng(2)
    B, N, M = 50, 6, 5
    th, r = rng.uniform(-np.pi, np.pi, (B, M)), rng.uniform(1.05, 3.0, (B, M))
    s = state(rng.uniform(-np.pi, np.pi, (B, N)), np.stack([r * np.cos(th), r * np.sin(th)], -1),
              rng.random((B, N)) < 0.7, rng.random((B, M)) < 0.7)
    d = np.stack([np.cos(s.phi), np.sin(s.phi)], -1)
    o360 = observe(s.phi, s.d_alive, s.p, s.i_alive, 360)
    o180 = observe(s.phi, s.d_alive, s.p, s.i_alive, 180)
    live = s.d_alive[:, :, None] & s.i_alive[:, None, :]
    np.testing.assert_array_equal(o360.intr_mask, live)  # 360 sees every live intruder
    half_plane = ((s.p[:, None] - d[:, :, None]) * d[:, :, None]).sum(-1) >= 0
    np.testing.assert_array_equal(o180.intr_mask, live & half_plane)
    assert 0.2 < o180.intr_mask[live].mean() < 0.9  # a real restriction
    for o in (o360, o180):
        assert not o.intr_mask[~s.d_alive].any()  # dead agents see nothing
        np.testing.assert_allclose(o.own, d)
        np.testing.assert_array_equal(o.agent_mask, s.d_alive)
        np.testing.assert_array_equal(o.intr[:, 0], s.p)


def test_fov_180_boundary():
    own = np.array([[1.0, 0.0]])
    p = np.array([[1.0, 5.0], [0.999, 5.0], [3.0, 0.0], [-2.0, 0.0]])
    assert visible(own, p, 180).tolist() == [[True, False, True, False]]
    assert visible(own, p, 360).all()


# --- rollouts, baselines, plot ------------------------------------------------------------

def test_rollout_record_and_determinism():
    a = rollout(4, 5, games=6, record=True)
    b = rollout(4, 5, indices=np.arange(6))
    np.testing.assert_array_equal(a.captures, b.captures)
    np.testing.assert_array_equal(a.steps, b.steps)
    T = a.steps.max()
    assert a.traj["phi"].shape == (T + 1, 6, 4) and a.traj["p"].shape == (T + 1, 6, 4, 2)
    assert a.traj["d_alive"].shape == (T + 1, 6, 4) and a.traj["i_alive"].shape == (T + 1, 6, 4)
    assert not a.traj["i_alive"][-1].any()
    np.testing.assert_array_equal(a.captures, 4 - a.traj["d_alive"][-1].sum(1))


@pytest.mark.parametrize("fov", [360, 180])
def test_baselines_play(fov):
    e = rollout(5, 0, games=8)
    g = rollout(5, 0, games=8, policy=greedy, fov=fov)
    h = rollout(5, 0, games=8, policy=engineered, fov=fov)
    for r in (g, h):
        assert np.all(r.captures + r.breaches == 5)
    assert e.captures.mean() >= g.captures.mean() - 0.5


def test_plot(tmp_path):
    from conftest import png_pixels, share_of_colour

    from sim.plot import plot_game, save_game_plot

    out = save_game_plot(tmp_path / "g.png", n=3, seed=0, index=1)
    px = png_pixels(out)
    assert px.shape == (792, 720, 3)  # 6 x 6.6 inches at 120 dpi
    assert share_of_colour(px, "0.94") > 0.05  # the disc, filled
    for d in range(3):  # each defender's path, in its own colour
        assert share_of_colour(px, f"C{d}") > 3e-5, d
    assert share_of_colour(px, "C3") < 1e-5  # and no fourth defender
    res = rollout(2, 0, games=2, record=True)
    ax = plot_game(res.traj, game=1, title="two")
    assert ax.get_title() == "two"
    with pytest.raises(ValueError, match="game"):
        plot_game(res.traj, game=5)
