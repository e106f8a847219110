"""The baselines (sim/baselines.py) on hand-built games whose outcome is worked out in the test.

Every expected number here comes from the closed-form 1-vs-1 value (docs/design.md section 3),
computed below from the formula, not through sim.oneonone, or from plain geometry: which intruder is
closest, which one a defender can beat, who sees what at 180 degrees.
"""

import numpy as np
import pytest

from sim.baselines import engineered, greedy, quantize_angle
from sim.expert import expert_actions
from sim.game import State, initial_states
from sim.observe import Observation, observe
from sim.rollout import play

EPS = 0.1  # the capture radius of the rules
LEVEL = 2 * np.pi / 256  # one step of the 1-byte angle


def closed_form_value(phi, theta, r):
    """V = |theta - phi| + acos(1/r) - sqrt(r^2 - 1): the far tangent point is the intruder's best
    breach. Valid (and asserted) when that point lies within half a turn of the defender the short
    way round and the point opposite the defender is out of the intruder's reach."""
    d = (theta - phi + np.pi) % (2 * np.pi) - np.pi
    half = np.arccos(1 / r)
    assert abs(d) + half <= np.pi, "far tangent point is beyond the antipode: formula does not apply"
    opposite = (phi + np.pi - theta + np.pi) % (2 * np.pi) - np.pi
    assert abs(opposite) > half, "the point opposite the defender is reachable: formula does not apply"
    return abs(d) + half - np.sqrt(r * r - 1)


def xy(theta, r):
    return [r * np.cos(theta), r * np.sin(theta)]


def game(defenders, intruders) -> State:
    """One game: defender angles, intruders as (theta, r)."""
    phi = np.array([defenders], float)
    p = np.array([[xy(t, r) for t, r in intruders]], float)
    return State(phi, np.ones(phi.shape, bool), p, np.ones(p.shape[:2], bool))


def games(*gs: State) -> State:
    """Stack games of the same size into one batch."""
    return State(*(np.concatenate([getattr(g, k) for g in gs]) for k in ("phi", "d_alive", "p", "i_alive")))


def obs_of(s: State, fov: int = 360) -> Observation:
    return observe(s.phi, s.d_alive, s.p, s.i_alive, fov)


# --- 1 vs 1: every policy captures iff V < eps ----------------------------------------------------

# (phi, theta, r). Two cases sit inside (0, eps): they are captures although the defender arrives
# later than the intruder's best point, so they separate "V < eps" from "V < 0"; two sit in (eps, 2 eps).
ONE_ON_ONE = [
    (0.0, 0.5, 2.0),  # V = -0.185
    (0.0, 1.0, 2.0),  # V = +0.315
    (1.0, 0.8, 1.5),  # V = -0.077, the intruder on the clockwise side
    (2.0, 1.2, 3.0),  # V = -0.797
    (0.0, 1.6, 2.5),  # V = +0.468
    (0.0, 0.725, 2.0),  # V = +0.040
    (0.0, 0.845, 2.0),  # V = +0.160
    (-2.5, -1.775, 2.0),  # V = +0.040, across the wrap-around
    (3.0, 2.155, 2.0),  # V = +0.160, clockwise, near the wrap-around
]


def test_one_on_one_captures_iff_value_below_eps():
    V = np.array([closed_form_value(*c) for c in ONE_ON_ONE])
    assert np.all(np.abs(V - EPS) > 0.05)  # no case within a hair of the barrier
    want = (V < EPS).astype(int)
    np.testing.assert_array_equal(want, [1, 0, 1, 1, 0, 1, 0, 1, 0])
    start = games(*(game([phi], [(theta, r)]) for phi, theta, r in ONE_ON_ONE))
    for fov in (360, 180):
        for policy in ("expert", greedy, engineered):
            res = play(start.take(np.arange(len(ONE_ON_ONE))), policy, fov=fov)
            np.testing.assert_array_equal(res.captures, want, err_msg=f"{policy} at {fov}")
            np.testing.assert_array_equal(res.breaches, 1 - want)


# --- 2 vs 2: closest-chase doubles up, the matching splits ---------------------------------------

def two_on_two(mirror: bool) -> State:
    """Defenders at 0 and 0.6; intruder A at (0.35, 1.6) between them, B at (-0.5, 2.6). `mirror`
    reflects the picture in the x axis (every angle negated)."""
    s = 1 - 2 * mirror
    return game([0.0, s * 0.6], [(s * 0.35, 1.6), (s * -0.5, 2.6)])


def test_two_on_two_greedy_doubles_up_engineered_splits():
    phis, intr = [0.0, 0.6], [(0.35, 1.6), (-0.5, 2.6)]
    V = np.array([[closed_form_value(phi, t, r) for t, r in intr] for phi in phis])
    assert np.all(V < EPS - 0.1)  # each defender beats each intruder, by at least 0.1
    dist = np.array([[np.hypot(*(np.array(xy(t, r)) - xy(phi, 1.0))) for t, r in intr] for phi in phis])
    assert np.all(dist[:, 0] < dist[:, 1])  # A is the closer one for both defenders
    # Greedy: both run for A, one captures it, B is out of reach by then. With everyone's angle heard
    # the matching sends one defender to each and both are captured; so does the expert.
    start = games(two_on_two(False), two_on_two(True))
    for policy, want in (("expert", 2), (greedy, 1), (engineered, 2)):
        res = play(start.take(np.arange(2)), policy)
        np.testing.assert_array_equal(res.captures, [want, want], err_msg=str(policy))
        np.testing.assert_array_equal(res.breaches, [2 - want, 2 - want])
    # The first step already shows it: greedy sends both toward A, engineered sends defender 0 to B.
    o = obs_of(two_on_two(False))
    np.testing.assert_array_equal(greedy(o), [[1, -1]])
    np.testing.assert_array_equal(engineered(o), [[-1, -1]])


# --- engineered = the expert when the 1-byte angles are exact -------------------------------------

@pytest.mark.parametrize("n", [3, 5, 7, 9])
def test_engineered_is_the_expert_when_angles_sit_on_the_byte_grid(n):
    s = initial_states(n, 11, range(40))
    s.phi = np.round(s.phi / LEVEL) * LEVEL  # every angle exactly one of the 256 levels
    np.testing.assert_array_equal(engineered(obs_of(s)), expert_actions(s.phi, s.p)[0])


def test_engineered_plays_on_the_quantized_angles():
    # Off the grid, receiver i knows its own angle exactly and each teammate's to the nearest level;
    # it runs the expert on that picture and plays its own row. Over these states that differs from
    # the exact expert somewhere, so a build that used the true angles would fail here.
    n = 9
    s = initial_states(n, 11, range(40))
    got = engineered(obs_of(s))
    truth = expert_actions(s.phi, s.p)[0]
    assert (got != truth).any()
    decoded = np.round(np.mod(s.phi, 2 * np.pi) / LEVEL) % 256 * LEVEL
    for i in range(n):
        team = decoded.copy()
        team[:, i] = s.phi[:, i]
        np.testing.assert_array_equal(got[:, i], expert_actions(team, s.p)[0][:, i], err_msg=f"agent {i}")


def test_quantize_angle_levels():
    k = np.arange(256)
    np.testing.assert_array_equal(quantize_angle(k * LEVEL), k)
    np.testing.assert_array_equal(quantize_angle(k * LEVEL - 2 * np.pi), k)  # negative angles
    np.testing.assert_array_equal(quantize_angle(np.array([2 * np.pi - LEVEL / 4, LEVEL * 0.49, LEVEL * 0.51])),
                                  [0, 0, 1])


# --- who moves, who holds --------------------------------------------------------------------------

def test_a_defender_that_cannot_win_holds():
    s = game([0.0], [(1.0, 2.0)])  # V = +0.315
    assert closed_form_value(0.0, 1.0, 2.0) > EPS
    for fov in (360, 180):
        o = obs_of(s, fov)
        assert o.intr_mask.all()  # it sees the intruder, and still holds
        np.testing.assert_array_equal(greedy(o), [[0]])
        np.testing.assert_array_equal(engineered(o), [[0]])


def test_a_defender_holds_when_the_intruder_it_could_beat_is_out_of_view():
    theta, r = 1.3, 3.0  # V = -0.297, but r cos(theta) < 1: behind the 180-degree defender's horizon
    assert closed_form_value(0.0, theta, r) < EPS and r * np.cos(theta) < 1
    s = game([0.0], [(theta, r)])
    for policy in (greedy, engineered):
        np.testing.assert_array_equal(policy(obs_of(s, 360)), [[1]])  # toward theta + acos(1/r) > 0
        np.testing.assert_array_equal(policy(obs_of(s, 180)), [[0]])


def test_greedy_takes_the_closest_engineered_the_best_margin():
    # One defender at 0 beats both: A close by on the counter-clockwise side (V = -0.038), B far out
    # on the clockwise side (V = -1.010). Greedy chases the closest, A: +1. The expert alone maximizes
    # the margin eps - V, so B: -1.
    intr = [(0.1, 1.3), (-0.4, 2.8)]
    V = [closed_form_value(0.0, t, r) for t, r in intr]
    assert V[1] < V[0] < EPS
    o = obs_of(game([0.0], intr))
    np.testing.assert_array_equal(greedy(o), [[1]])
    np.testing.assert_array_equal(engineered(o), [[-1]])


def test_the_teammate_that_engineered_does_not_employ_holds():
    # Both beat the one intruder; defender 0 by far the larger margin (V -0.265 against +0.035).
    # Greedy: both chase, each toward its own best point. Engineered: defender 0 chases, 1 holds.
    theta, r = 0.25, 1.8
    V = [closed_form_value(phi, theta, r) for phi in (0.0, 0.8)]
    assert V[0] < V[1] - 0.2 and V[1] < EPS
    o = obs_of(game([0.0, 0.8], [(theta, r)]))
    np.testing.assert_array_equal(greedy(o), [[1, -1]])
    np.testing.assert_array_equal(engineered(o), [[1, 0]])


def test_consumed_defenders_do_nothing():
    s = games(game([0.0, 0.8], [(0.25, 1.8)]))
    s.d_alive[0, 0] = False  # defender 0 is gone: defender 1 alone takes the intruder
    o = obs_of(s)
    np.testing.assert_array_equal(greedy(o), [[0, -1]])
    np.testing.assert_array_equal(engineered(o), [[0, -1]])


# --- engineered with messages lost (obs.heard: [receiver, sender]) ---------------------------------

def test_engineered_with_every_message_heard_is_the_default():
    s = initial_states(5, 11, range(20))
    o = obs_of(s)
    assert o.heard is None  # observe() leaves it unset: every message arrives
    want = engineered(o)
    o.heard = np.ones((20, 5, 5), bool)
    np.testing.assert_array_equal(engineered(o), want)


def test_engineered_acts_on_the_messages_it_heard():
    # The game of test_the_teammate_that_engineered_does_not_employ_holds, messages lost:
    s = game([0.0, 0.8], [(0.25, 1.8)])
    o = obs_of(s)
    eye = np.eye(2, dtype=bool)[None]
    o.heard = eye.copy()  # nobody hears anybody: each thinks it is alone, both chase
    np.testing.assert_array_equal(engineered(o), [[1, -1]])
    o.heard = eye | np.array([[[False, True], [False, False]]])  # 0 hears 1, 1 does not hear 0
    np.testing.assert_array_equal(engineered(o), [[1, -1]])  # 1 still thinks it is alone
    o.heard = eye | np.array([[[False, False], [True, False]]])  # 1 hears 0: it leaves the intruder to 0
    np.testing.assert_array_equal(engineered(o), [[1, 0]])
