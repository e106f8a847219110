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
import logging
import sys
import time
from pathlib import Path

from agentnet.ros_messages import ACTIONS_LABEL, COUNTED, DECISION_LABEL, DT_NS, NO_ACTION, OUT, RunMessages
from agentnet.ros_types import BYTES, CODES, DIAG, ROWS, STORE, STRING, WORLD, typestore
from agentnet.rosbags_fast import ENCAPSULATION, WorldCdr, cdr_array, cdr_string
from agentnet.splitbag import FLUSH_S, SplitBag
from agentnet.tap import Tap, arrays, dispatch, drain, serve, unarrays

__all__ = ["Recorder", "BagWriter", "main",  # this module's own; the rest where callers have found them
           "RunMessages", "ACTIONS_LABEL", "COUNTED", "DECISION_LABEL", "DT_NS", "NO_ACTION", "OUT",
           "BYTES", "CODES", "DIAG", "ROWS", "STORE", "STRING", "WORLD", "typestore",
           "ENCAPSULATION", "WorldCdr", "cdr_array", "cdr_string", "FLUSH_S", "SplitBag"]
log = logging.getLogger("agentnet.record")


class Recorder(Tap):
    """The simulator's end of a recording: a Tap (agentnet/tap.py) whose child, `python -m agentnet.record`,
    builds, serializes and writes the bag. In its own process the writer never holds the simulator's GIL: as a
    thread it slowed every step it overlapped. `flush_s`: the writer's --flush-s (None: its default, FLUSH_S)."""

    def __init__(self, path: Path, team: str, realtime: bool = False, flush_s: float | None = None):
        self.path = Path(path)
        super().__init__([sys.executable, "-m", "agentnet.record", str(self.path), "--team", team,
                          *(["--realtime"] if realtime else []),
                          *(["--flush-s", repr(flush_s)] if flush_s is not None else [])], "writer")

    def close(self, timeout: float = 120) -> dict:
        """Send what is left, let the writer close the bag; what the recording cost."""
        return {"path": str(self.path), "files": None, "messages": None, "writer_s": None, **super().close(timeout)}


_arrays, _unarrays = arrays, unarrays  # where the tests have found them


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
            if dispatch(self.run, f) == "tick":
                self.bag.rotate_if_due()
            elif f[0] == "final":
                self.bag.flush()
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
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        w = BagWriter(args.bag, args.team, args.realtime, args.flush_s)
    except Exception as e:  # an unwritable target, say: the run goes on, and its report names the cause
        drain(f"{type(e).__name__}: {e}", {"files": 0, "messages": 0, "writer_s": 0.0, "malformed_records": 0})
        return
    serve(w.frame, w.close)


if __name__ == "__main__":
    main()
