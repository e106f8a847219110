"""The simulator's settings, declared once (docs/design.md, section 7).

`Play` holds what a simulator run plays and how: the games, the step protocol and its deadlines. The
simulator service's SimConfig, the scenario file's top level (agentnet.scenario) and the `agentnet sim`
options all take these fields, defaults, help texts and checks from here. No heavy imports: a scenario is
checked before anything starts (numpy at most).
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, field, fields

from agentnet import wire
from sim.game import DT, MAX_TIME

MODES = ("lockstep", "realtime")


def option(default, help: str, **rule):
    """A setting: its default, its help text and the rule `problems` holds it to: choices=, min= and max=
    (inclusive), gt= (strict)."""
    return field(default=default, metadata={"help": help, **rule})


@dataclass(kw_only=True)
class Play:
    n: int = option(None, "team size: n defenders against n intruders", min=1, max=wire.MAX_AGENTS)
    games: int = option(1, "number of games", min=1)
    seed: int = option(0, "game seed (game i of size n under seed S; the links' seed too, unless link_seed)",
                       min=0)
    first_index: int = option(0, "index of the first game", min=0)
    fov: int | None = option(None, "observation field of view: 360 or 180 (a scenario's default: the model's)",
                             choices=(360, 180))
    mode: str = option("lockstep", "lockstep (wait for every live agent) or realtime (step at rate_hz)",
                       choices=MODES)
    rate_hz: float = option(100.0, "realtime: steps per second", gt=0)
    start_timeout_s: float = option(60.0, "seconds to wait for the agents before the first game", gt=0)
    # Lockstep deadlines are generous: they only bite when a message or an action is really lost (emulated
    # losses end the wait at once), and a short one turns scheduling hiccups of a loaded machine into misses
    # that break reproducibility.
    comm_deadline_ms: float = option(500.0, "how long agents wait for their teammates' messages", gt=0)
    act_deadline_ms: float = option(2000.0, "lockstep: how long the simulator waits for actions", gt=0)
    max_age: int = option(0, "the oldest teammate message an agent reads, in ticks (its freshest that has arrived)",
                          min=0)
    tick_ms: float = option(20.0, "lockstep: what one tick stands for, in ms; a message the link delays by L ms "
                            "is read at the first tick at or after L", gt=0)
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
    out = []
    for f in fields(Play):
        if f.name not in values or values[f.name] is None:
            continue
        v, r = values[f.name], f.metadata
        if "choices" in r and v not in r["choices"]:
            out.append(f"{f.name} must be {' or '.join(map(str, r['choices']))}, got {v!r}")
        elif "min" in r and "max" in r and not r["min"] <= v <= r["max"]:
            out.append(f"{f.name} must be in {r['min']}..{r['max']}, got {v}")
        elif "min" in r and "max" not in r and v < r["min"]:
            out.append(f"{f.name} must be >= {r['min']}, got {v}")
        elif "gt" in r and not v > r["gt"]:
            out.append(f"{f.name} must be > {r['gt']}, got {v}")
    return out


def play_of(obj) -> dict:
    """The Play fields of a Play (a Scenario, a SimConfig) as keyword arguments."""
    return {name: getattr(obj, name) for name in PLAY_FIELDS}
