"""Closed-loop evaluation: policy and expert on the same seeded games (paired).

A learned policy runs its exported psi/mu per agent, batched over every agent of every game:
psi on each agent's own observation, then mu on that observation and the messages it heard
(its own always; a teammate's unless the link lost it). This is what the daemons run. Message loss
is drawn by sim.link, seeded like the runtime's links (link seed = game seed), so a lockstep run
plays the games evaluated here, lossy links included.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from sim.baselines import engineered, flood, greedy
from sim.link import LinkSpec
from sim.observe import Observation
from sim.radio import RadioSpec
from sim.report import size_entry
from sim.rollout import rollout

BASELINES = ("expert", "greedy", "engineered", "flood")


def parse_sizes(text: str) -> list[int]:
    """'1-15' or '3,6,9,15' -> sorted sizes; clear error otherwise."""
    try:
        if "-" in text and "," not in text:
            lo, hi = (int(x) for x in text.split("-"))
            sizes = list(range(lo, hi + 1))
        else:
            sizes = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--sizes must be a range like 1-15 or a list like 3,6,9; got {text!r}") from None
    if not sizes or min(sizes) < 1:
        raise ValueError(f"--sizes must name team sizes >= 1; got {text!r}")
    return sorted(set(sizes))


def team_policy(psi: Callable, mu: Callable, relay: bool = False, width: int = 1) -> Callable:
    """Team-level callable over Observation running psi/mu per agent, batched; an agent hears the
    messages obs.heard says arrived (every teammate's when it is None). A relay's psi also reads what
    the agent heard the step before (kept in obs.memory; nothing at a game's first step)."""

    @torch.no_grad()
    def policy(obs: Observation) -> np.ndarray:
        B, N, M, _ = obs.intr.shape
        K = B * N
        own = torch.from_numpy(obs.own.astype(np.float32)).reshape(K, 2)
        intr = torch.from_numpy(np.ascontiguousarray(obs.intr, dtype=np.float32)).reshape(K, M, 2)
        seen = torch.from_numpy(obs.intr_mask).reshape(K, M)
        heard = np.broadcast_to(obs.agent_mask[:, None, :], (B, N, N)).copy()  # (B, recv, send)
        if obs.heard is not None:
            heard &= obs.heard
        if relay and obs.heard_step is not None:
            raise ValueError("a relay model does not yet play with latency in ticks (--latency-ms, --max-age)")
        if relay:
            mem = obs.memory if obs.memory is not None else {}
            rows = np.arange(B) if obs.rows is None else obs.rows
            if obs.step == 0 or "relay_said" not in mem:  # a game's first step: nothing heard before
                G = int(rows.max()) + 1
                mem["relay_said"] = torch.zeros(G, N, width, dtype=torch.uint8)
                mem["relay_heard"] = np.zeros((G, N, N), bool)
            idx = torch.from_numpy(rows)
            before = mem["relay_said"][idx].reshape(B, 1, N, width).expand(B, N, N, width).reshape(K, N, width)
            msg = psi(own, intr, seen, before.contiguous(),
                      torch.from_numpy(mem["relay_heard"][rows]).reshape(K, N))  # (K, w) uint8
            mem["relay_said"][idx] = msg.reshape(B, N, width)
            mem["relay_heard"][rows] = heard  # what mu reads now is what psi reads at the next step
        else:
            msg = psi(own, intr, seen)  # (K, w) uint8
        w = msg.shape[-1]
        if obs.heard_step is None:
            team = msg.reshape(B, 1, N, w).expand(B, N, N, w)
        else:
            team = _stale(obs, msg.reshape(B, N, w))
        act = mu(own, intr, seen, team.reshape(K, N, w).contiguous(), torch.from_numpy(heard).reshape(K, N))
        return np.where(obs.agent_mask, act.numpy().reshape(B, N), 0)

    return policy


def _stale(obs: Observation, said: torch.Tensor) -> torch.Tensor:
    """Latency in ticks: (B, N_recv, N_send, w), what each receiver reads from each sender, the message of the
    step obs.heard_step names (kept in obs.memory; zeros where it is -1, which mu masks anyway)."""
    B, N, w = said.shape
    rows = np.arange(B) if obs.rows is None else obs.rows
    hist = obs.memory.setdefault("said", {}) if obs.memory is not None else {}
    if obs.step == 0:
        hist.clear()
    full = torch.zeros(int(rows.max()) + 1, N, w, dtype=said.dtype)
    full[torch.from_numpy(rows)] = said
    hist[obs.step] = full
    for t in [t for t in hist if t < obs.step - obs.max_age]:  # too old for any receiver now
        del hist[t]
    used = obs.heard_step[obs.heard_step >= 0]
    team = torch.zeros(B, N, N, w, dtype=said.dtype)
    step = torch.from_numpy(obs.heard_step)
    idx = torch.from_numpy(rows)
    for t in np.unique(used).tolist():
        sel = step == t  # (B, N, N)
        team[sel] = hist[t][idx].unsqueeze(1).expand(B, N, N, w)[sel]
    return team


def baseline_policy(name: str):
    if name == "expert":
        return "expert"
    if name == "greedy":
        return greedy
    if name == "engineered":
        return engineered
    if name == "flood":
        return flood
    raise ValueError(f"unknown policy {name!r}; use a model folder or one of {', '.join(BASELINES)}")


def load_policy(name: str, backend: str | None = None, n: int | None = None) -> tuple[Callable | str, int]:
    """A model folder or a baseline name -> (team policy, message width for the radio's frames). `backend`: what
    runs psi and mu (agentnet.model.load_model); `n`: ready it for teams of n (compiled programs)."""
    if name in BASELINES:
        return baseline_policy(name), 1
    from agentnet.model import load_model

    m = load_model(name, backend=backend)
    if n is not None:
        m.prepare(n)
    w = max(m.width, 1)
    return team_policy(m.psi, m.mu, m.relay, w), w


_LOADED: dict[tuple, tuple] = {}  # a worker process's policies, loaded once per backend and team size


def _play_part(name: str, n: int, seed: int, idx: np.ndarray, fov: int, link, radio, tick_ms=None,
               max_age: int = 0, backend: str | None = None) -> tuple:
    """A worker's share of one size: the policy's and the expert's captures on games idx."""
    torch.set_num_threads(1)
    if (name, backend, n) not in _LOADED:
        _LOADED[(name, backend, n)] = load_policy(name, backend, n)
    policy, width = _LOADED[(name, backend, n)]
    pol = rollout(n, seed, indices=idx, policy=policy, fov=fov, link=link, radio=radio, width=width, tick_ms=tick_ms,
                  max_age=max_age).captures
    return pol, rollout(n, seed, indices=idx, policy="expert", fov=fov).captures


def evaluate(policy, fov: int, sizes: list[int], games: int, seed: int, progress=None,
             link: LinkSpec | None = None, radio: RadioSpec | None = None, width: int = 1, pool=None,
             jobs: int = 1, tick_ms: float | None = None, max_age: int = 0, backend: str | None = None) -> list[dict]:
    """Per size: the policy's and the expert's captures on the same games; the policy's messages go
    through `link` and `radio` (sim.link, sim.radio, seeded by `seed`; the radio's frames hold `width`
    bytes), the expert's need none. With `tick_ms`, the link's delays count in ticks and each agent reads the
    freshest message of each teammate up to `max_age` steps old (sim.rollout.play). With `pool` (a
    concurrent.futures executor of k = `jobs` workers), `policy` is
    a model folder or a baseline name, and game i % k goes to worker i % k: every draw depends on the game
    index alone, so the games are those of one process; the workers load it on `backend`."""
    out = []
    for n in sizes:
        idx = np.arange(games)
        if pool is not None:
            k = jobs
            parts = [pool.submit(_play_part, policy, n, seed, idx[j::k], fov, link, radio, tick_ms, max_age, backend)
                     for j in range(k)]
            pol, exp = np.zeros(games, np.int64), np.zeros(games, np.int64)
            for j, f in enumerate(parts):
                pol[j::k], exp[j::k] = f.result()
        else:
            pol = rollout(n, seed, indices=idx, policy=policy, fov=fov, link=link, radio=radio, width=width,
                          tick_ms=tick_ms, max_age=max_age).captures
            exp = rollout(n, seed, indices=idx, policy="expert", fov=fov).captures
        out.append(size_entry(n, [{"index": int(i), "expert": int(a), "policy": int(b)}
                                  for i, a, b in zip(idx, exp, pol, strict=True)]))
        if progress is not None:
            progress(n, out[-1])
    return out


def run_eval(cfg, link: LinkSpec, pool=None, jobs: int = 1, sizes=None) -> dict:
    """`trainer eval` without its console: an EvalConfig and a checked link -> the results dict it writes
    (docs/design.md, section 7). `pool`: an executor of `jobs` workers (or trainer.cluster.RayPool) that plays
    chunks of games from the model folder's name; `sizes`: wraps the list of sizes (a progress bar).
    ValueError for a model folder or setting that cannot be played."""
    from sim.radio import parse as radio_parse

    stale, max_age = cfg.stale(link), cfg.age(link)
    sz = parse_sizes(cfg.sizes)
    radio_spec = radio_parse(cfg.radio) if cfg.radio else None
    backend = None
    if cfg.model in BASELINES:
        width, comm, f, w = None, None, cfg.fov or 360, 1
        policy = baseline_policy(cfg.model)
    else:
        from agentnet.model import default_backend, load_model

        # auto plays TorchScript here: each call batches every game's agents, where the compiled programs (tuned
        # for one agent's call) were slower: 374 s against 285 at n = 15, 200 games (docs/performance.md)
        backend = cfg.backend or default_backend()
        m = load_model(cfg.model, backend="torchscript" if backend == "auto" else backend)
        f = cfg.fov or m.fov
        width, comm, backend = m.width, m.manifest.get("comm_dropout"), m.backend
        w = max(m.width, 1)
    rows, ran = [], []
    for n in (sizes or list)(sz):
        if backend is not None:
            m.prepare(n)  # compiled: its programs for n are built (or loaded) here, once, not in the workers
            backend = m.backend  # auto: TorchScript for a size whose programs are not built here
            ran.append(backend)
            policy = team_policy(m.psi, m.mu, m.relay, w)
        rows += evaluate(cfg.model if pool is not None else policy, f, [n], cfg.games, cfg.seed, link=link,
                         radio=radio_spec, width=w, pool=pool, jobs=jobs, tick_ms=cfg.tick_ms if stale else None,
                         max_age=max_age, backend=backend)
    if ran:  # what played: one backend, or "compiled, torchscript" where the sizes differ
        backend = ", ".join(dict.fromkeys(ran))
    return {"model": cfg.model, "backend": backend, "fov": f, "width": width, "comm_dropout": comm, "drop": link.drop,
            "seed": cfg.seed,
            "link": link.to_dict(), "radio": radio_spec.to_dict() if radio_spec else None,
            "tick_ms": cfg.tick_ms if stale else None, "max_age": max_age, "results": rows}
