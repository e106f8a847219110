"""Label-level diagnostics of a radio team: which expert labels need news from beyond one radio hop, and how
often a policy gets them right (the development metric of the relays, docs/radio.md).

On single states (random placements, n defenders against n intruders, 360 degrees: every defender sees every
intruder) under a disc radio of range R, each defender i knows a set of teammates; the *knowledge expert* runs
the expert (sim.expert) on its own exact angle, the quantized angles (sim.baselines.quantize_angle: one byte)
of the teammates it knows, and every intruder, and keeps i's own action, as `engineered` does. Sets of
teammates, each a (B, N_agent, N_about) mask:

    one hop     the teammates i hears (chord distance <= R), itself included
    two hops    and the teammates those hear
    component   every teammate connected to i through the radio
    everyone    every teammate (what quantizing the angles alone costs)
    items       one hop, plus, for each teammate i hears, the farthest teammate that one hears on each side
                (what calibration row (b)'s 3-byte messages can carry after one exchange)

A defender's label is *fixable* (by two hops, or by the component) when the full expert employs it, the
one-hop knowledge expert's action differs from the full expert's, and that wider knowledge gives the full
expert's action. A policy's fixable-label accuracy is its agreement with the full expert on those labels: a
one-hop policy that plays the one-hop expert's action scores 0 there, a relay that passes news on can score 1.

A relay policy is played on each state for `rounds` + 1 steps of the same observation (the state does not
move), so its messages have crossed `rounds` exchanges when mu's action is read: what training unrolls.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sim.baselines import quantize_angle
from sim.expert import expert_actions
from sim.observe import observe
from sim.oneonone import HOLD_TOL
from sim.radio import chord
from trainer.data import random_states

LEVELS = ("one_hop", "two_hops", "component", "everyone", "items")


def hears(phi: np.ndarray, R: float) -> np.ndarray:
    """Disc radio: (B, N_recv, N_send) bool, within chord distance R, the diagonal always."""
    N = phi.shape[-1]
    return (chord(phi[:, :, None], phi[:, None, :]) <= R) | np.eye(N, dtype=bool)[None]


def component(A: np.ndarray) -> np.ndarray:
    """Transitive closure of a reflexive adjacency (B, N, N) by repeated squaring."""
    C = A.copy()
    while True:
        nxt = (C.astype(np.int32) @ C.astype(np.int32)) > 0
        if np.array_equal(nxt, C):
            return C
        C = nxt


def farthest_sides(phi: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each agent, the teammate it hears farthest counter-clockwise and farthest clockwise of it (by the
    angular offset in (-pi, pi] of the quantized angles; itself when none): two (B, N) index arrays."""
    code = quantize_angle(phi)  # (B, N)
    off = (code[:, None, :] - code[:, :, None] + 128) % 256 - 128  # (B, i, j): j's offset from i, in levels
    me = np.arange(phi.shape[-1])[None, :]
    ccw, cw = np.where(A & (off > 0), off, 0), np.where(A & (off < 0), off, 0)
    return (np.where(ccw.max(-1) > 0, ccw.argmax(-1), me), np.where(cw.min(-1) < 0, cw.argmin(-1), me))


def knowledge(phi: np.ndarray, R: float) -> dict[str, np.ndarray]:
    """The teammate sets of the module's docstring, each (B, N_agent, N_about) bool."""
    A = hears(phi, R)
    Ai = A.astype(np.int32)
    B, N = phi.shape
    items = A.copy()
    ccw, cw = farthest_sides(phi, A)
    b = np.arange(B)[:, None, None]
    for side in (ccw, cw):  # i knows side[b, j] for each j it hears
        far = np.zeros((B, N, N), bool)
        far[b, np.arange(N)[None, None, :], side[:, None, :]] = True  # (b, j, far(j))
        items |= (Ai @ far.astype(np.int32)) > 0
    return {"one_hop": A, "two_hops": (Ai @ Ai) > 0, "component": component(A),
            "everyone": np.ones_like(A), "items": items}


def knowledge_expert(phi: np.ndarray, p: np.ndarray, i_alive: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Each agent i's action when it runs the expert on its own exact angle, the quantized angles of the
    teammates known[:, i] and every intruder: (B, N) in {-1, 0, 1}."""
    B, N = phi.shape
    team = np.broadcast_to((quantize_angle(phi) * (2 * np.pi / 256))[:, None, :], (B, N, N)).copy()
    eye = np.eye(N, dtype=bool)[None]
    team = np.where(eye, phi[:, :, None], team)
    act, _ = expert_actions(team.reshape(B * N, N), np.repeat(p, N, 0), known.reshape(B * N, N),
                            np.repeat(i_alive, N, 0), hold_tol=HOLD_TOL, checked=False)
    return act.reshape(B, N, N)[:, np.arange(N), np.arange(N)]


@dataclass
class LabelSet:
    """Held-out states of one (n, R) and their labels: the full expert's act (B, N) and employed (B, N), and
    each knowledge level's action (LEVELS)."""

    n: int
    R: float
    seed: int
    phi: np.ndarray
    p: np.ndarray
    act: np.ndarray
    employed: np.ndarray
    levels: dict[str, np.ndarray]

    def fixable(self, by: str = "component") -> np.ndarray:
        """(B, N) bool: employed, one hop wrong, `by` right."""
        one = self.levels["one_hop"]
        return self.employed & (one != self.act) & (self.levels[by] == self.act)


def label_set(n: int, R: float, states: int, seed: int, chunk: int = 2000) -> LabelSet:
    """`states` random n vs n placements drawn from `seed`, labelled by the full expert and each knowledge
    level under a disc radio of range R."""
    rng = np.random.default_rng([seed, n, int(round(R * 1000))])
    phi, d_alive, p, i_alive = random_states(rng, states, n, n)
    act, emp = expert_actions(phi, p, d_alive, i_alive, hold_tol=HOLD_TOL, checked=False)
    levels = {k: np.empty_like(act) for k in LEVELS}
    for s in range(0, states, chunk):
        sl = slice(s, s + chunk)
        for k, known in knowledge(phi[sl], R).items():
            levels[k][sl] = knowledge_expert(phi[sl], p[sl], i_alive[sl], known)
    return LabelSet(n, R, seed, phi, p, act, emp & d_alive, levels)


def play_static(policy: Callable, ls: LabelSet, rounds: int = 3, chunk: int = 1000) -> np.ndarray:
    """A team policy's actions (B, N) on the label set's states, under its radio: rounds + 1 calls on the same
    observation, so a relay's messages have crossed `rounds` exchanges (a stateless policy gives the same
    action at every call)."""
    B, N = ls.phi.shape
    out = np.empty((B, N), np.int64)
    ones = np.ones((B, N), bool)
    for s in range(0, B, chunk):
        sl = slice(s, s + chunk)
        k = len(ls.phi[sl])
        obs = observe(ls.phi[sl], ones[sl], ls.p[sl], np.ones(ls.p[sl].shape[:2], bool), 360)
        obs.heard, obs.rows, obs.memory = hears(ls.phi[sl], ls.R), np.arange(k), {}
        for t in range(rounds + 1):
            obs.step = t
            a = policy(obs)
        out[sl] = a
    return out


def ratio_se(hit: np.ndarray, mask: np.ndarray) -> tuple[float | None, float | None, int]:
    """Share of `hit` among `mask` (both (B, N)), its standard error with the states as clusters (labels of one
    state are not independent), and the count of labels."""
    a, m = (hit & mask).sum(1).astype(float), mask.sum(1).astype(float)
    total = m.sum()
    if total == 0:
        return None, None, 0
    r = a.sum() / total
    S = len(m)
    se = np.sqrt(S / max(S - 1, 1) * ((a - r * m) ** 2).sum()) / total
    return float(r), float(se), int(total)


def paired_se(hit_a: np.ndarray, hit_b: np.ndarray, mask: np.ndarray) -> tuple[float | None, float | None]:
    """Difference of two policies' shares on the same labels, a - b, and its clustered standard error."""
    d = (hit_a & mask).sum(1).astype(float) - (hit_b & mask).sum(1).astype(float)
    m = mask.sum(1).astype(float)
    total = m.sum()
    if total == 0:
        return None, None
    r = d.sum() / total
    S = len(m)
    return float(r), float(np.sqrt(S / max(S - 1, 1) * ((d - r * m) ** 2).sum()) / total)


def summary(ls: LabelSet, act: np.ndarray | None = None) -> dict:
    """The label set's structure (shares of employed labels; each knowledge level's agreement with the full
    expert) and, given a policy's actions, its agreement and fixable-label accuracy, each (share, se, count)."""
    emp = ls.employed
    out = {"n": ls.n, "R": ls.R, "seed": ls.seed, "states": len(ls.phi), "employed": int(emp.sum()),
           "one_hop_wrong": ratio_se(ls.levels["one_hop"] != ls.act, emp),
           "fixable_two_hops": ratio_se(ls.fixable("two_hops"), emp),
           "fixable_component": ratio_se(ls.fixable("component"), emp),
           "level_agreement": {k: ratio_se(v == ls.act, emp) for k, v in ls.levels.items()}}
    if act is not None:
        right = act == ls.act
        out["agreement"] = ratio_se(right, emp)
        out["fixable_accuracy"] = {"two_hops": ratio_se(right, ls.fixable("two_hops")),
                                   "component": ratio_se(right, ls.fixable("component"))}
        out["one_hop_agreement"] = ratio_se(act == ls.levels["one_hop"], emp)  # plays like the one-hop expert
    return out
