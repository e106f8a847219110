"""A live view of a simulator run in the Foxglove app, without ROS: `python -m agentnet.foxglove_live`, a tap's
child (agentnet/tap.py) that serves a Foxglove WebSocket server (foxglove-sdk; the app connects with subprotocol
`foxglove.sdk.v1`). The simulator starts it for `--foxglove PORT`; channels and layout: docs/foxglove.md.

- `/<team>/scene`, foxglove.SceneUpdate: the world before each step and after each game's last step, as the
  bag's `/<team>/world` draws it (perimeter, a sphere per defender and intruder in play, a status text); who is
  out of play is deleted;
- `/<team>/messages`, JSON: each agent's record as it rode on its action (the bytes psi said, its inbox codes);
- `/<team>/links`, JSON: the team's link figures of each step, counted as the bag's link_stats (LinkCounts);
- `/<team>/events`, JSON: the run's events (game start and end, captures, breaches, joins, faults, ...).

Stamps are the bag's (agentnet/ros_messages.py): in lockstep tick k is k * 10 ms, in realtime the wall clock.
foxglove-sdk is imported here only: without it the child says so through tap.drain, and the run goes on.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import threading
import time

import numpy as np

from agentnet import wire
from agentnet.ros_messages import LinkCounts, Stamps, link_figures
from agentnet.tap import dispatch, drain, serve

log = logging.getLogger("agentnet.foxglove_live")

HOST_ENV, WAIT_ENV = "AGENTNET_FOXGLOVE_HOST", "AGENTNET_FOXGLOVE_WAIT_CLIENT_S"  # the simulator passes neither
BACKLOG = 1 << 15  # messages queued per client: the SDK drops a slow client's oldest beyond it
SETTLE_S = 0.2  # after the first subscription to the scene: the rest of that client's subscribe op lands
LINGER_S = 0.5  # at the end, before the server stops: its clients' queues go out (the SDK has no flush)
BALL, PERIMETER_Z = 0.09, 0.002  # the bag's sizes (agentnet/rosbags_fast.py, WorldCdr)
BLUE, RED, GREY, WHITE = (0.15, 0.35, 0.95, 1.0), (0.9, 0.15, 0.1, 1.0), (0.6, 0.6, 0.6, 0.35), (1.0, 1.0, 1.0, 1.0)

LINKS_SCHEMA = {"type": "object", "properties": {
    "tick": {"type": "integer"}, "drop_rate": {"type": ["number", "null"]},
    **{k: {"type": "integer"} for k in ("offered", "delivered", "dropped", "duplicated", "late", "out_of_range",
                                         "missed")}}}
MESSAGES_SCHEMA = {"type": "object", "properties": {
    "agent": {"type": "integer"}, "tick": {"type": "integer"},
    "message": {"type": "array", "items": {"type": "integer"}},  # the w bytes psi said, 0..255
    "inbox": {"type": "array", "items": {"type": "integer"}}}}  # one code per sender id (docs/recording.md)


def defender_id(i: int) -> str:
    return f"defender_{i}"


def intruder_id(j: int) -> str:
    return f"intruder_{j}"


class LiveView:
    """The tap's handler (tap.dispatch calls its methods): each frame becomes messages on the server's channels.
    A frame that fails (a malformed one) is dropped and counted in `failed`; the view goes on."""

    def __init__(self, team: str, port: int, host: str = "127.0.0.1", realtime: bool = False):
        import foxglove
        from foxglove import channels, messages
        from foxglove.websocket import ServerListener

        self.fg, self.m = foxglove, messages
        self.ns, self.realtime = f"/{team}", realtime
        self.ctx = ctx = foxglove.Context()  # kept: the channels close with it
        self.scene = channels.SceneUpdateChannel(f"{self.ns}/scene", context=ctx)
        self.messages = foxglove.Channel(f"{self.ns}/messages", schema=MESSAGES_SCHEMA, context=ctx)
        self.links_ch = foxglove.Channel(f"{self.ns}/links", schema=LINKS_SCHEMA, context=ctx)
        self.events = foxglove.Channel(f"{self.ns}/events", context=ctx)  # schemaless JSON: events differ
        self.subscribed = threading.Event()  # a client subscribed to the scene
        self.clients: set[int] = set()
        view = self

        class Listener(ServerListener):  # called on the server's threads
            def on_subscribe(self, client, channel) -> None:
                view.clients.add(client.id)
                if channel.topic == view.scene.topic():
                    view.subscribed.set()

        self.server = foxglove.start_server(name=f"agentnet {team}", host=host, port=port, context=ctx,
                                            server_listener=Listener(), message_backlog_size=BACKLOG)
        self.url = f"ws://{host}:{self.server.port}"
        self.links = LinkCounts()
        self._stamp = Stamps(realtime)  # the bag's stamps
        self.score = [0, 0]  # this game's captures and breaches so far
        self.scenes = self.logged = self.malformed = self.failed = 0
        self.busy_s = 0.0

    def wait_client(self, timeout: float) -> bool:
        """Wait up to `timeout` s for a client to subscribe to the scene (so that it sees the first step)."""
        if timeout <= 0:
            return False
        ok = self.subscribed.wait(timeout)
        if ok:
            time.sleep(SETTLE_S)
        return ok

    def _log(self, channel, msg, stamp: int) -> None:
        channel.log(msg, log_time=stamp)
        self.logged += 1

    # tap.dispatch's calls ------------------------------------------------------------------------------------

    def frame(self, f: list) -> None:
        t0 = time.process_time()
        try:
            dispatch(self, f)
        except Exception as e:  # a malformed frame: dropped and counted, the view goes on
            self.failed += 1
            if self.failed <= 3:
                log.error("frame %r dropped: %s: %s", f[0] if f else f, type(e).__name__, e)
        self.busy_s += time.process_time() - t0

    def meta(self, scenario: dict, manifest: dict | None) -> None:
        self._log(self.events, {"event": "meta", "scenario": scenario, "manifest": manifest}, self._stamp(0))

    def event(self, ev: dict, tick: int) -> None:
        if ev.get("event") == "game_start":
            self.score = [0, 0]
        self._log(self.events, {**ev, "tick": tick}, self._stamp(max(tick, 0)))

    def tick(self, tick: int, wall: int, game: int, index: int, step: int, phi, d_alive, p, i_alive) -> None:
        self._stamp.went_out(tick, wall)
        self._draw(self._stamp(tick), f"tick {tick} game {game} index {index} step {step}", phi, d_alive, p, i_alive)
        self._link_stats(tick - 2)  # the records of earlier ticks are in by now (as the bag's)

    def final(self, tick: int, wall: int, game: int, index: int, step: int, phi, d_alive, p, i_alive,
              summary: dict) -> None:
        stamp = self._stamp.final(tick, wall)  # the bag's: before the next tick
        self._draw(stamp, f"tick {tick + 1} game {game} index {index} step {step} final", phi, d_alive, p, i_alive)
        self._link_stats(tick - 1)
        self._log(self.events, {"event": "game_end", "game": game, "index": index, **summary, "tick": tick}, stamp)

    def stepped(self, tick: int, acts: dict, missing: list, captured: list, intruders_out: list, captures: int,
                breaches: int, game: int, step: int, d_alive) -> None:
        self.score[0] += int(captures)
        self.score[1] += int(breaches)
        where = {"game": game, "step": step, "tick": tick}
        if captured:
            self._log(self.events, {"event": "capture", "defenders": captured, "intruders_out": intruders_out,
                                    "count": len(captured), **where}, self._stamp(tick))
        if breaches:
            self._log(self.events, {"event": "breach", "count": breaches, **where}, self._stamp(tick))

    def act(self, agent: int, payload: bytes) -> None:
        try:
            a = wire.unpack_act(payload)
        except wire.WireError:
            self.malformed += 1
            return
        r = a.rec
        if r is None:
            return
        if r.message or r.inbox:
            self._log(self.messages, {"agent": int(agent), "tick": a.tick, "message": list(r.message),
                                      "inbox": np.frombuffer(r.inbox, np.int8).tolist()}, self._stamp(max(a.tick, 0)))
        if a.tick >= 0:
            self.links.add(a.tick, r)

    def close(self) -> dict:
        self._link_stats(None)
        return {"url": self.url, "scenes": self.scenes, "messages": self.logged, "clients": len(self.clients),
                "malformed_records": self.malformed, "failed_frames": self.failed, "busy_s": round(self.busy_s, 3)}

    # What is sent --------------------------------------------------------------------------------------------

    def _link_stats(self, upto: int | None) -> None:
        for t, c in self.links.due(upto):
            self._log(self.links_ch, {"tick": t, **link_figures(c)}, self._stamp(t))

    def _draw(self, stamp: int, text: str, phi, d_alive, p, i_alive) -> None:
        m = self.m
        ts = m.Timestamp(sec=stamp // 10**9, nsec=stamp % 10**9)
        identity = m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)

        def color(c):
            return m.Color(r=c[0], g=c[1], b=c[2], a=c[3])

        def pose(x: float, y: float, z: float = 0.0):
            return m.Pose(position=m.Vector3(x=float(x), y=float(y), z=z), orientation=identity)

        def entity(eid: str, **prims):
            return m.SceneEntity(timestamp=ts, frame_id="world", id=eid, **prims)

        def ball(x: float, y: float, c, label: str):
            return {"spheres": [m.SpherePrimitive(pose=pose(x, y), size=m.Vector3(x=BALL, y=BALL, z=BALL),
                                                  color=color(c))],
                    "texts": [m.TextPrimitive(pose=pose(x, y, BALL), billboard=True, font_size=12.0,
                                              scale_invariant=True, color=color(WHITE), text=label)]}

        entities = [entity("perimeter", cylinders=[m.CylinderPrimitive(
            pose=pose(0.0, 0.0), size=m.Vector3(x=2.0, y=2.0, z=PERIMETER_Z), bottom_scale=1.0, top_scale=1.0,
            color=color(GREY))]),
            entity("status", texts=[m.TextPrimitive(
                pose=pose(0.0, 2.2), billboard=True, font_size=14.0, scale_invariant=True, color=color(WHITE),
                text=f"{text}\ncaptures {self.score[0]} breaches {self.score[1]}")])]
        gone = []
        for i, (a, alive) in enumerate(zip(phi, d_alive, strict=True)):
            if alive:
                entities.append(entity(defender_id(i), **ball(math.cos(a), math.sin(a), BLUE, f"d{i}")))
            else:
                gone.append(defender_id(i))
        for j, ((x, y), alive) in enumerate(zip(p, i_alive, strict=True)):
            if alive:
                entities.append(entity(intruder_id(j), **ball(x, y, RED, f"i{j}")))
            else:
                gone.append(intruder_id(j))
        deletions = [m.SceneEntityDeletion(timestamp=ts, type=m.SceneEntityDeletionType.MatchingId, id=e)
                     for e in gone]
        self.scene.log(m.SceneUpdate(deletions=deletions, entities=entities), log_time=stamp)
        self.scenes += 1
        self.logged += 1


def main(argv: list[str] | None = None) -> None:
    """The Foxglove view's process: says it is ready once its server listens (its url), then shows the frames
    on stdin until they end, and prints its figures as one JSON line."""
    ap = argparse.ArgumentParser(prog="python -m agentnet.foxglove_live", description=main.__doc__)
    ap.add_argument("--team", required=True)
    ap.add_argument("--port", type=int, default=8765, help="the port to serve on (0: any free one)")
    ap.add_argument("--host", default=os.environ.get(HOST_ENV, "127.0.0.1"),
                    help=f"the address to bind (0.0.0.0: every interface; default ${HOST_ENV} or 127.0.0.1)")
    ap.add_argument("--realtime", action="store_true")
    ap.add_argument("--wait-client-s", type=float, default=float(os.environ.get(WAIT_ENV, "0") or 0),
                    help="before saying ready (so before the run's first game), wait this long for a client to "
                         f"subscribe to the scene (default ${WAIT_ENV} or 0)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    figures = {"url": None, "scenes": 0, "messages": 0, "clients": 0, "malformed_records": 0, "failed_frames": 0,
               "busy_s": 0.0}
    try:
        import foxglove  # noqa: F401
    except ImportError as e:
        drain(f"no Foxglove view: foxglove-sdk is not installed ({e}); pip install 'agentnet[foxglove]'", figures)
        return
    try:
        view = LiveView(args.team, args.port, args.host, args.realtime)
    except Exception as e:  # a port in use, say: the run goes on, and its report names the cause
        drain(f"no Foxglove view on {args.host}:{args.port}: {type(e).__name__}: {e}", figures)
        return
    # The url on stderr now, whatever the log level: launch and demo log the simulator's line of it only at
    # info, and a client waited for learns a port 0 server's port only from here.
    wait = f" (waiting up to {args.wait_client_s:g} s for a client)" if args.wait_client_s > 0 else ""
    print(f"foxglove view: {view.url}{wait}", file=sys.stderr, flush=True)
    waited = view.wait_client(args.wait_client_s) if args.wait_client_s > 0 else None
    try:
        serve(view.frame, view.close, {"url": view.url, **({"client": waited} if waited is not None else {})})
    finally:
        if view.clients:
            time.sleep(LINGER_S)
        view.server.stop()


if __name__ == "__main__":
    main()
