"""The PettingZoo ParallelEnv: API compliance, padding, seeding and agreement with sim.game."""

import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from sim.env import PerimeterDefenseEnv
from sim.expert import expert_actions
from sim.game import initial_states
from sim.observe import observe
from sim.rollout import HOLD_TOL, rollout


@pytest.mark.parametrize("n, fov", [(1, 360), (3, 180), (5, 360)])
def test_parallel_api(n, fov):
    env = PerimeterDefenseEnv(n=n, fov=fov, seed=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the API test's warnings mean a contract slip
        parallel_api_test(env, num_cycles=1200)


def test_spaces_and_padding():
    env = PerimeterDefenseEnv(n=4, fov=180, seed=3)
    obs, infos = env.reset(seed=3, options={"index": 2})
    assert env.agents == [f"defender_{i}" for i in range(4)]
    space = env.observation_space("defender_0")
    assert space.shape == (2 + 3 * 4,) and space.dtype == np.float32
    a = env.action_space("defender_1")
    assert a.n == 3 and a.start == -1
    s = initial_states(4, 3, [2])
    o = observe(s.phi, s.d_alive, s.p, s.i_alive, 180)
    for i, agent in enumerate(env.agents):
        v = obs[agent]
        assert space.contains(v)
        np.testing.assert_allclose(v[:2], o.own[0, i], atol=1e-6)
        slots = v[2:].reshape(4, 3)
        seen = o.intr_mask[0, i]
        np.testing.assert_array_equal(slots[:, 2], seen.astype(np.float32))
        np.testing.assert_allclose(slots[seen, :2], s.p[0, seen], atol=1e-6)
        assert not slots[~seen].any()  # unseen: all zeros
    assert infos["defender_0"]["index"] == 2


def test_seeding_reproduces_games():
    env = PerimeterDefenseEnv(n=5, seed=9)
    o1, _ = env.reset(seed=4, options={"index": 3})
    o2, _ = env.reset(seed=4, options={"index": 3})
    o3, _ = env.reset(seed=4, options={"index": 4})
    for k in o1:
        np.testing.assert_array_equal(o1[k], o2[k])
    assert not np.allclose(o1["defender_0"], o3["defender_0"])
    # Unseeded resets walk through the indices under the last seed.
    env.reset(seed=4)
    assert env.index == 0
    env.reset()
    assert env.index == 1
    s = initial_states(5, 4, [1])
    np.testing.assert_allclose(env.state()[-15:].reshape(5, 3)[:, :2], s.p[0], atol=1e-6)
    # A fresh env without a seed uses the constructor's seed, game 0.
    fresh = PerimeterDefenseEnv(n=5, seed=9)
    fresh.reset()
    assert fresh.index == 0 and fresh.seed == 9


@pytest.mark.parametrize("index", [0, 1, 2])
def test_env_plays_the_same_game_as_rollout(index):
    n, seed = 6, 7
    env = PerimeterDefenseEnv(n=n, seed=seed)
    env.reset(seed=seed, options={"index": index})
    total, steps = 0.0, 0
    while env.agents:
        s = env._state
        act, _ = expert_actions(s.phi, s.p, s.d_alive, s.i_alive, hold_tol=HOLD_TOL, checked=False)
        _, rew, term, trunc, info = env.step({a: int(act[0, env._slot(a)]) for a in env.agents})
        total += next(iter(rew.values()))
        steps += 1
        for a in term:  # consumed defenders leave
            if term[a] or trunc[a]:
                assert a not in env.agents
    res = rollout(n, seed, indices=[index])
    inf = next(iter(info.values()))
    assert inf["captures"] == res.captures[0] and inf["breaches"] == res.breaches[0]
    assert total == res.captures[0] - res.breaches[0]
    assert steps == res.steps[0]


def test_termination_and_truncation():
    env = PerimeterDefenseEnv(n=3, seed=0, max_time=0.05, dt=0.01)
    env.reset()
    for _ in range(4):
        _, _, term, trunc, _ = env.step({})
        assert not any(trunc.values())
    _, _, term, trunc, _ = env.step({})
    assert all(trunc[a] != term[a] for a in trunc) and any(trunc.values())
    assert env.agents == []
    assert env.step({}) == ({}, {}, {}, {}, {})


def test_consumed_defender_terminates_alone():
    # Defender 0 sits next to intruder 0; defender 1 and intruder 1 are far apart.
    env = PerimeterDefenseEnv(n=2, seed=0)
    env.reset()
    s = env._state
    s.phi[:] = [[0.0, np.pi]]
    s.p[:] = [[[1.05, 0.0], [0.0, 2.9]]]
    obs, rew, term, trunc, _ = env.step({})
    assert term == {"defender_0": True, "defender_1": False}
    assert rew == {"defender_0": 1.0, "defender_1": 1.0}
    assert env.agents == ["defender_1"]
    assert not obs["defender_0"][2:].any()  # dead agents see nothing


@pytest.mark.parametrize(
    "kwargs, msg",
    [({"n": -1}, "n must be >= 0"), ({"n": 0}, "n must be >= 1"), ({"fov": 90}, "fov"),
     ({"dt": 0.0}, "dt"), ({"max_time": np.nan}, "max_time"), ({"seed": -3}, "seed")],
)
def test_bad_constructor_args(kwargs, msg):
    with pytest.raises(ValueError, match=msg):
        PerimeterDefenseEnv(**kwargs)


def test_bad_actions_and_reset():
    env = PerimeterDefenseEnv(n=2)
    with pytest.raises(RuntimeError):
        env.step({})
    env.reset()
    with pytest.raises(ValueError, match="-1, 0 or"):
        env.step({"defender_0": 2})
    with pytest.raises(ValueError, match="-1, 0 or"):
        env.step({"defender_0": 0.5})
    with pytest.raises(ValueError, match="unknown agent"):
        env.step({"attacker_0": 0})
    with pytest.raises(ValueError, match="index"):
        env.reset(seed=1, options={"index": -1})
