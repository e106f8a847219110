"""A reference for the runtime tests: the same games played in-process with the same psi/mu, batched over
games, as trainer eval plays them (DESIGN.md section 7): per step each live agent runs psi on its own
observation (all intruder slots, masked), then mu on the messages of every live teammate, its own
included."""

from __future__ import annotations

import numpy as np
import torch

from agentnet.model import load_model
from sim.game import DT
from sim.observe import Observation
from sim.rollout import rollout


def team_policy(model_dir):
    m = load_model(model_dir)

    @torch.inference_mode()
    def policy(ob: Observation) -> np.ndarray:
        B, N, M = ob.intr_mask.shape
        own = torch.from_numpy(ob.own.astype(np.float32)).reshape(B * N, 2)
        intr = torch.from_numpy(np.ascontiguousarray(ob.intr, dtype=np.float32)).reshape(B * N, M, 2)
        seen = torch.from_numpy(ob.intr_mask).reshape(B * N, M)
        msg = m.psi(own, intr, seen).reshape(B, N, m.width)
        msgs = msg.unsqueeze(1).expand(B, N, N, m.width).reshape(B * N, N, m.width)
        mmask = torch.from_numpy(np.repeat(ob.agent_mask[:, None, :], N, 1)).reshape(B * N, N)
        act = m.mu(own, intr, seen, msgs, mmask).reshape(B, N).numpy()
        return np.where(ob.agent_mask, act, 0)

    return policy, m


def reference(model_dir, n: int, seed: int, indices, fov: int | None = None, max_steps: int = 1000):
    policy, m = team_policy(model_dir)
    return rollout(n, seed, indices=list(indices), policy=policy, fov=fov or m.fov, max_time=max_steps * DT,
                   record=True)
