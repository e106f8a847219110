"""A rosbag2 folder written as a sequence of closed MCAP files, so that a run killed at any moment leaves a bag
that opens.

The bag is split as `ros2 bag record --max-bag-duration` splits one: <name>_0.mcap, <name>_1.mcap, ... A file is
closed FLUSH_S after it was opened (at the next step: `rotate_if_due`) and at each game's end (`flush`), and only
then listed in metadata.yaml, which is replaced in one rename. The file being written lives in a hidden folder
(.<name>_<k>/), outside the bag. So a SIGKILL loses at most the open file, and the bag never lists a file that
is not whole. What goes into the files is not decided here (agentnet/ros_messages.py); how each Message record is
packed is agentnet/rosbags_fast.py.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from rosbags.interfaces import Connection
from rosbags.rosbag2.enums import CompressionMode

from agentnet.ros_types import STORE
from agentnet.rosbags_fast import FastMcap, connection

FLUSH_S = 1.0  # a file of the bag is closed (and readable) this long after it was opened, at the next step


class SplitBag:
    """A rosbag2 folder written as a sequence of closed MCAP files <name>_<k>.mcap; metadata.yaml lists the
    closed ones, so the bag opens whatever happens to the writer.

    It drives rosbags' MCAP storage writer itself, without rosbags' bag Writer: that one formats YAML for each
    topic and for the metadata, which made closing a file take half a second.
    `flush_s`: how long a file stays open before `rotate_if_due` closes it (FLUSH_S; 0 closes one at every step,
    which makes the split independent of the clock)."""

    def __init__(self, path: Path, flush_s: float = FLUSH_S):
        if path.exists():
            raise FileExistsError(f"{path} exists already: a recording never overwrites one")
        path.mkdir(parents=True)
        self.path = path
        self.flush_s = flush_s
        self.files: list[dict] = []
        self.topics: dict[str, list] = {}  # name -> [msgtype, hash, message count], in order of first use
        self.conns: dict[str, Connection] = {}  # topic -> its connection (the same id in every file)
        self.seg: FastMcap | None = None
        self.seg_dir: Path | None = None
        self.seg_types: set[str] = set()
        self.seg_topics: set[str] = set()
        self.seg_count = 0
        self.seg_times = [0, 0]
        self.opened = 0.0

    def write(self, topic: str, msgtype: str, stamp: int, data: bytes) -> None:
        if self.seg is None:
            # the storage names its file after its folder: each file is made in a hidden folder of its own and
            # moved into the bag when it is closed
            self.seg_dir = self.path / f".{self.path.name}_{len(self.files)}"
            self.seg_dir.mkdir()
            self.seg = FastMcap(self.seg_dir, CompressionMode.NONE)
            self.seg_types, self.seg_topics, self.seg_count = set(), set(), 0
            self.seg_times, self.opened = [stamp, stamp], time.monotonic()
        conn = self.conns.get(topic)
        if conn is None:
            conn = self.conns[topic] = connection(len(self.conns) + 1, topic, msgtype)
            self.topics[topic] = [msgtype, conn.digest, 0]
        if topic not in self.seg_topics:
            if msgtype not in self.seg_types:
                self.seg.add_msgtype(conn)
                self.seg_types.add(msgtype)
            self.seg.add_connection(conn, "[]")
            self.seg_topics.add(topic)
        self.seg.write(conn, stamp, data)
        self.topics[topic][2] += 1
        self.seg_count += 1
        t = self.seg_times
        if stamp < t[0]:
            t[0] = stamp
        elif stamp > t[1]:
            t[1] = stamp

    def rotate_if_due(self) -> None:
        """At a step: close the file being written if it has been open `flush_s`."""
        if time.monotonic() - self.opened >= self.flush_s:
            self.flush()

    def flush(self) -> None:
        """Close the file being written and add it to metadata.yaml."""
        if self.seg is None:
            return
        seg, self.seg = self.seg, None
        name = f"{self.seg_dir.name[1:]}.mcap"
        f = {"path": name, "starting_time": {"nanoseconds_since_epoch": self.seg_times[0]},
             "duration": {"nanoseconds": self.seg_times[1] - self.seg_times[0]}, "message_count": self.seg_count}
        seg.close(9, json.dumps(self._info([*self.files, f])))  # the storage keeps a copy of the bag's metadata
        os.replace(self.seg_dir / f"{self.seg_dir.name}.mcap", self.path / name)
        self.seg_dir.rmdir()
        self.files.append(f)
        # JSON is YAML: the readers (rosbags, ros2 bag's yaml-cpp) parse it, and it takes no time to write
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(json.dumps({"rosbag2_bagfile_information": self._info(self.files)}, indent=1))
        os.replace(tmp, self.path / "metadata.yaml")

    def _info(self, files: list[dict]) -> dict:
        start = min(f["starting_time"]["nanoseconds_since_epoch"] for f in files)
        end = max(f["starting_time"]["nanoseconds_since_epoch"] + f["duration"]["nanoseconds"] for f in files)
        return {"version": 9, "storage_identifier": "mcap", "relative_file_paths": [f["path"] for f in files],
                "duration": {"nanoseconds": end - start}, "starting_time": {"nanoseconds_since_epoch": start},
                "message_count": sum(f["message_count"] for f in files),
                "topics_with_message_count": [
                    {"topic_metadata": {"name": t, "type": v[0], "serialization_format": "cdr",
                                        "offered_qos_profiles": [], "type_description_hash": v[1]},
                     "message_count": v[2]} for t, v in self.topics.items()],
                "compression_format": "", "compression_mode": "", "files": files, "custom_data": None,
                "ros_distro": STORE.value}

    def close(self) -> None:
        self.flush()
