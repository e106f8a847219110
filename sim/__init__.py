"""The perimeter-defense game of the paper, its 1-vs-1 solution and the matching expert."""

from sim.game import DT, State, initial_state, initial_states, step
from sim.observe import Observation, observe
from sim.rollout import play, rollout

__all__ = ["DT", "State", "initial_state", "initial_states", "step", "Observation", "observe",
           "play", "rollout"]
