"""`trainer eval`'s settings, declared once (sim.settings): each field's default, help and rule.

The command's options are generated from these fields and sim.link.LinkSpec's (agentnet.options), and checked
by their declared rules. No torch here: `trainer eval --help` starts fast.
"""

from __future__ import annotations

from dataclasses import MISSING as REQUIRED
from dataclasses import dataclass
from pathlib import Path

from sim import settings
from sim.link import LinkSpec
from sim.observe import FOVS
from sim.settings import declared, flag, like, option
from sim.ticks import Ticks

STEP_BASELINES = ("engineered", "flood")  # they read each step's own angles: no latency to play


@dataclass(kw_only=True)
class EvalConfig:
    model: str = option(REQUIRED, "A model folder, or expert | greedy | engineered | flood (engineered, relaying every "
                        "angle it knows, one hop per step).")
    fov: int | None = option(None, "Field of view in degrees (default: the model's; 360 for baselines).", choices=FOVS)
    sizes: str = option("1-15", "Team sizes n (n vs n): a range 1-15 or a list 3,6,9.")
    games: int = option(200, "Games per size.", min=1)
    seed: int = option(2026, "Seed of the games and of their links (pick one you did not train on).", min=0)
    tick_ms: float = like(declared(Ticks, "tick_ms"))
    max_age: int | None = like(declared(Ticks, "max_age"))
    radio: str = option("", "A radio between teammates (sim.radio): disc:R (delivered within chord distance R, e.g. "
                        "disc:0.7), disc:LO-HI (a range per game), or pathloss[:name=value,...]. Empty: every "
                        "teammate in range.")
    json: Path | None = option(None, "Write the results JSON here.")
    plot: Path | None = option(None, "Write a captures-vs-size plot here.")
    threads: int = option(1, "Torch threads. The calls are small: one thread is fastest, and more than the free "
                          "cores makes them spin.", min=1)
    jobs: int = option(1, "Worker processes, each playing every JOBS-th game (one thread each): the same games, "
                       "game for game, in less time on several cores.", min=1)
    backend: str | None = option(None, "What runs psi and mu: compiled (AOTInductor programs built for this machine "
                                 "at first use and cached; needs a C++ compiler and a model folder with "
                                 "policy.pt2), torchscript, or auto: TorchScript, which is faster for an evaluation's "
                                 "batched calls. "
                                 "Default: AGENTNET_BACKEND, else auto.", choices=("auto", "compiled", "torchscript"))
    ray: str | None = option(None, "Play the games as tasks on a Ray cluster (the same games): 'local' starts one on "
                             "this machine for this run, or give the address of a running one: auto, HOST:PORT or "
                             "ray://HOST:10001. Needs the cluster extra: pip install 'agentnet\\[cluster]'.")

    def problems(self, link: LinkSpec) -> list[str]:
        """Every setting outside its declared rule (named as its option), then what the settings and the link
        `link` cannot do together."""
        out = settings.problems(self, name=flag)
        if self.stale(link) and self.model in STEP_BASELINES:
            out.append(f"--latency-ms, --jitter-ms, --duplicate, --reorder and --max-age are played by learned "
                       f"models; {self.model} reads each step's own angles")
        return out

    def stale(self, link: LinkSpec) -> bool:
        """Whether the games count the link's delays in ticks (any delay, or a max_age asked for)."""
        return not link.instant or bool(self.max_age)

    def age(self, link: LinkSpec) -> int:
        """max_age as played: the one given, or auto (LinkSpec.read_age)."""
        return link.read_age(self.max_age, self.tick_ms)
