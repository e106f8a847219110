"""Taps: what happens in a simulator run, piped to a process that keeps it or shows it.

The simulator tells each of its taps the same things, in its own words: the world before each step, the
actions, the events, and each agent's action or report as it came off the wire (its message as sent and what
its links decided, wire.Rec). A Tap packs that into msgpack frames and pipes them, once per tick, to a child
process, so that building and sending what the run looks like never holds the simulator's GIL. Children:

- `python -m agentnet.record`: the rosbag2 (MCAP) of the run (`--record`);
- `python -m agentnet.ros_live`: the same messages as live ROS 2 topics (`--ros2`);
- `python -m agentnet.foxglove_live`: a Foxglove WebSocket server (`--foxglove`).

A child says on its first stdout line, one JSON object, that it is ready (and what a user needs, such as the
port it serves on): Tap.wait_ready returns it, and the simulator waits for it before the first game, so that
the first step is shown too. It reads its frames with `serve`, which hands each to a handler's methods (the
names below), and prints what its handler's `close` returns as its last stdout line: Tap.close returns it.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable

import msgpack
import numpy as np

log = logging.getLogger("agentnet.tap")


class Tap:
    """The simulator's end of one tap: frames in, piped to the child `cmd` once per tick. Methods may be called
    from any thread. `name` says which tap in logs and errors ("recording", "ROS 2 topics", ...)."""

    def __init__(self, cmd: list[str], name: str):
        self.name = name
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        with contextlib.suppress(OSError):  # a larger pipe absorbs a slow moment of the child
            fcntl.fcntl(self.proc.stdin.fileno(), fcntl.F_SETPIPE_SZ, 1 << 20)
        self.lock = threading.Lock()
        self.frames: list[bytes] = []
        self.error: str | None = None

    def _put(self, *frame) -> None:
        b = msgpack.packb(frame)
        with self.lock:
            self.frames.append(b)

    def _send(self) -> None:
        with self.lock:
            data, self.frames = b"".join(self.frames), []
        if data and self.error is None:
            try:
                self.proc.stdin.write(data)
                self.proc.stdin.flush()
            except OSError as e:  # the child is gone: the run goes on, its report says the tap stopped
                self.error = f"the {self.name} process ended ({e})"
                log.error("%s stopped: %s", self.name, self.error)

    def wait_ready(self, timeout: float = 60) -> dict:
        """The child's first line: it is ready (its figures, such as a port). An error (the child ended first, or
        said nothing in time) stops the tap, and the run goes on without it."""
        box: list = []
        reader = threading.Thread(target=lambda: box.append(self.proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(timeout)
        try:
            ready = json.loads(box[0]) if box and box[0] else None
        except ValueError:
            ready = None
        if not isinstance(ready, dict):
            self.error = self.error or f"the {self.name} process did not say it was ready within {timeout:g} s"
            log.error("%s stopped: %s", self.name, self.error)
            return {"error": self.error}
        if ready.get("error"):
            self.error = str(ready["error"])
            log.error("%s stopped: %s", self.name, self.error)
        return ready

    def meta(self, scenario: dict, manifest: dict | None) -> None:
        self._put("meta", scenario, manifest)

    def tick(self, tick: int, game: int, index: int, step: int, phi, d_alive, p, i_alive) -> None:
        """The world at `tick`, before its step; sends what has gathered since the last tick."""
        self._put("tick", tick, time.time_ns(), game, index, step, *arrays(phi, d_alive, p, i_alive))
        self._send()

    def stepped(self, tick: int, acts: dict[int, int], missing: list[int], captured: list[int],
                intruders_out: list[int], captures: int, breaches: int, game: int, step: int, d_alive) -> None:
        """The actions of `tick` (`d_alive`: who was in play) and what the step did."""
        self._put("stepped", tick, acts, missing, captured, intruders_out, captures, breaches, game, step,
                  d_alive.astype(bool).tobytes())

    def final(self, tick: int, game: int, index: int, step: int, phi, d_alive, p, i_alive, summary: dict) -> None:
        """The world after a game's last step (`tick` is that step's), and the game's figures."""
        self._put("final", tick, time.time_ns(), game, index, step, *arrays(phi, d_alive, p, i_alive), summary)
        self._send()

    def act(self, agent: int, payload: bytes) -> None:
        """An act/<id> payload as it came (an action or a report): the child decodes its record."""
        self._put("act", agent, payload)

    def event(self, ev: dict, tick: int) -> None:
        self._put("event", ev, tick)

    def close(self, timeout: float = 120) -> dict:
        """Send what is left and close the pipe; the child's last line (its figures), with `error` set when the
        tap stopped or the child did not finish."""
        self._send()
        out = {"error": self.error}
        try:
            stdout, _ = self.proc.communicate(timeout=timeout)  # closes its stdin: the child's end of input
            out.update(json.loads(stdout.decode().strip().splitlines()[-1]))
        except (subprocess.TimeoutExpired, OSError, ValueError, IndexError) as e:
            self.proc.kill()
            self.proc.wait()
            out["error"] = out["error"] or f"the {self.name} process did not finish ({type(e).__name__})"
        if self.error:
            out["error"] = self.error
        return out


def arrays(phi, d_alive, p, i_alive) -> list[bytes]:
    return [np.asarray(phi, "<f8").tobytes(), np.asarray(d_alive, bool).tobytes(), np.asarray(p, "<f8").tobytes(),
            np.asarray(i_alive, bool).tobytes()]


def unarrays(phi: bytes, d_alive: bytes, p: bytes, i_alive: bytes) -> tuple:
    return (np.frombuffer(phi, "<f8"), np.frombuffer(d_alive, bool), np.frombuffer(p, "<f8").reshape(-1, 2),
            np.frombuffer(i_alive, bool))


def dispatch(handler, f: list) -> str:
    """One frame, as the handler's method call (`tick`, `stepped`, `final`, `act`, `event`, `meta`, with the
    arrays decoded); returns the frame's kind. An unknown kind is ignored."""
    kind, args = f[0], f[1:]
    if kind == "tick":
        handler.tick(*args[:5], *unarrays(*args[5:9]))
    elif kind == "stepped":
        handler.stepped(*args[:9], np.frombuffer(args[9], bool))
    elif kind == "final":
        handler.final(*args[:5], *unarrays(*args[5:9]), args[9])
    elif kind in ("act", "event", "meta"):
        getattr(handler, kind)(*args)
    return kind


def serve(frame: Callable[[list], None], close: Callable[[], dict], ready: dict | None = None) -> None:
    """A tap's child: says it is ready (`ready`: what the user needs to know, such as a port), then hands msgpack
    frames on stdin, each to `frame`, until the simulator closes the pipe; then what `close` returns is printed
    as one JSON line. Ctrl-C reaches the whole process group: the simulator ends the tap, so SIGINT is ignored."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    print(json.dumps({"ready": True, **(ready or {})}), flush=True)
    unpacker = msgpack.Unpacker(raw=False, strict_map_key=False, max_buffer_size=64 << 20)
    stdin = sys.stdin.buffer
    while chunk := stdin.read1(1 << 16):
        unpacker.feed(chunk)
        for f in unpacker:
            frame(f)
    print(json.dumps(close()), flush=True)


def drain(error: str, figures: dict) -> None:
    """A child that could not start (an unwritable folder, no ROS 2): read stdin to its end, so that the
    simulator meets no closed pipe, and say why in the last line."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    log.error("stopped: %s", error)
    print(json.dumps({"ready": False, "error": error}), flush=True)
    while sys.stdin.buffer.read1(1 << 16):
        pass
    print(json.dumps({**figures, "error": error}), flush=True)
