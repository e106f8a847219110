"""A PettingZoo ParallelEnv over the perimeter-defense game (docs/design.md, sections 2 and 4).

It plays exactly the games everything else plays: the initial state comes from
sim.game.initial_states, the dynamics from sim.game.step, the observations from sim.observe.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from sim.game import DT, MAX_TIME, _check_size, initial_states, step
from sim.observe import check_fov, observe

R_MAX = 3.0  # initial intruder radius <= 3 and intruders only move inward, so |p| <= 3 throughout


class PerimeterDefenseEnv(ParallelEnv):
    """n defenders vs n intruders; the agents are the defenders "defender_0".."defender_{n-1}".

    Observation of defender i: float32 vector of shape (2 + 3 * M,), M = n:
        [own_x, own_y, x_0, y_0, v_0, x_1, y_1, v_1, ..., x_{M-1}, y_{M-1}, v_{M-1}]
    Slot j always belongs to intruder j (so identities persist across steps). v_j = 1 when
    defender i sees intruder j this step (alive and inside its field of view), and then
    (x_j, y_j) is its position; otherwise the whole slot is (0, 0, 0). A consumed defender
    gets its last own position and all-zero slots (dead agents see nothing).

    Action: Discrete(3, start=-1): -1 clockwise, 0 hold, +1 counter-clockwise. A live agent
    missing from the action dict holds.

    Reward: each agent that was live at the start of the step gets the team reward,
    captures minus breaches during that step. A consumed defender terminates and leaves
    `agents`; when no intruder is left every remaining defender terminates; at `max_time`
    they are truncated.

    Seeding: reset(seed=S, options={"index": i}) plays game i of size n under seed S (the
    same game as sim.game.initial_states(n, S, [i])). Without `index` a seeded reset plays
    game 0, and an unseeded reset plays the next index under the last seed (the
    constructor's at first), so a plain reset() loop walks through games 0, 1, 2, ...
    """

    metadata = {"name": "perimeter_defense_v0", "render_modes": []}

    def __init__(self, n: int = 3, fov: int = 360, seed: int = 0, dt: float = DT,
                 max_time: float = MAX_TIME) -> None:
        n = _check_size(n)
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a finite number > 0, got {dt}")
        if not (np.isfinite(max_time) and max_time > 0):
            raise ValueError(f"max_time must be a finite number > 0, got {max_time}")
        self.n = n
        self.fov = check_fov(fov)
        self.seed = _check_size(seed, "seed")
        self.dt = float(dt)
        self.max_time = float(max_time)
        self.max_steps = max(1, int(round(max_time / dt)))
        self.possible_agents = [f"defender_{i}" for i in range(n)]
        self.agents: list[str] = []
        self.index = -1  # so the first unseeded reset plays game 0
        self._state = None
        m = n
        low = np.concatenate([[-1.0, -1.0], np.tile([-R_MAX, -R_MAX, 0.0], m)]).astype(np.float32)
        high = np.concatenate([[1.0, 1.0], np.tile([R_MAX, R_MAX, 1.0], m)]).astype(np.float32)
        # One space object per agent, created once: the API requires the same object each call.
        self._obs_spaces = {a: gymnasium.spaces.Box(low, high, dtype=np.float32) for a in self.possible_agents}
        self._act_spaces = {a: gymnasium.spaces.Discrete(3, start=-1) for a in self.possible_agents}

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Discrete:
        return self._act_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        # Unknown option keys are ignored (the PettingZoo API test passes some).
        index = None if options is None else options.get("index")
        if seed is not None:
            self.seed = _check_size(seed, "seed")
            self.index = 0 if index is None else _check_size(index, "index")
        else:
            self.index = self.index + 1 if index is None else _check_size(index, "index")
        self._state = initial_states(self.n, self.seed, [self.index])
        self.agents = self.possible_agents[:]
        obs = self._observe(self.agents)
        return obs, {a: self._info() for a in self.agents}

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if not self.agents:  # game over: nothing to step
            return {}, {}, {}, {}, {}
        s = self._state
        act = np.zeros((1, self.n), np.int64)
        for agent, a in actions.items():
            if agent not in self._act_spaces:
                raise ValueError(f"unknown agent {agent!r}")
            ai = int(a)
            if ai != a or ai not in (-1, 0, 1):
                raise ValueError(f"action for {agent} must be -1, 0 or +1, got {a!r}")
            act[0, self._slot(agent)] = ai  # dead agents' actions are ignored by step
        before = list(self.agents)
        cap0, br0 = int(s.captures[0]), int(s.breaches[0])
        step(s, act, self.dt)
        r = float((int(s.captures[0]) - cap0) - (int(s.breaches[0]) - br0))
        over = bool(s.done[0])
        timeout = s.t >= self.max_steps and not over
        term = {a: over or not bool(s.d_alive[0, self._slot(a)]) for a in before}
        trunc = {a: timeout and not term[a] for a in before}
        self.agents = [a for a in before if not (term[a] or trunc[a])]
        obs = self._observe(before)
        info = self._info()
        return obs, dict.fromkeys(before, r), term, trunc, {a: dict(info) for a in before}

    def state(self) -> np.ndarray:
        """Full game state: [cos phi, sin phi, alive] per defender then [x, y, alive] per intruder."""
        if self._state is None:
            raise RuntimeError("call reset() before state()")
        s = self._state
        d = np.stack([np.cos(s.phi[0]), np.sin(s.phi[0]), s.d_alive[0]], -1)
        i = np.concatenate([s.p[0], s.i_alive[0][:, None]], -1)
        return np.concatenate([d.ravel(), i.ravel()]).astype(np.float32)

    def _slot(self, agent: str) -> int:
        return int(agent.rsplit("_", 1)[1])

    def _info(self) -> dict:
        s = self._state
        return {"index": self.index, "step": s.t, "captures": int(s.captures[0]),
                "breaches": int(s.breaches[0])}

    def _observe(self, agents: list[str]) -> dict[str, np.ndarray]:
        s = self._state
        o = observe(s.phi, s.d_alive, s.p, s.i_alive, self.fov)
        mask = o.intr_mask[0]  # (N, M)
        slots = np.concatenate([np.where(mask[..., None], o.intr[0], 0.0), mask[..., None]], -1)
        flat = np.concatenate([o.own[0], slots.reshape(self.n, -1)], -1).astype(np.float32)
        return {a: flat[self._slot(a)] for a in agents}


def env(**kwargs: Any) -> PerimeterDefenseEnv:
    """PettingZoo-style constructor alias."""
    return PerimeterDefenseEnv(**kwargs)
