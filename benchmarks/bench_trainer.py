"""Trainer speed: training throughput and closed-loop evaluation throughput, as JSON.

    python benchmarks/bench_trainer.py [--model models/fov360-w1] [--repeats 5]

Training: samples/s for the network of --arch (default deepsets, the figures in docs/performance.md)
and the default batch at the default size mix (states/s and
agent-samples/s, labelling included), median of repeats. Evaluation: 9 vs 9 games/s for the
exported policy (psi/mu TorchScript, batched over games) and for the expert, in the same run.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from agentnet.model import load_model
from sim.report import provenance
from sim.rollout import rollout
from trainer.data import label, random_states, size_weights
from trainer.evaluate import team_policy
from trainer.export import export_model
from trainer.model import TeamNet
from trainer.train import TrainConfig


def train_throughput(cfg: TrainConfig, steps: int) -> tuple[float, float]:
    rng = np.random.default_rng(0)
    net = TeamNet(cfg.model_config())
    opt = torch.optim.Adam(net.parameters(), cfg.lr)
    w = size_weights(cfg.n_max, cfg.size_bias)
    states = agents = 0
    t = time.perf_counter()
    for _ in range(steps):
        N, M = rng.choice(cfg.n_max, 2, p=w) + 1
        b = label(*random_states(rng, cfg.batch, N, M), cfg.fov)
        logits = net(b.own, b.intr, b.intr_mask, b.agent_mask)
        loss = F.cross_entropy(logits[b.employed], b.label[b.employed])
        opt.zero_grad()
        loss.backward()
        opt.step()
        states += cfg.batch
        agents += cfg.batch * N
    dt = time.perf_counter() - t
    return states / dt, agents / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="models/fov360-w1", help="exported model for the eval timing")
    ap.add_argument("--arch", default="deepsets", choices=["deepsets", "scan"], help="network to train")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=30, help="optimizer steps per training repeat")
    ap.add_argument("--games", type=int, default=100, help="9 vs 9 games per eval repeat")
    a = ap.parse_args()
    torch.set_num_threads(1)
    cfg = TrainConfig(arch=a.arch, bearing_loss=0.0 if a.arch == "deepsets" else TrainConfig.bearing_loss)
    tr = [train_throughput(cfg, a.steps) for _ in range(a.repeats)]
    if Path(a.model).is_dir():
        m = load_model(a.model)
        name = a.model
    else:  # an untrained network of the default size costs the same
        m = load_model(export_model(TeamNet(cfg.model_config()), tempfile.mkdtemp()))
        name = "untrained default-size network"
    pol = team_policy(m.psi, m.mu)
    ev_pol, ev_exp = [], []
    for r in range(a.repeats):
        t = time.perf_counter()
        rollout(9, 100 + r, games=a.games, policy=pol, fov=m.fov)
        ev_pol.append(a.games / (time.perf_counter() - t))
        t = time.perf_counter()
        rollout(9, 100 + r, games=a.games, policy="expert")
        ev_exp.append(a.games / (time.perf_counter() - t))
    print(json.dumps({
        "provenance": provenance(),
        "torch_threads": 1,
        "train": {"batch_states": cfg.batch, "hidden": cfg.hidden, "layers": cfg.layers,
                  "states_per_s_median": round(statistics.median(x[0] for x in tr), 1),
                  "agent_samples_per_s_median": round(statistics.median(x[1] for x in tr), 1)},
        "eval_9v9": {"model": name, "games_per_repeat": a.games,
                     "policy_games_per_s_median": round(statistics.median(ev_pol), 2),
                     "expert_games_per_s_median": round(statistics.median(ev_exp), 2),
                     "policy_over_expert_time": round(statistics.median(ev_exp) / statistics.median(ev_pol), 2)},
    }, indent=2))


if __name__ == "__main__":
    main()
