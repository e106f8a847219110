"""Play seeded games to the end with a defender policy, batched over games."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sim.expert import expert_actions
from sim.game import DT, MAX_TIME, State, initial_states, step
from sim.link import Inbox, LinkSpec, TeamLinks
from sim.observe import Observation, check_fov, observe
from sim.oneonone import EPS, HOLD_TOL
from sim.radio import RadioSpec, TeamRadio

Policy = Callable[[Observation], np.ndarray]  # team observations -> actions (B, N)


@dataclass
class Result:
    captures: np.ndarray  # (G,) per game
    breaches: np.ndarray  # (G,)
    steps: np.ndarray  # (G,) steps until the game ended
    initial_matching: np.ndarray  # (G,) size of the expert matching at t = 0
    # With record=True: phi (T+1, G, N), d_alive (T+1, G, N), p (T+1, G, M, 2), i_alive (T+1, G, M)
    traj: dict | None = None


def expert_policy(s: State, eps: float = EPS) -> np.ndarray:
    act, _ = expert_actions(s.phi, s.p, s.d_alive, s.i_alive, eps=eps, hold_tol=HOLD_TOL, checked=False)
    return act


def play(state: State, policy: Policy | str = "expert", fov: int = 360, dt: float = DT,
         max_time: float = MAX_TIME, record: bool = False, eps: float = EPS,
         link: LinkSpec | None = None, link_seed: int = 0, indices=None, radio: RadioSpec | None = None,
         width: int = 1, tick_ms: float | None = None, max_age: int = 0) -> Result:
    """Play the games in `state` to the end. `policy` is "expert" (full state) or a
    team-level callable on observations. Finished games leave the batch, so cost follows
    the games still running. With `link` and/or `radio`, each step's observations say which messages
    arrive (Observation.heard: sim.link's and sim.radio's draws for game `indices[g]` under `link_seed`;
    `width`, the message's bytes, sizes the radio's frame). With `tick_ms`, the link's delays count in
    ticks of that many ms (sim.link.Inbox): each receiver reads the freshest message of each sender that
    has arrived and is at most `max_age` steps old (Observation.heard_step)."""
    if tick_ms is not None and not (np.isfinite(tick_ms) and tick_ms > 0):
        raise ValueError(f"tick_ms must be > 0, got {tick_ms}")
    check_fov(fov)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be > 0, got {dt}")
    if isinstance(policy, str) and policy != "expert":
        raise ValueError(f"unknown policy {policy!r}; pass 'expert' or a callable")
    G = state.phi.shape[0]
    steps = np.zeros(G, np.int64)
    m0 = (expert_actions(state.phi, state.p, state.d_alive, state.i_alive, eps=eps,
                         checked=False)[1]).sum(1)
    traj = None
    if record:
        traj = {k: [getattr(state, k).copy()] for k in ("phi", "d_alive", "p", "i_alive")}
    live = np.flatnonzero(~state.done)
    games, n = (np.arange(G) if indices is None else np.asarray(indices)), state.phi.shape[1]
    links = None  # a link that loses nothing needs no masks: every message arrives
    latency = tick_ms is not None and link is not None and not link.instant
    if link is not None and (link.drop or latency) and not isinstance(policy, str):
        links = TeamLinks(link, link_seed, games, n)
    radios = None
    if radio is not None and not isinstance(policy, str):
        radios = TeamRadio(radio, link_seed, games, n, width)
    # With ticks, a receiver may read an older message (Observation.heard_step); without, only this step's.
    stale = latency or bool(tick_ms is not None and max_age)
    inbox = Inbox(max_age if stale else 0, (G, n, n)) if links is not None or radios is not None or stale else None
    memory: dict = {}
    for t in range(int(round(max_time / dt))):
        if live.size == 0:
            break
        s = state.take(live)
        if policy == "expert":
            act = expert_policy(s, eps)
        else:
            obs = observe(s.phi, s.d_alive, s.p, s.i_alive, fov)
            if inbox is not None:  # this step's messages join those on their way; the radio decides as they leave
                if links is None:
                    arr = np.zeros((live.size, n, n), np.int64)
                elif latency:
                    arr = links.arrival(t, tick_ms, live)
                else:
                    arr = np.where(links.heard(t, live), 0, -1)
                inbox.add(t, arr, radios.heard(t, s.phi, live) if radios is not None else None, live)
                got = inbox.read(t, rows=live)
                obs.heard = got >= 0
                if stale:
                    obs.heard_step, obs.max_age = got, max_age
            obs.step, obs.rows, obs.memory = t, live, memory
            act = np.asarray(policy(obs))
        step(s, act, dt, eps)
        for k in ("phi", "d_alive", "p", "i_alive", "captures", "breaches"):
            getattr(state, k)[live] = getattr(s, k)
        steps[live] += 1
        if record:
            for k in traj:
                traj[k].append(getattr(state, k).copy())
        live = live[~s.done]
    if record:
        traj = {k: np.stack(v) for k, v in traj.items()}
    return Result(state.captures.copy(), state.breaches.copy(), steps, m0, traj)


def rollout(n: int, seed: int, games: int | None = None, indices=None,
            policy: Policy | str = "expert", fov: int = 360, dt: float = DT,
            max_time: float = MAX_TIME, record: bool = False, eps: float = EPS,
            link: LinkSpec | None = None, link_seed: int | None = None, radio: RadioSpec | None = None,
            width: int = 1, tick_ms: float | None = None, max_age: int = 0) -> Result:
    """Play seeded n vs n games (indices 0..games-1, or `indices`) to the end; with `link` and `radio`,
    messages go through sim.link's links and sim.radio's radio, seeded by `link_seed` (default: the game
    seed, as the runtime does)."""
    if indices is None:
        if games is None or games < 0:
            raise ValueError("give games >= 0 or indices")
        indices = np.arange(games)
    return play(initial_states(n, seed, indices), policy, fov, dt, max_time, record, eps, link,
                seed if link_seed is None else link_seed, indices, radio, width, tick_ms, max_age)
