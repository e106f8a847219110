"""Batched psi/mu inputs for the K agents a container runs in one call (docs/design.md, section 5's export).

Agents see different numbers of intruders and hear different numbers of messages, so the batch is
padded to the largest: padded intruder slots have intr_mask False, padded message slots msg_mask
False, and the exported modules ignore masked slots. With K = 1 the tensors are exactly what a
lone agent feeds them (no padding at all).
"""

from __future__ import annotations

import numpy as np
import torch


def obs_batch(obs: list[tuple[np.ndarray, np.ndarray]]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """[(own (2,), intr (m_k, 2)), ...] -> own (K, 2), intr (K, M, 2), intr_mask (K, M); M = max m_k."""
    K = len(obs)
    M = max(len(i) for _, i in obs)
    own = np.stack([o for o, _ in obs]).astype(np.float32, copy=False)
    intr = np.zeros((K, M, 2), np.float32)
    seen = np.zeros((K, M), bool)
    for k, (_, i) in enumerate(obs):
        intr[k, :len(i)] = i
        seen[k, :len(i)] = True
    return torch.from_numpy(own), torch.from_numpy(intr), torch.from_numpy(seen)


def msg_batch(heard: list[list[bytes]], width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Each agent's messages (w bytes each, own included) -> msgs uint8 (K, J, w), msg_mask (K, J); J = the
    most any agent heard. A width-0 model gets one empty message per agent, as in training."""
    K = len(heard)
    if not width:
        return torch.zeros(K, 1, 0, dtype=torch.uint8), torch.ones(K, 1, dtype=torch.bool)
    J = max(len(h) for h in heard)
    msgs = np.zeros((K, J, width), np.uint8)
    mask = np.zeros((K, J), bool)
    for k, h in enumerate(heard):
        if h:
            msgs[k, :len(h)] = np.frombuffer(b"".join(h), np.uint8).reshape(len(h), width)
            mask[k, :len(h)] = True
    return torch.from_numpy(msgs), torch.from_numpy(mask)
