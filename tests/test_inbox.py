"""One rule for which message a receiver reads (sim.link.Inbox), seen from its three users on the same draws:
a rollout (`trainer eval`'s batched view), a runtime agent fed one message at a time, and training's stale
ages. Every link impairment is on at once: bursty drop, latency, jitter, duplicates, reordering and a radio."""

from __future__ import annotations

import numpy as np
import pytest

from agentnet import wire
from agentnet.agent import Agent
from sim.link import Inbox, LinkSpec, TeamLinks
from sim.radio import RadioSpec, TeamRadio
from sim.rollout import rollout
from trainer.train import stale_ages

N, GAMES, SEED, TICK_MS, MAX_AGE, WIDTH = 5, 3, 11, 20.0, 3, 3
SPEC = LinkSpec(drop=0.3, loss="gilbert", burst=2.0, latency_ms=10.0, jitter_ms=15.0, duplicate=0.3, reorder=0.2,
                reorder_ms=40.0)
RADIOS = [RadioSpec(model="disc", range=0.6, range_hi=1.6), RadioSpec(model="pathloss", unit_m=2000.0)]


def batched(radio: RadioSpec):
    """trainer eval's view: a rollout of GAMES held games records, per step, the sent step each receiver reads
    from each sender (Observation.heard_step), and the defenders' angles the radio judged."""
    seen: list[np.ndarray] = []

    def hold(obs):
        full = np.full((GAMES, N, N), -2, np.int64)  # -2: the game is over
        full[obs.rows] = obs.heard_step
        seen.append(full)
        return np.zeros(obs.own.shape[:2], np.int64)

    res = rollout(N, SEED, games=GAMES, policy=hold, link=SPEC, radio=radio, width=WIDTH, tick_ms=TICK_MS,
                  max_age=MAX_AGE, record=True, max_time=0.6)
    return np.stack(seen), res.traj["phi"], res.steps  # (T, G, N, N), (T+1, G, N), (G,)


def agent_reads(receiver: int, radio: RadioSpec, phi: np.ndarray, steps: np.ndarray) -> dict:
    """A runtime agent in lockstep, fed every teammate's message of every tick (half of them before its own
    observation, half after: the radio's verdict comes with the observation), games back to back as a simulator
    plays them. Returns {(game, step): the sent step it read from each sender (-1: none)}."""
    a = Agent(receiver, WIDTH, link=SPEC, seed=SEED, radio=radio)
    a._state({"seq": 0, "run": "r", "mode": "lockstep", "max_age": MAX_AGE, "tick_ms": TICK_MS, "link_seed": SEED,
              "radio": radio.to_dict()})
    for s in range(N):
        a.alive(f"agentnet/t/alive/{s}", True)
    rng = np.random.default_rng(receiver)
    out, tick = {}, 0
    for g in range(GAMES):
        a.ctl({"type": "start", "tick": tick, "index": g, "game": g})
        for t in range(int(steps[g])):
            msgs = {s: bytes([s, tick >> 8, tick & 255]) for s in range(N) if s != receiver}
            early = {s for s in msgs if rng.random() < 0.5}
            for s in sorted(early):
                a.offer(s, tick, msgs[s], 0.0)
            team = phi[t, g].astype("<f4").tobytes()
            a.observe(wire.pack_obs(tick, g, True, wire.mask(range(N)), 0, np.zeros(2, "<f4").tobytes(), b"",
                                    team))
            o, a.next_obs = a.next_obs, None
            assert a.take_obs(o, 0.0)
            a.said(bytes([receiver, tick >> 8, tick & 255]), 0.0)
            for s in sorted(set(msgs) - early):
                a.offer(s, tick, msgs[s], 0.0)
            read = np.full(N, -1)
            for m in a.heard():
                read[m[0]] = ((m[1] << 8) | m[2]) - (tick - t)  # the sent tick, as a step of this game
            out[g, t] = read
            a.act(0)
            tick += 1
    return out


@pytest.mark.parametrize("radio", RADIOS, ids=["disc-spread", "pathloss"])
def test_the_agent_the_rollout_and_training_read_the_same_messages(radio):
    seen, phi, steps = batched(radio)
    assert (seen[seen >= -1] == -1).any() and (seen >= 0).any()
    # Latency reads older messages, and some are lost to the link or the radio: the case is not trivial.
    T = seen.shape[0]
    now = np.arange(T).reshape(T, 1, 1, 1)
    off = ~np.eye(N, dtype=bool)
    live = (seen >= -1) & off
    assert ((seen < now) & (seen >= 0) & live).any() and ((seen == now) & live).any() and ((seen == -1) & live).any()

    for r in range(N):  # the agent, message by message, reads what the rollout's batched inbox read
        got = agent_reads(r, radio, phi, steps)
        for (g, t), read in got.items():
            np.testing.assert_array_equal(read, seen[t, g, r], err_msg=f"receiver {r}, game {g}, step {t}")

    # Training's stale ages: the window of the last MAX_AGE + 1 steps' arrivals, the radio composed in.
    links = TeamLinks(SPEC, SEED, np.arange(GAMES), N)
    radios = TeamRadio(radio, SEED, np.arange(GAMES), N, WIDTH)
    arrivals = []
    for t in range(T):
        arr = np.where(radios.heard(t, phi[t]), links.arrival(t, TICK_MS), -1)
        arrivals.append(arr)
        window = [arrivals[j] if j >= 0 else np.full_like(arr, -1) for j in range(t - MAX_AGE, t + 1)]
        played = (t - np.arange(MAX_AGE + 1) >= 0)[None].repeat(GAMES, 0)  # (G, A+1), newest first
        age = stale_ages(window, played)
        on = seen[t] >= -1  # games still running at step t
        want = np.where(seen[t] >= 0, t - seen[t], -1)
        np.testing.assert_array_equal(age[on], want[on], err_msg=f"step {t}")


def test_the_inbox_reads_the_freshest_within_max_age_and_the_game():
    box = Inbox(2, (3,))  # one receiver, three senders
    box.arrive(4, 0, 0)
    box.arrive(5, 0, 2)  # in at 7: fresher, but not yet in at 6
    box.arrive(5, 1, 0)
    box.arrive(6, 2, 0)
    box.rule(6, np.array([True, True, False]))  # the radio missed this receiver with sender 2's message of 6
    np.testing.assert_array_equal(box.read(6), [4, 5, -1])
    np.testing.assert_array_equal(box.read(6, first=5), [-1, 5, -1])  # the game began at 5
    np.testing.assert_array_equal(box.read(7), [5, 5, -1])  # 4 is 3 steps old at 7, 5 is in
    np.testing.assert_array_equal(box.read(8), [-1, -1, -1])  # 5 is too old, 6 never reached
    box.prune(8)
    assert sorted(box.ready) == [6] and sorted(box.reach) == [6]
