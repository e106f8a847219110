"""A run published live on ROS 2 (`--ros2`, agentnet/ros_live.py), checked by real rclpy subscribers in their own
processes against the run's report and against the bag of the same run."""

import os
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import msgpack
import numpy as np
import pytest
from rosbags.rosbag2 import Reader
from test_record import _fixed_run

from agentnet import ros_messages
from agentnet.launcher import launch
from agentnet.ros_live import INSTALL, msg_class, ros_name
from agentnet.ros_types import typestore
from agentnet.scenario import parse
from agentnet.tap import Tap, dispatch

pytest.importorskip("rclpy")

# A subscriber process: every topic it is given, raw (the CDR bytes as they came), RELIABLE with a depth that
# holds a whole run (a slow Python callback loses nothing); /scenario and /model/manifest TRANSIENT_LOCAL, as
# published. It says "up" once subscribed; "stop" on stdin ends it once nothing more comes for 0.5 s, and it
# writes [(topic, bytes), ...] as msgpack to OUT. --first TOPIC: it exits as soon as one message of TOPIC came.
SUBSCRIBER = """
import sys, threading, time, msgpack, rclpy
from rclpy.qos import QoSProfile, DurabilityPolicy, ReliabilityPolicy
from agentnet.ros_live import msg_class
out, first, pairs = sys.argv[1], sys.argv[2], [a.split("=") for a in sys.argv[3:]]
rclpy.init()
node = rclpy.create_node("agentnet_test_subscriber")
got = []
def on(topic):
    return lambda data: got.append((topic, data))
for topic, msgtype in pairs:
    latched = topic.endswith(("/scenario", "/model/manifest"))
    qos = QoSProfile(depth=100000, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
    node.create_subscription(msg_class(msgtype), topic, on(topic), qos, raw=True)
stop = threading.Event()
threading.Thread(target=lambda: (sys.stdin.readline(), stop.set()), daemon=True).start()
print("up", flush=True)
last, seen = time.monotonic(), 0
while not (stop.is_set() and time.monotonic() - last > 0.5):
    rclpy.spin_once(node, timeout_sec=0.05)
    if len(got) != seen:
        last, seen = time.monotonic(), len(got)
    if first != "-" and any(t == first for t, _ in got):
        break
with open(out, "wb") as f:
    msgpack.pack(got, f)
node.destroy_node()
rclpy.shutdown()
"""


def _subscriber(tmp_path: Path, env: dict, topics: dict[str, str], first: str = "-") -> tuple[subprocess.Popen, Path]:
    """A subscriber process of `topics` (ROS name -> type), up and subscribed; and where it will write."""
    script, out = tmp_path / "subscriber.py", tmp_path / f"got-{len(list(tmp_path.glob('got-*')))}.msgpack"
    script.write_text(SUBSCRIBER)
    p = subprocess.Popen([sys.executable, str(script), str(out), first, *[f"{t}={m}" for t, m in topics.items()]],
                         env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "up"
    return p, out


def _received(p: subprocess.Popen, out: Path) -> list[tuple[str, bytes]]:
    p.communicate("stop\n", timeout=30)
    assert p.returncode == 0
    return [(t, bytes(b)) for t, b in msgpack.unpackb(out.read_bytes(), raw=False)]


def _topics(team: str, n: int) -> dict[str, str]:
    """The bag's topics of a team of n (docs/recording.md), as ROS names, with their types."""
    T = {"scenario": "std_msgs/msg/String", "model/manifest": "std_msgs/msg/String",
         "world": "visualization_msgs/msg/MarkerArray", "actions": "std_msgs/msg/Int8MultiArray",
         "events": "std_msgs/msg/String", "link_stats": "diagnostic_msgs/msg/DiagnosticArray"}
    for i in range(n):
        T |= {f"agent_{i}/msg": "std_msgs/msg/UInt8MultiArray", f"agent_{i}/inbox": "std_msgs/msg/Int8MultiArray",
              f"agent_{i}/link_decisions": "std_msgs/msg/Int32MultiArray", f"agent_{i}/report": "std_msgs/msg/String"}
    return {ros_name(f"/{team}/{k}"): v for k, v in T.items()}


@pytest.mark.usefixtures("no_leaks")
def test_a_live_launch_reaches_a_subscriber_as_its_bag_holds_it(tiny_model, team, tmp_path, ros_env, monkeypatch):
    """A subscriber up before the run gets every message of it: each topic's messages, byte for byte, are the
    bag's of the same run; a world per step plus one per game's end; each agent's /msg once per message it sent."""
    for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):  # the in-process simulator's children: ros_live
        monkeypatch.setenv(k, ros_env[k])
    # the child stops waiting once it has found the subscriber (0.3 to 2.1 s here): a long bound costs nothing,
    # and a busy machine's slow discovery does not fail the test
    monkeypatch.setenv("AGENTNET_ROS2_DISCOVERY_S", "15")
    topics = _topics(team, 3)
    sub, out = _subscriber(tmp_path, ros_env, topics)
    try:
        sc = parse({"model": str(tiny_model), "team": team, "n": 3, "games": 2, "seed": 4, "max_steps": 40,
                    "agents_per_process": 3, "link": {"drop": 0.3}}, "live.toml")
        rep = launch(sc, bags=tmp_path / "bag", live={"ros2": True})
    finally:
        got = _received(sub, out)
    live = rep["ros2"]
    assert live["error"] is None and live["errors"] == 0 and live["unacked"] == [], live
    assert live["subscribers"] == len(topics) and live["namespace"] == ros_name(f"/{team}")

    # What the subscriber got is what the bag holds, topic by topic, message by message.
    with Reader(tmp_path / "bag") as rd:
        # DDS pads a payload to a multiple of 4 bytes (the CDR's end is unchanged; readers ignore the padding)
        bag = [(ros_name(c.topic), bytes(raw) + b"\0" * (-len(raw) % 4)) for c, _, raw in rd.messages()]
    assert rep["bag"]["messages"] == len(bag) == live["messages"] == len(got)
    by_topic = lambda msgs: {t: Counter(b for u, b in msgs if u == t) for t in {u for u, _ in msgs}}  # noqa: E731
    assert by_topic(got) == by_topic(bag)
    assert set(by_topic(got)) == set(topics)  # every topic of the team, and none besides

    # ... and the report's: the world once a step, and once more after each game; each agent's messages.
    counts = Counter(t for t, _ in got)
    rel = {t: t[len(live["namespace"]) + 1:] for t in topics}
    assert {rel[t]: c for t, c in counts.items()} == live["published"]
    steps = [g["steps"] for g in rep["results"][0]["per_game"]]
    assert counts[ros_name(f"/{team}/world")] == sum(steps) + len(steps)
    assert counts[ros_name(f"/{team}/actions")] == sum(steps)
    for i in range(3):
        a = rep["agents"][str(i)]
        assert counts[ros_name(f"/{team}/agent_{i}/msg")] == a["sent"] == live["published"][f"agent_{i}/msg"] > 0
    ts = typestore()
    worlds = [ts.deserialize_cdr(b, "visualization_msgs/msg/MarkerArray") for t, b in got if rel[t] == "world"]
    texts = [w.markers[-1].text.rstrip() for w in worlds]
    assert texts[0] == "tick 0 game 0 index 0 step 0" and texts[-1].endswith("final")
    stamps = [w.markers[0].header.stamp.sec * 10**9 + w.markers[0].header.stamp.nanosec for w in worlds]
    assert stamps[:3] == [0, ros_messages.DT_NS, 2 * ros_messages.DT_NS]  # lockstep sim time, as the bag


class _Frames(Tap):
    """What the simulator tells a tap, kept as the frames its child unpacks (no child)."""

    def __init__(self):
        self.frames = []

    def _put(self, *frame) -> None:
        self.frames.append(msgpack.unpackb(msgpack.packb(frame), raw=False, strict_map_key=False))

    def _send(self) -> None:
        pass


def _same(a, b) -> bool:
    """An rclpy message and a rosbags one hold the same fields and values (recursively)."""
    if hasattr(a, "get_fields_and_field_types"):
        return all(_same(getattr(a, f), getattr(b, f)) for f in a.get_fields_and_field_types())
    if isinstance(a, str | int | float | bool):
        return a == b
    if isinstance(a, bytes) and isinstance(b, int):  # a `byte` field (DiagnosticStatus.level): rclpy's is bytes
        return a == bytes([b])
    if hasattr(b, "__dataclass_fields__") or (len(a) and hasattr(a[0], "get_fields_and_field_types")):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return np.array_equal(np.asarray(a), np.asarray(b))


def test_every_message_reads_the_same_in_rclpy_as_in_rosbags():
    """The bag's CDR (rosbags, ROS 2 Jazzy definitions) is what this rclpy's types read, field for field, and it
    writes them back at the same length: live topics can carry the bag's bytes unchanged."""
    from rclpy.serialization import deserialize_message, serialize_message
    from rclpy.validate_full_topic_name import validate_full_topic_name

    r = _Frames()
    _fixed_run(r)
    emitted = []
    run = ros_messages.RunMessages("fixed-1", lambda *m: emitted.append((m[0], m[1], bytes(m[3]))))
    for f in r.frames:
        dispatch(run, f)
    run.close()
    ts = typestore()
    assert len(emitted) == 161 and len({t for _, t, _ in emitted}) == 6
    for topic, msgtype, data in emitted:
        validate_full_topic_name(ros_name(topic))
        m = deserialize_message(data, msg_class(msgtype))
        assert _same(m, ts.deserialize_cdr(data, msgtype)), (topic, msgtype)
        assert len(serialize_message(m)) == len(data)  # (its padding bytes are not zeroed: they differ)
    assert ros_name("/crash-restart-4242/agent_3/msg") == "/crash_restart_4242/agent_3/msg"
    assert ros_name("/3v3/world") == "/_3v3/world"


@pytest.mark.usefixtures("no_leaks")
def test_a_late_subscriber_gets_the_scenario_and_bad_frames_are_counted(tmp_path, ros_env, monkeypatch):
    """With no subscriber, the child waits its discovery time and goes on; a subscriber that comes mid-run gets
    /scenario (TRANSIENT_LOCAL); a malformed frame is dropped and counted, and every other message is sent."""
    for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
        monkeypatch.setenv(k, ros_env[k])
    monkeypatch.setenv("AGENTNET_ROS2_DISCOVERY_S", "0.5")
    tap = Tap([sys.executable, "-m", "agentnet.ros_live", "--team", "fixed-1"], "ROS 2 topics")
    try:
        ready = tap.wait_ready()
        assert ready["ready"] is True and ready["subscribers"] == 0 and ready["discovery_s"] >= 0.5
        assert ready["domain_id"] == ros_env["ROS_DOMAIN_ID"]
        _fixed_run(tap)
        tap._put("tick", 1)  # malformed
        tap._put("no such kind", 1)  # ignored, as every tap's child ignores it
        tap._send()
        sub, out = _subscriber(tmp_path, ros_env, {"/fixed_1/scenario": "std_msgs/msg/String"}, "/fixed_1/scenario")
        sub.wait(30)
    finally:
        figures = tap.close()
    got = _received(sub, out)
    assert len(got) == 1 and b'"seed":7' in got[0][1]
    assert figures["error"] is None and figures["errors"] == 1 and "malformed frame" in figures["first_error"]
    assert figures["messages"] == 161 and figures["malformed_records"] == 2
    assert figures["published"]["world"] == 16 and figures["published"]["agent_2/msg"] == 8


@pytest.mark.usefixtures("no_leaks")
def test_without_rclpy_the_tap_says_how_to_install_it(tmp_path, monkeypatch):
    """No rclpy: the child says why at once (not ready, `pip install 'agentnet[ros2]'`), reads the run to its end
    and ends, so the simulator's run goes on."""
    fake = tmp_path / "no_ros" / "rclpy"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('No module named rclpy')\n")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(fake.parent), os.environ.get("PYTHONPATH", "")]))
    t0 = time.monotonic()
    tap = Tap([sys.executable, "-m", "agentnet.ros_live", "--team", "x"], "ROS 2 topics")
    ready = tap.wait_ready()
    assert ready["ready"] is False and INSTALL in ready["error"] and "pip install 'agentnet[ros2]'" in INSTALL
    _fixed_run(tap)
    figures = tap.close()
    assert INSTALL in figures["error"] and figures["messages"] == 0 and tap.proc.returncode == 0
    assert time.monotonic() - t0 < 20


@pytest.mark.parametrize("flag,module,extra", [(["--ros2"], "rclpy", "ros2"), (["--foxglove", "0"], "foxglove",
                                                                                 "foxglove")])
def test_a_live_view_without_its_extra_is_a_clear_error_before_anything_starts(flag, module, extra, monkeypatch):
    import importlib.util

    from typer.testing import CliRunner

    from agentnet.cli import app

    find = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == module else find(name, *a))
    r = CliRunner().invoke(app, ["sim", "--n", "2", "--start-timeout", "1", *flag])
    assert r.exit_code == 2
    assert f"needs {module}, which is not installed: pip install 'agentnet[{extra}]'" in r.output
