"""Fit the team network to the expert (supervised), with optional DAgger rounds.

Every step draws one team size (N defenders, M intruders, biased toward large teams) and a
batch of states of that size: random placements, or (after the first DAgger round) states
visited by the policy's own closed-loop games, all labelled by the expert. The loss is cross
entropy on the defenders the expert employs; the rest are "don't care".
"""

from __future__ import annotations

import json
import shlex
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from sim.game import initial_states
from sim.rollout import play
from trainer.data import Pool, label, random_states, size_weights, visited
from trainer.evaluate import team_policy
from trainer.export import Psi, export_model, make_mu
from trainer.model import ARCHS, BEARINGS, SCAN_CORES, Config, TeamNet, param_count


@dataclass
class TrainConfig:
    arch: str = "deepsets"
    fov: int = 360
    width: int = 1
    comm_dropout: float = 0.0
    dagger: int = 4  # DAgger rounds, spread evenly over the run
    dagger_games: int = 24  # games per team size per round
    pool_frac: float = 0.5  # share of batches drawn from on-policy states once there are some
    iters: int = 12_000
    batch: int = 256  # states per step (each with N agents)
    groups: int = 4  # team sizes mixed in one step
    lr: float = 1e-3
    seed: int = 0
    hidden: int = 128
    layers: int = 3
    feat: int = 128
    body_frame: bool = True
    msg_norm: bool = False
    msg_l1: float = 0.0
    msg_l2: float = 0.0
    scan_dim: int = 64
    scan_layers: int = 1
    scan_core: str = "halves"
    scan_context: int = 0
    scan_stride: int = 1
    bearing: str = "learned"
    bearing_loss: float = 0.0  # scan: weight of 1 - cos(decoded - true sender bearing), training only
    n_max: int = 9  # largest team size in training (defenders and intruders)
    size_bias: float = 1.5  # sizes drawn ~ k**size_bias (half the mass), uniform otherwise
    ckpt_every: int = 500
    probe_every: int = 0  # if > 0: closed-loop probe (paired with the expert) every this many steps
    probe_games: int = 60

    def model_config(self) -> Config:
        return Config(arch=self.arch, width=self.width, fov=self.fov, hidden=self.hidden, layers=self.layers,
                      feat=self.feat, body_frame=self.body_frame, msg_norm=self.msg_norm,
                      comm_dropout=self.comm_dropout, scan_dim=self.scan_dim, scan_layers=self.scan_layers,
                      scan_core=self.scan_core, scan_context=self.scan_context,
                      scan_stride=self.scan_stride, bearing=self.bearing)


def check(cfg: TrainConfig) -> None:
    problems = []
    if cfg.fov not in (360, 180):
        problems.append(f"--fov must be 360 or 180, got {cfg.fov}")
    if cfg.arch not in ARCHS:
        problems.append(f"--arch must be one of {', '.join(ARCHS)}, got {cfg.arch!r}")
    if cfg.bearing not in BEARINGS:
        problems.append(f"--bearing must be one of {', '.join(BEARINGS)}, got {cfg.bearing!r}")
    elif cfg.bearing == "exact" and (cfg.arch != "scan" or cfg.width < 1):
        problems.append("--bearing exact needs --arch scan and --width >= 1")
    if cfg.bearing_loss < 0 or (cfg.bearing_loss > 0 and cfg.arch != "scan"):
        problems.append(f"--bearing-loss must be >= 0 and needs --arch scan, got {cfg.bearing_loss}")
    if cfg.scan_core not in SCAN_CORES:
        problems.append(f"--scan-core must be one of {', '.join(SCAN_CORES)}, got {cfg.scan_core!r}")
    if cfg.scan_stride not in (1, 2) or (cfg.scan_stride == 2 and cfg.scan_core != "bigru"):
        problems.append(f"--scan-stride must be 1 or 2, and 2 needs --scan-core bigru; got {cfg.scan_stride}")
    if cfg.scan_context < 0:
        problems.append(f"--scan-context must be >= 0, got {cfg.scan_context}")
    if not 0 <= cfg.width <= 7:
        problems.append(f"--width must be 0..7, got {cfg.width}")
    if not 0 <= cfg.comm_dropout < 1:
        problems.append(f"--comm-dropout must be in [0, 1), got {cfg.comm_dropout}")
    if cfg.batch < cfg.groups:
        problems.append(f"--batch must be >= --groups ({cfg.groups}), got {cfg.batch}")
    for name in ("dagger", "dagger_games", "iters", "batch", "groups", "hidden", "layers", "feat", "n_max",
                 "ckpt_every", "scan_dim", "scan_layers"):
        v = getattr(cfg, name)
        if v < (0 if name == "dagger" else 1):
            problems.append(f"--{name.replace('_', '-')} must be >= {0 if name == 'dagger' else 1}, got {v}")
    if not cfg.lr > 0:
        problems.append(f"--lr must be > 0, got {cfg.lr}")
    if problems:
        raise ValueError("; ".join(problems))


def collect(net: TeamNet, cfg: TrainConfig, rnd: int, pool: Pool, weights: np.ndarray) -> int:
    """Play closed-loop games with the current policy and keep every 4th visited state."""
    net.eval()
    policy = team_policy(Psi(net), make_mu(net), drop=cfg.comm_dropout, seed=cfg.seed * 7919 + rnd)
    added = 0
    for n in range(1, cfg.n_max + 1):
        games = max(4, int(round(cfg.dagger_games * weights[n - 1] * cfg.n_max)))
        s0 = initial_states(n, 10_000 + cfg.seed * 100 + rnd, np.arange(games))
        states = visited(play(s0, policy, fov=cfg.fov, record=True).traj, every=4)
        pool.add(*states)
        added += len(states[0])
    net.train()
    return added


STUCK_AT, STUCK_BEARING = 1000, 0.2  # a bearing error still above this after STUCK_AT steps: warn

PROBE_SEED = 777  # probe games: neither the training seeds nor the evaluation seed
PROBE_SIZES = (3, 6, 9, 15)


def probe(net: TeamNet, cfg: TrainConfig) -> dict[int, float]:
    """Quick paired closed-loop check: policy/expert capture ratio at a few sizes."""
    from trainer.evaluate import evaluate

    net.eval()
    res = evaluate(team_policy(Psi(net), make_mu(net)), cfg.fov, list(PROBE_SIZES), cfg.probe_games, PROBE_SEED)
    net.train()
    return {r["n"]: round(r["ratio"], 4) for r in res}


def train(cfg: TrainConfig, out: Path, resume: bool = True, minutes: float | None = None,
          command: str | None = None, show_progress: bool = True) -> TeamNet:
    """Train, checkpointing to out/ckpt.pt (resumed if present), then export to `out`."""
    check(cfg)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    net = TeamNet(cfg.model_config())
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.iters, eta_min=cfg.lr * 0.05)
    pool = Pool()
    start, elapsed, cpu = 0, 0.0, 0.0
    command = command or shlex.join(sys.argv)
    first_command = command  # a resumed run keeps the command that started it
    ema_loss, ema_acc, ema_bear = None, None, None
    ckpt = out / "ckpt.pt"
    if resume and ckpt.exists():
        st = torch.load(ckpt, weights_only=False)
        saved, now, default = st["cfg"], asdict(cfg), asdict(TrainConfig())
        # Options added since the checkpoint was written count as their defaults.
        if any(saved.get(k, default[k]) != v for k, v in now.items()) or set(saved) - set(now):
            raise ValueError(f"{ckpt} was made with a different configuration; use a new --out or --no-resume")
        net.load_state_dict(st["net"])
        opt.load_state_dict(st["opt"])
        sched.load_state_dict(st["sched"])
        pool.load_state_dict(st["pool"])
        rng.bit_generator.state = st["rng"]
        torch.set_rng_state(st["torch_rng"])
        start, elapsed, cpu = st["it"], st["elapsed"], st.get("cpu_s", 0.0)
        ema_loss, ema_acc, ema_bear = (list(st.get("ema", ())) + [None] * 3)[:3]
        first_command = st.get("command", first_command)
    weights = size_weights(cfg.n_max, cfg.size_bias)
    dagger_at = {int(cfg.iters * (k + 1) / (cfg.dagger + 1)): k for k in range(cfg.dagger)}
    log = open(out / "log.jsonl", "a")
    t0 = time.perf_counter() - elapsed
    c0 = time.process_time() - cpu  # CPU seconds of training: the budget is one core

    def save(it: int) -> None:
        torch.save({"net": net.state_dict(), "opt": opt.state_dict(), "sched": sched.state_dict(),
                    "pool": pool.state_dict(), "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                    "it": it, "elapsed": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                    "cfg": asdict(cfg), "command": first_command,
                    "ema": (ema_loss, ema_acc, ema_bear)}, ckpt.with_suffix(".tmp"))
        ckpt.with_suffix(".tmp").replace(ckpt)

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    prog = Progress(TextColumn("[bold]train[/]"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                    TextColumn("{task.fields[info]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                    disable=not show_progress)
    net.train()
    with prog:
        task = prog.add_task("train", total=cfg.iters, completed=start, info="")
        done = cfg.iters
        for it in range(start, cfg.iters):
            if it in dagger_at:
                added = collect(net, cfg, dagger_at[it], pool, weights)
                log.write(json.dumps({"it": it, "dagger_round": dagger_at[it], "added": added,
                                      "pool": len(pool)}) + "\n")
            # A step mixes `groups` sizes: one size per step makes the gradient swing between sizes.
            logit_parts, label_parts, msgs, bear = [], [], [], []
            for _ in range(cfg.groups):
                if len(pool) and rng.random() < cfg.pool_frac:
                    states = pool.sample(rng, cfg.batch // cfg.groups,
                                         {n: weights[n - 1] for n in range(1, cfg.n_max + 1)})
                else:
                    N, M = rng.choice(cfg.n_max, 2, p=weights) + 1
                    states = random_states(rng, cfg.batch // cfg.groups, N, M)
                b = label(*states, cfg.fov)
                lg, err = net(b.own, b.intr, b.intr_mask, b.agent_mask, cfg.comm_dropout, aux=True)
                bear.append(err[b.agent_mask])
                logit_parts.append(lg[b.employed])
                label_parts.append(b.label[b.employed])
                if cfg.msg_l1 or cfg.msg_l2:
                    msgs.append(net.encode(net.perceive(b.own, b.intr, b.intr_mask))[b.agent_mask])
            logits, labels = torch.cat(logit_parts), torch.cat(label_parts)
            if len(labels) == 0:
                continue
            loss = F.cross_entropy(logits, labels)  # every employed defender weighs the same
            if cfg.bearing_loss:  # teach the message to carry the sender's bearing, the scan's sort key
                loss = loss + cfg.bearing_loss * torch.cat(bear).mean()
            if msgs:
                msg = torch.cat(msgs)
                loss = loss + cfg.msg_l1 * msg.abs().mean() + cfg.msg_l2 * (msg**2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            acc = (logits.argmax(-1) == labels).float().mean().item()
            ema_loss = loss.item() if ema_loss is None else 0.98 * ema_loss + 0.02 * loss.item()
            ema_acc = acc if ema_acc is None else 0.98 * ema_acc + 0.02 * acc
            if cfg.arch == "scan" and cfg.width:
                b_err = torch.cat(bear).mean().item()
                ema_bear = b_err if ema_bear is None else 0.98 * ema_bear + 0.02 * b_err
            info = f"loss {ema_loss:.3f} acc {ema_acc:.3f}"
            if ema_bear is not None:
                info += f" bearing {ema_bear:.3f}"
            prog.update(task, advance=1, info=info)
            if it + 1 == STUCK_AT and cfg.bearing_loss and ema_bear is not None and ema_bear > STUCK_BEARING:
                # A message that has not learned the sender's bearing by now stays stuck: the scan's order is wrong.
                print(f"warning: after {STUCK_AT} steps the decoded bearing is still off (1 - cos = {ema_bear:.2f}; "
                      f"runs that learn it are near 0.01 by then): the message is stuck; restart with another "
                      "--seed", file=sys.stderr)
            if (it + 1) % 100 == 0:
                rec = {"it": it + 1, "loss": ema_loss, "acc": ema_acc, "wall_s": time.perf_counter() - t0}
                if ema_bear is not None:
                    rec["bearing"] = ema_bear  # 1 - cos(decoded - true sender bearing), even when not trained
                log.write(json.dumps(rec) + "\n")
                log.flush()
            if cfg.probe_every and (it + 1) % cfg.probe_every == 0:
                log.write(json.dumps({"it": it + 1, "wall_s": time.perf_counter() - t0,
                                      "probe": probe(net, cfg)}) + "\n")
                log.flush()
            if (it + 1) % cfg.ckpt_every == 0:
                save(it + 1)
            if minutes is not None and time.perf_counter() - t0 > minutes * 60:
                done = it + 1
                print(f"stopped at {done}/{cfg.iters} after {minutes} min; exported; rerun without --minutes "
                      "to resume")
                break
    save(done)
    log.close()
    net.eval()
    extra = {
        "training": {"command": first_command, "resumed_with": command if command != first_command else None,
                     "seed": cfg.seed, "iters": done, "iters_planned": cfg.iters,
                     "wall_s": round(time.perf_counter() - t0, 1), "cpu_s": round(time.process_time() - c0, 1),
                     "params": param_count(net),
                     "config": asdict(cfg), "final_loss": ema_loss, "final_acc": ema_acc},
    }
    extra["evaluation"] = probe_history(out / "log.jsonl", cfg)
    export_model(net, out, extra)
    return net


def probe_history(log_path: Path, cfg: TrainConfig) -> dict:
    """The closed-loop probes the run logged (paired with the expert, seed PROBE_SEED): the manifest's
    "evaluation figures measured at export". Held-out figures come from `trainer eval` on another seed."""
    probes = []
    for line in Path(log_path).read_text().splitlines():
        rec = json.loads(line)
        if "probe" in rec:
            probes.append({"it": rec["it"], "wall_s": round(rec["wall_s"], 1), "ratio": rec["probe"]})
    return {"kind": "probe: policy/expert captures, paired games", "seed": PROBE_SEED, "games": cfg.probe_games,
            "sizes": list(PROBE_SIZES), "probes": probes}
