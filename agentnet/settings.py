"""The simulator's settings, declared once (docs/design.md, section 7).

`Play` holds what a simulator run plays and how: the games, the step protocol and its deadlines. The
simulator service's SimConfig, the scenario file's top level (agentnet.scenario) and the `agentnet sim`
options all take these fields, defaults, help texts and checks from here. No heavy imports: a scenario is
checked before anything starts (numpy at most).
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, fields, replace

from agentnet import wire
from agentnet.link import RULE_KEYS
from sim import settings
from sim.game import DT, MAX_TIME
from sim.link import LinkSpec
from sim.observe import FOVS
from sim.settings import declared, like, option
from sim.ticks import Ticks

MODES = ("lockstep", "realtime")
DELAYS = ("latency_ms", "jitter_ms", "reorder", "reorder_ms")  # the LinkSpec fields a message's delay comes from


@dataclass(kw_only=True)
class Play:
    n: int = option(None, "team size: n defenders against n intruders", min=1, max=wire.MAX_AGENTS)
    games: int = option(1, "number of games", min=1)
    seed: int = option(0, "game seed (game i of size n under seed S; the links' seed too, unless link_seed)",
                       min=0)
    first_index: int = option(0, "index of the first game", min=0)
    fov: int | None = option(None, "observation field of view, degrees (default: the model's)",
                             choices=FOVS)
    mode: str = option("lockstep", "lockstep (wait for every live agent) or realtime (step at rate_hz)",
                       choices=MODES)
    rate_hz: float = option(100.0, "realtime: steps per second", gt=0)
    start_timeout_s: float = option(60.0, "seconds to wait for the agents before the first game", gt=0)
    # Lockstep deadlines are generous: they only bite when a message or an action is really lost (emulated
    # losses end the wait at once), and a short one turns scheduling hiccups of a loaded machine into misses
    # that break reproducibility.
    comm_deadline_ms: float = option(500.0, "how long agents wait for their teammates' messages", gt=0)
    act_deadline_ms: float = option(2000.0, "lockstep: how long the simulator waits for actions", gt=0)
    max_age: int | None = like(declared(Ticks, "max_age"))
    tick_ms: float = like(declared(Ticks, "tick_ms"))
    max_steps: int = option(int(round(MAX_TIME / DT)), f"a game's time limit, in steps of dt = {DT}", min=1)


PLAY_FIELDS = tuple(f.name for f in fields(Play))


def types() -> dict[str, tuple[type, ...]]:
    """The types each Play field takes from a file: a float setting takes an integer too."""
    out = {}
    for name, t in typing.get_type_hints(Play).items():
        base = next(a for a in (typing.get_args(t) or (t,)) if a is not type(None))
        out[name] = (int, float) if base is float else (base,)
    return out


def problems(values: dict) -> list[str]:
    """What is wrong with the given Play values (names as the fields), one line each."""
    return settings.problems(values, Play)


def tick_of(play: Play) -> float:
    """What one tick lasts, in ms: tick_ms in lockstep, a step of rate_hz in realtime."""
    return play.tick_ms if play.mode == "lockstep" else 1000.0 / play.rate_hz


def played_age(play: Play, link: dict, rules: list[dict]) -> int:
    """max_age as a simulator run plays it, with its default link `link` and per-link rules `rules`
    (agentnet.link rule tables): auto (None) reads the slowest link there can be (LinkSpec.read_age), each
    delay setting at its largest over the default and the rules, so no link's messages go unread."""
    base = LinkSpec.from_dict(link)
    specs = [base] + [replace(base, **{k: v for k, v in r.items() if k not in RULE_KEYS}) for r in rules]
    worst = replace(base, **{k: max(getattr(s, k) for s in specs) for k in DELAYS})
    return worst.read_age(play.max_age, tick_of(play))


def play_of(obj) -> dict:
    """The Play fields of a Play (a Scenario, a SimConfig) as keyword arguments."""
    return {name: getattr(obj, name) for name in PLAY_FIELDS}
