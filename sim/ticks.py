"""Lockstep time, declared once: what one tick stands for, and the oldest teammate message a receiver reads.

`agentnet sim`, scenario files (agentnet.settings.Play) and `trainer eval` (trainer.settings.EvalConfig) take
these two settings, their defaults, help and limits from here; sim.link.LinkSpec.read_age resolves "auto".
"""

from __future__ import annotations

from dataclasses import dataclass

from sim.link import TICK_MS
from sim.settings import option

# A max_age of 0 with a latency reads no delayed message at all, and nothing would say so. So the default is
# "auto": the ticks the worst-case delay takes, and every message the link delivers can be read when it arrives.
# A warning instead would leave the trap armed for every script that does not read its logs.
MAX_AGE_HELP = ("the oldest teammate message an agent reads, in ticks (its freshest that has arrived). Default "
                "(auto): the ticks the link's worst-case delay takes, latency + jitter (+ reorder-ms), so every "
                "message the link delivers can be read; 0 reads this tick's messages only")


@dataclass(frozen=True)
class Ticks:
    tick_ms: float = option(TICK_MS, "lockstep: what one tick stands for, in ms; a message the link delays by L ms "
                            "is read at the first tick at or after L", gt=0)
    max_age: int | None = option(None, MAX_AGE_HELP, min=0)
