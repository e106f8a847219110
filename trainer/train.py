"""Fit the team network to the expert (supervised), with optional DAgger rounds.

Every step draws one team size (N defenders, M intruders, biased toward large teams) and a
batch of states of that size: random placements, or (after the first DAgger round) states
visited by the policy's own closed-loop games, all labelled by the expert. The loss is cross
entropy on the defenders the expert employs; the rest are "don't care". With comm-dropout, the
messages that arrive are drawn by the project's link model (sim.link), as `trainer eval` and the
runtime draw them: a pure function of the seed, the state's place in the step, the step and the link.
With --latency-ms, DAgger states keep their game's last max_age + 1 states, and each receiver reads what
each teammate said when its freshest arrived message was sent (ages(), TeamNet.forward(stale=...)).
"""

from __future__ import annotations

import functools
import json
import shlex
import sys
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from sim.game import initial_states
from sim.link import DELIVER, RELAY, STALE, Inbox, LinkSpec, TeamLinks, train_draws
from sim.radio import TeamRadio, parse
from sim.report import provenance
from sim.rollout import play
from sim.settings import declared, like, option
from sim.ticks import Ticks
from trainer.data import Pool, label, past_obs, random_states, size_weights, visited
from trainer.evaluate import team_policy
from trainer.export import Mu, export_model, load_shipped, psi_of
from trainer.model import Config, TeamNet, mlp, param_count


@dataclass
class TrainConfig(Config):
    """A training run: the network's settings (Config) and the recipe's. `trainer train` takes every field
    as an option, with the help text declared here, and every default is the shipped recipe
    (models/fov360-w1)."""

    bearing_loss: float = option(1.0, "scan: weight of a training-only loss that makes the decoded message a "
                                 "bearing: 1 - cos(decoded - the sender's true angle). 0 for deepsets.", min=0.0)
    dagger: int = option(2, "DAgger rounds, spread evenly over the run: states from the policy's own games, "
                         "expert-labelled.", min=0)
    dagger_games: int = option(24, "Games per team size in each DAgger round.", min=1)
    pool_frac: float = option(0.5, "Share of the batches drawn from DAgger states once there are some.",
                              min=0.0, max=1.0)
    iters: int = option(6800, "Optimizer steps.", min=1)
    batch: int = option(256, "States per step.", min=1)
    groups: int = option(4, "Team sizes mixed in one step (the batch is split between them).", min=1)
    max_agents: int = option(0, "Cap on the defenders in one group: a group of N holds min(BATCH / GROUPS, "
                             "MAX_AGENTS / N) states, so a large team costs a step about what a small one does. "
                             "0: no cap.", min=0)
    lr: float = option(1e-3, "Adam learning rate (cosine decay to 5 %).", gt=0.0)
    seed: int = option(1, "Training seed (evaluate on another).")
    n_max: int = option(9, "Largest team size in training (defenders and intruders).", min=1)
    size_bias: float = option(1.5, "Half of the sizes are drawn ~ k**SIZE_BIAS, the rest uniformly.")
    ckpt_every: int = option(500, "Steps between checkpoints (OUT/ckpt.pt).", min=1)
    probe_every: int = option(3400, "Steps between closed-loop probes: policy/expert captures at n = 3, 6, 9, "
                              "15 on paired games, logged and kept in the manifest (0: none).", min=0)
    probe_games: int = option(60, "Games per size in each probe.", min=1)
    radio: str = option("", "Train with a radio (sim.radio): disc:R, disc:LO-HI (each state slot its own range, "
                        "uniform), or pathloss[:name=value,...]. Composes with --comm-dropout. Empty: every "
                        "teammate in range.")
    rounds: int = option(3, "relay: message exchanges unrolled on each training state, one radio hop each; "
                         "each step draws 1..ROUNDS.", min=1)
    latency_ms: str = option("", "Train on stale messages: the links' latency, L or LO-HI ms (each DAgger batch "
                             "and each training group its own, uniform). DAgger games play with it, and their "
                             "states are trained on what each teammate said when its freshest arrived "
                             "message was sent (sim.link, as `trainer eval --latency-ms`). Empty: none.")
    # The link's and the ticks' own declarations (sim.link.LinkSpec, sim.ticks.Ticks), with training's words.
    jitter_ms: float = like(declared(LinkSpec, "jitter_ms"), help="With --latency-ms: each message's delay is "
                            "uniform in latency +- jitter.")
    tick_ms: float = like(declared(Ticks, "tick_ms"), help="With --latency-ms: how long a step stands for, so a "
                          "delay counts in ticks.")
    max_age: int = like(declared(Ticks, "max_age"), 10, "With --latency-ms: the oldest message an agent reads, "
                        "in steps.")
    teacher_kl: float = option(0.0, "Weight of a KL term toward a detached teacher: the same network with every "
                               "teammate in range (no radio, the same comm-dropout and rounds), on the employed "
                               "defenders.", min=0.0)
    beyond_loss: float = option(0.0, "relay: weight of a training-only head on psi's relay features r (with "
                                "--relay-fields: on each of mu's two boundary items) that predicts how many "
                                "teammates beyond the agent's radio range lie in each of BEYOND_BINS angular bins "
                                "on each side (on that side; Poisson loss).", min=0.0)
    init: str = option("", "Start from this model folder's weights (fine-tuning; the network settings must "
                       "match). DAgger's first round is then at step 0, from the model's own games.")

    def model_config(self) -> Config:
        return Config(**{f.name: getattr(self, f.name) for f in fields(Config)})


def check(cfg: TrainConfig) -> None:
    """Raise ValueError naming every option outside its rule (declared with the field) or at odds with another."""
    problems = cfg.problems()
    if cfg.bearing_loss > 0 and cfg.arch != "scan":
        problems.append(f"--bearing-loss needs --arch scan (use --bearing-loss 0), got {cfg.bearing_loss}")
    if cfg.beyond_loss and not (cfg.relay and not cfg.relay_items):
        problems.append("--beyond-loss needs --relay with psi's relay features or --relay-fields (not --relay-items)")
    if cfg.teacher_kl and cfg.latency_ms:
        problems.append("--teacher-kl does not train with --latency-ms")
    if cfg.relay and cfg.width == 0:
        problems.append("--relay needs a message to relay: --width >= 1")
    if cfg.radio:
        try:
            radio_parse(cfg.radio)
        except ValueError as e:
            problems.append(str(e))
    if cfg.latency_ms:
        try:
            latency_range(cfg.latency_ms)
        except ValueError as e:
            problems.append(str(e))
        if cfg.relay or cfg.radio:
            problems.append("--latency-ms does not yet train with --relay or --radio")
    if cfg.init and not (Path(cfg.init) / "manifest.json").is_file():
        problems.append(f"--init {cfg.init}: not a model folder (no manifest.json)")
    if cfg.batch < cfg.groups:
        problems.append(f"--batch must be >= --groups ({cfg.groups}), got {cfg.batch}")
    if problems:
        raise ValueError("; ".join(problems))


# Settings that say only when to checkpoint and probe, not what the steps compute: a resumed run may change them
# (the manifest's config keeps the values it ended with, and `resumed_with` the command).
WHEN_ONLY = ("ckpt_every", "probe_every")


def group_size(cfg: TrainConfig, n: int) -> int:
    """States in one group of teams of n defenders (--batch, --groups, --max-agents)."""
    per = cfg.batch // cfg.groups
    return max(1, min(per, cfg.max_agents // n)) if cfg.max_agents else per


def latency_range(text: str) -> tuple[float, float]:
    """'L' or 'LO-HI' (ms) -> (lo, hi); ValueError otherwise."""
    try:
        lo, _, hi = text.partition("-")
        lo, hi = float(lo), float(hi or lo)
    except ValueError:
        raise ValueError(f"--latency-ms must be L or LO-HI in ms, like 100 or 0-200; got {text!r}") from None
    top = declared(LinkSpec, "latency_ms").metadata["max"]  # the link's own limit
    if not (0 <= lo <= hi <= top):
        raise ValueError(f"--latency-ms must be 0 <= LO <= HI <= {top:g} ms; got {text!r}")
    return lo, hi


def stale_link(cfg: TrainConfig, latency_ms: float) -> LinkSpec:
    return LinkSpec(drop=cfg.comm_dropout, latency_ms=latency_ms, jitter_ms=cfg.jitter_ms)


def ages(cfg: TrainConfig, it: int, group: int, played: np.ndarray, N: int) -> torch.Tensor:
    """Latency in training: (B, N, N) long [receiver, sender], how many steps ago the message each receiver
    reads was said (-1: none), for the states of group `group` at step `it`, whose latest A + 1 states were
    played (B, A+1). The group's latency is uniform in --latency-ms (drawn from (seed, step, group)); the
    messages of the A + 1 steps go through the link model (sim.link.train_draws), and sim.link.Inbox reads
    them as it does in a game."""
    lo, hi = latency_range(cfg.latency_ms)
    L = float(np.random.default_rng([cfg.seed, it, group, 1]).uniform(lo, hi))
    B, A1 = played.shape
    games, _ = train_draws(STALE, it, group, B)  # a state's game is the same at every step of its history
    links = TeamLinks(stale_link(cfg, L), cfg.seed, games, N)
    arrivals = [links.arrival(train_draws(STALE, it, group, B, j)[1], cfg.tick_ms)  # j: oldest first
                for j in range(A1)]
    return torch.from_numpy(stale_ages(arrivals, played))


def stale_ages(arrivals: list[np.ndarray], played: np.ndarray) -> np.ndarray:
    """(B, N, N) the age of the message each receiver reads after the A + 1 steps whose arrivals
    (TeamLinks.arrival, (B, N, N) each, oldest first) are given; played (B, A+1), newest first, says which of
    those steps the state's game had played (a message from before the game began was never said)."""
    A1 = len(arrivals)
    inbox = Inbox(A1 - 1, arrivals[0].shape)
    for j, arr in enumerate(arrivals):
        inbox.add(j, arr)
    first = (A1 - played.sum(1)).reshape(-1, 1, 1)  # the step each state's game began, (B, 1, 1)
    got = inbox.read(A1 - 1, first)
    return np.where(got >= 0, A1 - 1 - got, -1)


radio_parse = functools.lru_cache(parse)  # the training loop asks for the same radio at every step


def delivered(cfg: TrainConfig, it: int, group: int, phi: np.ndarray, purpose: int = DELIVER,
              round: int = 0) -> torch.Tensor | None:
    """What comm-dropout and the radio (sim.radio, from the defenders' angles phi (B, N)) both let through
    at training step `it` to group `group`'s states, (B, N, N) [receiver, sender]; None when every message
    arrives. A state's disc range (disc:LO-HI) follows from its game alone, its losses from the link step."""
    B, N = phi.shape
    games, step = train_draws(purpose, it, group, B, round)
    heard = None
    if cfg.comm_dropout:
        heard = torch.from_numpy(TeamLinks(LinkSpec(drop=cfg.comm_dropout), cfg.seed, games, N).heard(step))
    if not cfg.radio:
        return heard
    r = TeamRadio(radio_parse(cfg.radio), cfg.seed, games, N, max(cfg.width, 1))
    r = torch.from_numpy(r.heard(step, phi))
    return r if heard is None else heard & r


def relay_rounds(cfg: TrainConfig, it: int, group: int, phi: np.ndarray) -> list:
    """A relay's exchange rounds before mu reads: 1..cfg.rounds (drawn from (seed, step), not the run's rng),
    each through comm-dropout and radio draws of its own (sim.link.train_draws) for the same states, so each
    state keeps its radio range in every round, as a game does."""
    if not cfg.relay:
        return []
    k = int(np.random.default_rng([cfg.seed, it, group]).integers(1, cfg.rounds + 1))
    return [delivered(cfg, it, group, phi, RELAY, j) for j in range(k)]


def dagger_part(net: TeamNet | dict, cfg: TrainConfig, rnd: int, n: int, part: np.ndarray, latency: float) -> list:
    """One share of a DAgger round: games `part` of size n at one latency, played with the current policy
    (`net`, or its state_dict on a Ray worker), every 4th visited state kept."""
    if isinstance(net, dict):  # a Ray task: the weights came through the object store
        torch.set_num_threads(1)
        state, net = net, TeamNet(cfg.model_config())
        net.load_state_dict(state)
    net.eval()
    policy = team_policy(psi_of(net), Mu(net), cfg.relay, max(cfg.width, 1))
    radio = radio_parse(cfg.radio) if cfg.radio else None
    stale = dict(tick_ms=cfg.tick_ms, max_age=cfg.max_age) if cfg.latency_ms else {}
    s0 = initial_states(n, 10_000 + cfg.seed * 100 + rnd, part)
    res = play(s0, policy, fov=cfg.fov, record=True, link=stale_link(cfg, latency),
               link_seed=cfg.seed * 7919 + rnd * 100 + n, indices=part, radio=radio, width=max(cfg.width, 1), **stale)
    return visited(res.traj, every=4, history=cfg.max_age if cfg.latency_ms else 0)


def collect(net: TeamNet, cfg: TrainConfig, rnd: int, pool: Pool, weights: np.ndarray, ray=None) -> int:
    """Play closed-loop games with the current policy (through links that drop messages as comm-dropout
    does) and keep every 4th visited state. With `ray` (a connected ray module) each share is a Ray task; the
    states join the pool in the same order, so the run is the same."""
    # With --latency-ms the games play at three latencies across its range, and keep each state's history.
    lat = sorted(set(np.linspace(*latency_range(cfg.latency_ms), 3).tolist())) if cfg.latency_ms else [0.0]
    shares = []
    for n in range(1, cfg.n_max + 1):
        games = np.arange(max(4, int(round(cfg.dagger_games * weights[n - 1] * cfg.n_max))))
        shares += [(n, games[j::len(lat)], L) for j, L in enumerate(lat)]
    if ray is None:
        parts = [dagger_part(net, cfg, rnd, *sh) for sh in shares]
    else:
        state = ray.put({k: v.detach().clone() for k, v in net.state_dict().items()})
        task = ray.remote(num_cpus=1)(dagger_part)
        parts = ray.get([task.remote(state, cfg, rnd, *sh) for sh in shares])
    added = 0
    for states in parts:
        pool.add(*states)
        added += len(states[0])
    net.train()
    return added


NETWORK = [f.name for f in fields(Config) if f.name not in ("fov", "comm_dropout")]  # what the weights fit


def start_from(net: TeamNet, cfg: TrainConfig) -> None:
    """--init: load a model folder's weights into `net`, whose network settings must be that model's."""
    src = load_shipped(cfg.init)
    if differ := [f"--{k.replace('_', '-')} {getattr(src.cfg, k)} there, {getattr(cfg, k)} here"
                  for k in NETWORK if getattr(src.cfg, k) != getattr(cfg, k)]:
        raise ValueError(f"--init {cfg.init} has another network ({'; '.join(differ)})")
    net.load_state_dict(src.state_dict())


BEYOND_BINS = 4  # per side: the arc (0, pi] counter-clockwise, and clockwise, in quarters


def beyond_counts(own: torch.Tensor, agent_mask: torch.Tensor, heard: torch.Tensor | None) -> torch.Tensor:
    """The beyond-range head's target: own (B, N, 2), agent_mask (B, N), heard (B, N, N) [receiver, sender] or
    None (every teammate heard) -> (B, N, 2 * BEYOND_BINS) counts of present teammates not heard, by angular
    offset from the agent, clockwise bins first."""
    phi = torch.atan2(own[..., 1], own[..., 0])
    off = torch.remainder(phi.unsqueeze(1) - phi.unsqueeze(2) + torch.pi, 2 * torch.pi)  # (B, i, j) in [0, 2 pi)
    bins = (off / (2 * torch.pi) * 2 * BEYOND_BINS).long().clamp(0, 2 * BEYOND_BINS - 1)
    far = agent_mask.unsqueeze(1) & (torch.zeros_like(bins, dtype=torch.bool) if heard is None else ~heard)
    return F.one_hot(bins, 2 * BEYOND_BINS).mul(far.unsqueeze(-1)).sum(2).float()


STUCK_AT, STUCK_BEARING = 1000, 0.2  # a bearing error still above this after STUCK_AT steps: warn

PROBE_SEED = 777  # probe games: neither the training seeds nor the evaluation seed
PROBE_SIZES = (3, 6, 9, 15)


PROBE_RADIO = "disc:0.7"  # a model trained with a radio is also probed under this one


def probe(net: TeamNet, cfg: TrainConfig, radio: str = "") -> dict[int, float]:
    """Quick paired closed-loop check: policy/expert capture ratio at a few sizes (under `radio`)."""
    from trainer.evaluate import evaluate

    net.eval()
    w = max(cfg.width, 1)
    res = evaluate(team_policy(psi_of(net), Mu(net), cfg.relay, w), cfg.fov, list(PROBE_SIZES), cfg.probe_games,
                   PROBE_SEED, radio=radio_parse(radio) if radio else None, width=w)
    net.train()
    return {r["n"]: None if r["ratio"] is None else round(r["ratio"], 4) for r in res}  # None: sim.report.ratio


def train(cfg: TrainConfig, out: Path, resume: bool = True, minutes: float | None = None,
          command: str | None = None, show_progress: bool = True, ray=None) -> TeamNet:
    """Train, checkpointing to out/ckpt.pt (resumed if present), then export to `out`. `ray`: a connected ray
    module; DAgger's games then play as Ray tasks (the same data and weights)."""
    check(cfg)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    net = TeamNet(cfg.model_config())
    # Training-only: the beyond-range head reads r (relay_fields: a head per side on the boundary item's input, the
    # field a byte wide, so it needs a hidden layer); it is no part of psi or mu, so it is not exported.
    head = None
    if cfg.beyond_loss:
        head = (torch.nn.ModuleList([mlp(4, cfg.hidden, BEYOND_BINS, 2) for _ in range(2)]) if cfg.relay_fields
                else torch.nn.Linear(cfg.feat, 2 * BEYOND_BINS))
    opt = torch.optim.Adam(list(net.parameters()) + (list(head.parameters()) if head else []), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.iters, eta_min=cfg.lr * 0.05)
    pool = Pool()
    start, elapsed, cpu = 0, 0.0, 0.0
    command = command or shlex.join(sys.argv)
    first_command = command  # a resumed run keeps the command that started it
    ema_loss, ema_acc, ema_bear = None, None, None
    ckpt = out / "ckpt.pt"
    if resume and ckpt.exists():
        st = torch.load(ckpt, weights_only=False)
        try:  # an older checkpoint's settings, read as Config.from_dict reads them
            saved = TrainConfig.from_dict(st["cfg"])
        except ValueError as e:
            raise ValueError(f"{ckpt} cannot be resumed: {e}; use a new --out or --no-resume") from None
        if differ := [f"--{f.name.replace('_', '-')} {getattr(saved, f.name)} there, {getattr(cfg, f.name)} here"
                      for f in fields(cfg) if getattr(saved, f.name) != getattr(cfg, f.name)
                      and f.name not in WHEN_ONLY]:
            raise ValueError(f"{ckpt} was made with a different configuration ({'; '.join(differ)}); "
                             "use a new --out or --no-resume")
        net.load_state_dict(st["net"])
        if head is not None:
            head.load_state_dict(st["head"])
        opt.load_state_dict(st["opt"])
        sched.load_state_dict(st["sched"])
        pool.load_state_dict(st["pool"])
        rng.bit_generator.state = st["rng"]
        torch.set_rng_state(st["torch_rng"])
        start, elapsed, cpu = st["it"], st["elapsed"], st.get("cpu_s", 0.0)
        ema_loss, ema_acc, ema_bear = (list(st.get("ema", ())) + [None] * 3)[:3]
        first_command = st.get("command", first_command)
    elif cfg.init:
        start_from(net, cfg)
    weights = size_weights(cfg.n_max, cfg.size_bias)
    if cfg.init:  # a trained policy's own games are worth learning from at once
        dagger_at = {int(cfg.iters * k / cfg.dagger): k for k in range(cfg.dagger)}
    else:
        dagger_at = {int(cfg.iters * (k + 1) / (cfg.dagger + 1)): k for k in range(cfg.dagger)}
    log = open(out / "log.jsonl", "a")
    t0 = time.perf_counter() - elapsed
    c0 = time.process_time() - cpu  # CPU seconds of training: the budget is one core

    def save(it: int) -> None:
        torch.save({"net": net.state_dict(), "opt": opt.state_dict(), "sched": sched.state_dict(),
                    "pool": pool.state_dict(), "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                    "it": it, "elapsed": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                    "cfg": asdict(cfg), "command": first_command,
                    "ema": (ema_loss, ema_acc, ema_bear),
                    **({"head": head.state_dict()} if head is not None else {})}, ckpt.with_suffix(".tmp"))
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
                added = collect(net, cfg, dagger_at[it], pool, weights, ray)
                log.write(json.dumps({"it": it, "dagger_round": dagger_at[it], "added": added,
                                      "pool": len(pool)}) + "\n")
            # A step mixes `groups` sizes: one size per step makes the gradient swing between sizes.
            logit_parts, label_parts, bear, kl_parts, beyond_parts = [], [], [], [], []
            for group in range(cfg.groups):
                if len(pool) and rng.random() < cfg.pool_frac:
                    states = pool.sample(rng, lambda n: group_size(cfg, n),
                                         {n: weights[n - 1] for n in range(1, cfg.n_max + 1)})
                else:
                    N, M = rng.choice(cfg.n_max, 2, p=weights) + 1
                    states = random_states(rng, group_size(cfg, N), N, M)
                b = label(*states[:4], cfg.fov)
                stale = None
                if len(states) > 4:  # a DAgger state and its history: messages as latency delivers them
                    *past, played = states[4:]
                    stale = past_obs(*past, cfg.fov) + (ages(cfg, it, group, played, states[0].shape[1]),)
                    heard = None  # the ages carry comm-dropout's losses
                else:
                    heard = delivered(cfg, it, group, states[0])
                rounds = relay_rounds(cfg, it, group, states[0])
                lg, err, r = net(b.own, b.intr, b.intr_mask, b.agent_mask, heard, aux=True, rounds=rounds,
                                 stale=stale, relay_state=True)
                bear.append(err[b.agent_mask])
                if cfg.teacher_kl and b.employed.any():  # the same network hearing every teammate (comm-dropout kept)
                    with torch.no_grad():
                        drop = delivered(replace(cfg, radio=""), it, group, states[0])
                        full = [delivered(replace(cfg, radio=""), it, group, states[0], RELAY, j)
                                for j in range(len(rounds))]
                        t = net(b.own, b.intr, b.intr_mask, b.agent_mask, drop, rounds=full)
                    kl_parts.append(F.kl_div(F.log_softmax(lg[b.employed], -1), F.log_softmax(t[b.employed], -1),
                                             log_target=True, reduction="sum"))
                if head is not None and cfg.relay_fields:  # what each boundary item says of the unheard teammates
                    x, ok = r  # (B, N, 2, 4) clockwise first, (B, N, 2)
                    target = beyond_counts(b.own, b.agent_mask, heard if heard is not None else rounds[-1])
                    target = target.view(*target.shape[:2], 2, BEYOND_BINS)  # (B, N, 2, BINS) clockwise first
                    pred = torch.stack([head[0](x[:, :, 0]), head[1](x[:, :, 1])], 2)
                    m = ok & b.agent_mask.unsqueeze(-1)
                    if m.any():
                        beyond_parts.append(F.poisson_nll_loss(pred[m], target[m], log_input=True, reduction="mean"))
                elif head is not None:  # what lies beyond the radio, as the last round left it unheard
                    target = beyond_counts(b.own, b.agent_mask, rounds[-1] if rounds else heard)
                    beyond_parts.append(F.poisson_nll_loss(head(r)[b.agent_mask], target[b.agent_mask],
                                                           log_input=True, reduction="mean"))
                logit_parts.append(lg[b.employed])
                label_parts.append(b.label[b.employed])
            logits, labels = torch.cat(logit_parts), torch.cat(label_parts)
            if len(labels) == 0:
                continue
            loss = F.cross_entropy(logits, labels)  # every employed defender weighs the same
            if kl_parts:  # summed over the employed defenders, then divided by their count: weighed as the CE is
                loss = loss + cfg.teacher_kl * sum(kl_parts) / len(labels)
            if beyond_parts:
                loss = loss + cfg.beyond_loss * sum(beyond_parts) / len(beyond_parts)
            if cfg.bearing_loss:  # teach the message to carry the sender's bearing, the scan's sort key
                loss = loss + cfg.bearing_loss * torch.cat(bear).mean()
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
                rec = {"it": it + 1, "wall_s": time.perf_counter() - t0, "probe": probe(net, cfg)}
                if cfg.radio:
                    rec["probe_radio"] = {"radio": PROBE_RADIO, "ratio": probe(net, cfg, PROBE_RADIO)}
                log.write(json.dumps(rec) + "\n")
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
    if cfg.init:  # what the fine-tuned weights cost before this run
        src = json.loads((Path(cfg.init) / "manifest.json").read_text())
        base = src.get("training", {})
        extra["training"]["init"] = {"model": cfg.init, "training": base, "evaluation": src.get("evaluation")}
        extra["training"]["cpu_s_with_init"] = round(extra["training"]["cpu_s"] + base.get("cpu_s_with_init",
                                                                                         base.get("cpu_s", 0)), 1)
    extra["evaluation"] = probe_history(out / "log.jsonl", cfg)
    extra["radio"] = radio_parse(cfg.radio).to_dict() if cfg.radio else None  # what it trained with
    extra["provenance"] = provenance(command)  # this export's command (a resumed run: the resuming one)
    export_model(net, out, extra)
    return net


def probe_history(log_path: Path, cfg: TrainConfig) -> dict:
    """The closed-loop probes the run logged (paired with the expert, seed PROBE_SEED): the manifest's
    "evaluation figures measured at export". Held-out figures come from `trainer eval` on another seed."""
    probes = []
    for line in Path(log_path).read_text().splitlines():
        rec = json.loads(line)
        if "probe" in rec:
            probes.append({"it": rec["it"], "wall_s": round(rec["wall_s"], 1), "ratio": rec["probe"],
                           **({"radio": rec["probe_radio"]} if "probe_radio" in rec else {})})
    return {"kind": "probe: policy/expert captures, paired games", "seed": PROBE_SEED, "games": cfg.probe_games,
            "sizes": list(PROBE_SIZES), "probes": probes}
