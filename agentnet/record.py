"""Record a simulator run as a rosbag2 in MCAP storage, which Foxglove, PlotJuggler, rviz2 and `ros2 bag` open.

This module is the pipe between the simulator and the writer process, and the writer process itself. The
simulator hands its Recorder what happens: the world before each step, the actions, the events, and the record
each agent's action carries (its message as sent and what its links decided, wire.Rec). The Recorder packs it
into msgpack frames and pipes them, once per tick, to `python -m agentnet.record` (main, BagWriter), so that
building and writing the bag never holds the simulator's GIL. The writer unpacks each frame and hands it to:

- agentnet/ros_messages.py, the mapping from the run to standard ROS 2 messages (the same for a bag and for
  live topics);
- agentnet/splitbag.py, the bag's files: closed MCAP files, so a killed run leaves a bag that opens;
- agentnet/rosbags_fast.py, the hand-written CDR and MCAP record packing those two use.

The names they define are imported here too, where the callers have always found them. Topics and codes:
docs/recording.md.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import logging
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np

from agentnet.ros_messages import ACTIONS_LABEL, COUNTED, DECISION_LABEL, DT_NS, NO_ACTION, OUT, RunMessages
from agentnet.ros_types import BYTES, CODES, DIAG, ROWS, STORE, STRING, WORLD, typestore
from agentnet.rosbags_fast import ENCAPSULATION, WorldCdr, cdr_array, cdr_string
from agentnet.splitbag import FLUSH_S, SplitBag

__all__ = ["Recorder", "BagWriter", "main",  # this module's own; the rest where callers have found them
           "RunMessages", "ACTIONS_LABEL", "COUNTED", "DECISION_LABEL", "DT_NS", "NO_ACTION", "OUT",
           "BYTES", "CODES", "DIAG", "ROWS", "STORE", "STRING", "WORLD", "typestore",
           "ENCAPSULATION", "WorldCdr", "cdr_array", "cdr_string", "FLUSH_S", "SplitBag"]
log = logging.getLogger("agentnet.record")


class Recorder:
    """The simulator's end of a recording: it packs what happens into frames and pipes them, once per tick, to
    the writer process (`python -m agentnet.record`), which builds, serializes and writes the bag. In its own
    process the writer never holds the simulator's GIL: as a thread it slowed every step it overlapped.
    Methods may be called from any thread. `flush_s`: the writer's --flush-s (None: its default, FLUSH_S)."""

    def __init__(self, path: Path, team: str, realtime: bool = False, flush_s: float | None = None):
        self.path = Path(path)
        self.proc = subprocess.Popen([sys.executable, "-m", "agentnet.record", str(self.path), "--team", team,
                                      *(["--realtime"] if realtime else []),
                                      *(["--flush-s", repr(flush_s)] if flush_s is not None else [])],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        with contextlib.suppress(OSError):  # a larger pipe absorbs a slow moment of the writer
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
            except OSError as e:  # the writer is gone: the run goes on, its report says the bag stopped
                self.error = f"the writer process ended ({e})"
                log.error("recording stopped: %s", self.error)

    def meta(self, scenario: dict, manifest: dict | None) -> None:
        self._put("meta", scenario, manifest)

    def tick(self, tick: int, game: int, index: int, step: int, phi, d_alive, p, i_alive) -> None:
        """The world at `tick`, before its step; sends what has gathered since the last tick."""
        self._put("tick", tick, time.time_ns(), game, index, step, *_arrays(phi, d_alive, p, i_alive))
        self._send()

    def stepped(self, tick: int, acts: dict[int, int], missing: list[int], captured: list[int],
                intruders_out: list[int], captures: int, breaches: int, game: int, step: int, d_alive) -> None:
        """The actions of `tick` (`d_alive`: who was in play) and what the step did."""
        self._put("stepped", tick, acts, missing, captured, intruders_out, captures, breaches, game, step,
                  d_alive.astype(bool).tobytes())

    def final(self, tick: int, game: int, index: int, step: int, phi, d_alive, p, i_alive, summary: dict) -> None:
        """The world after a game's last step (`tick` is that step's), and the game's figures; the bag's
        file is closed after it."""
        self._put("final", tick, time.time_ns(), game, index, step, *_arrays(phi, d_alive, p, i_alive), summary)
        self._send()

    def act(self, agent: int, payload: bytes) -> None:
        """An act/<id> payload as it came (an action or a report): the writer decodes its record."""
        self._put("act", agent, payload)

    def event(self, ev: dict, tick: int) -> None:
        self._put("event", ev, tick)

    def close(self) -> dict:
        """Send what is left, let the writer close the bag; what the recording cost."""
        self._send()
        out = {"path": str(self.path), "files": None, "messages": None, "writer_s": None, "error": self.error}
        try:
            stdout, _ = self.proc.communicate(timeout=120)  # closes its stdin: the writer's end of input
            out.update(json.loads(stdout.decode().strip().splitlines()[-1]))
        except (subprocess.TimeoutExpired, OSError, ValueError, IndexError) as e:
            self.proc.kill()
            self.proc.wait()
            out["error"] = out["error"] or f"the writer process did not finish ({type(e).__name__})"
        if self.error:
            out["error"] = self.error
        return out


def _arrays(phi, d_alive, p, i_alive) -> list[bytes]:
    return [np.asarray(phi, "<f8").tobytes(), np.asarray(d_alive, bool).tobytes(), np.asarray(p, "<f8").tobytes(),
            np.asarray(i_alive, bool).tobytes()]


def _unarrays(phi: bytes, d_alive: bytes, p: bytes, i_alive: bytes) -> tuple:
    return (np.frombuffer(phi, "<f8"), np.frombuffer(d_alive, bool), np.frombuffer(p, "<f8").reshape(-1, 2),
            np.frombuffer(i_alive, bool))


class BagWriter:
    """The writer process's side: frames in, each handed to the mapping (RunMessages), its messages written to
    the bag (SplitBag), whose file is closed at the step after `flush_s` and at each game's end. A frame that
    fails (a full disk, a malformed frame) stops the recording: the bag keeps what it had, the run goes on, and
    `close` says why."""

    def __init__(self, path: Path, team: str, realtime: bool = False, flush_s: float = FLUSH_S):
        self.bag = SplitBag(Path(path), flush_s)
        self.run = RunMessages(team, self._write, realtime)
        self.error: str | None = None
        self.busy_s = 0.0  # CPU time spent building, serializing and writing
        self.messages = 0

    @property
    def malformed(self) -> int:
        """Agents' records that failed the wire checks (dropped)."""
        return self.run.malformed

    def _write(self, topic: str, msgtype: str, stamp: int, data: bytes) -> None:
        self.bag.write(topic, msgtype, stamp, data)
        self.messages += 1

    def frame(self, f: list) -> None:
        if self.error is not None:
            return
        t0 = time.process_time()
        try:
            kind, args = f[0], f[1:]
            run = self.run
            if kind == "tick":
                run.tick(*args[:5], *_unarrays(*args[5:9]))
                self.bag.rotate_if_due()
            elif kind == "stepped":
                run.stepped(*args[:9], np.frombuffer(args[9], bool))
            elif kind == "final":
                run.final(*args[:5], *_unarrays(*args[5:9]), args[9])
                self.bag.flush()
            elif kind == "act":
                run.act(*args)
            elif kind == "event":
                run.event(*args)
            elif kind == "meta":
                run.meta(*args)
        except Exception as e:  # a full disk, say: the run goes on, its report says the bag stopped
            self.error = f"{type(e).__name__}: {e}"
            log.error("recording stopped: %s", self.error)
        self.busy_s += time.process_time() - t0

    def close(self) -> dict:
        t0 = time.process_time()
        try:
            if self.error is None:
                self.run.close()
            self.bag.close()
        except Exception as e:
            self.error = self.error or f"{type(e).__name__}: {e}"
            log.error("recording: closing the bag failed: %s", self.error)
        self.busy_s += time.process_time() - t0
        return {"files": len(self.bag.files), "messages": self.messages, "writer_s": round(self.busy_s, 3),
                "malformed_records": self.malformed, "error": self.error}


def main(argv: list[str] | None = None) -> None:
    """The writer process: msgpack frames on stdin until it closes, then the bag is closed and its figures
    printed as one JSON line."""
    ap = argparse.ArgumentParser(prog="python -m agentnet.record", description=main.__doc__)
    ap.add_argument("bag", type=Path)
    ap.add_argument("--team", required=True)
    ap.add_argument("--realtime", action="store_true")
    ap.add_argument("--flush-s", type=float, default=FLUSH_S,
                    help="close a file of the bag at the first step this long after it was opened (0: every step)")
    args = ap.parse_args(argv)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the simulator ends the bag
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    stdin = sys.stdin.buffer
    try:
        w = BagWriter(args.bag, args.team, args.realtime, args.flush_s)
    except Exception as e:  # an unwritable target, say: the run goes on, and its report names the cause
        error = f"{type(e).__name__}: {e}"
        log.error("recording stopped: %s", error)
        while stdin.read1(1 << 16):  # to the end, so that the simulator meets no closed pipe
            pass
        print(json.dumps({"files": 0, "messages": 0, "writer_s": 0.0, "malformed_records": 0, "error": error}),
              flush=True)
        return
    unpacker = msgpack.Unpacker(raw=False, strict_map_key=False, max_buffer_size=64 << 20)
    while chunk := stdin.read1(1 << 16):
        unpacker.feed(chunk)
        for f in unpacker:
            w.frame(f)
    print(json.dumps(w.close()), flush=True)


if __name__ == "__main__":
    main()
