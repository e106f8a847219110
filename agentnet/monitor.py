"""`agentnet monitor`: print a team's live traffic (agentnet/<team>/**) as readable lines."""

from __future__ import annotations

import queue
import time

import zenoh

from agentnet import wire

KINDS = ("obs", "msg", "act", "ctl", "alive")


def describe(key: str, payload: bytes) -> str:
    """One readable line for a sample of the team's keys; undecodable payloads say why."""
    parts = key.split("/")
    kind = parts[2] if len(parts) > 2 else "?"
    try:
        if kind == "obs":
            o = wire.unpack_obs(payload)
            own = wire.points(o.own)[0]
            seen = " ".join(f"({x:+.2f},{y:+.2f})" for x, y in wire.points(o.intr))
            return (f"tick {o.tick} game {o.game} alive {o.alive} roster {wire.ids(o.roster)} "
                    f"own ({own[0]:+.3f},{own[1]:+.3f}) sees [{seen}]")
        if kind == "msg":
            tick, m = _msg_any(payload)
            return f"tick {tick} message {m.hex()} ({len(payload)} B on the wire)"
        if kind == "act":
            a = wire.unpack_act(payload)
            what = f"action {a.action:+d}" if a.action is not None else ("report" if a.info and "sent" in a.info
                                                                        else "status")
            return f"tick {a.tick} {what} hears {wire.ids(a.peers)}" + (f" {a.info}" if a.info else "")
        if kind == "ctl":
            return str(wire.unpack_ctl(payload))
    except wire.WireError as e:
        return f"undecodable ({e})"
    return f"{len(payload)} bytes"


def _msg_any(payload: bytes) -> tuple[int, bytes]:
    """A msg of any width (a monitor does not know the team's)."""
    for w in range(wire.MAX_WIDTH + 1):
        try:
            return wire.unpack_msg(payload, w)
        except wire.WireError as e:
            if e.reason != "width":
                raise
    raise wire.WireError("width", "wider than 7")


def watch(z: zenoh.Session, team: str, kinds=KINDS, duration: float | None = None, count: int | None = None,
          out=print) -> int:
    """Print the team's samples of `kinds` until `duration` s or `count` lines. Returns the lines printed."""
    keys = wire.Keys(team)
    q: queue.SimpleQueue = queue.SimpleQueue()
    subs = []
    for k in kinds:
        if k == "alive":
            subs.append(z.liveliness().declare_subscriber(
                keys.alive("*"), lambda s: q.put((str(s.key_expr), "join" if s.kind == zenoh.SampleKind.PUT
                                                  else "leave")), history=True))
        elif k == "ctl":
            subs.append(z.declare_subscriber(keys.ctl, lambda s: q.put((str(s.key_expr), s.payload.to_bytes()))))
        else:
            subs.append(z.declare_subscriber(f"{keys.root}/{k}/*",
                                             lambda s: q.put((str(s.key_expr), s.payload.to_bytes()))))
    t0 = time.monotonic()
    end = t0 + duration if duration else float("inf")
    n = 0
    try:
        while (count is None or n < count) and time.monotonic() < end:
            try:
                key, payload = q.get(timeout=min(0.2, max(end - time.monotonic(), 0.0)))
            except queue.Empty:
                continue
            rel = key[len(keys.root) + 1:]
            line = payload if isinstance(payload, str) else describe(key, payload)
            out(f"{time.monotonic() - t0:9.3f} {rel:<10} {line}")
            n += 1
    finally:
        for s in subs:
            s.undeclare()
    return n
