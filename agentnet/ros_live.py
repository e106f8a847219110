"""Live ROS 2 topics of a simulator run (`--ros2`): the topics, types, stamps and bytes of its recorded bag.

`python -m agentnet.ros_live --team T [--realtime]` is a tap's child (agentnet/tap.py): the simulator pipes it
the run, and it hands each frame to the bag's own mapping (agentnet/ros_messages.py RunMessages), whose CDR
bytes go out unchanged, one rclpy publisher per topic, made on the topic's first message with the type the
mapping names. rclpy is imported here only: the simulator never loads it, and without it the run goes on and
its report says why (tap.drain).

Discovery. A DDS publisher that sends before its subscribers are matched loses those messages (here, the first
~11 of a run). So, before it says it is ready, the child waits for the graph to show a subscriber of the team's
topics (then a short while more, for others found at the same time), at most DISCOVERY_S; and a publisher made
later waits, on its first message, until the subscribers the graph knows for its topic are matched. A
subscriber that is already up when the run starts therefore gets every message of the run.

QoS: RELIABLE (a team's messages are counted against the report: none is to be dropped by the transport),
VOLATILE and KEEP_LAST DEPTH, which covers a burst (a child that fell behind catches up many steps at once);
/scenario and /model/manifest, sent once, are TRANSIENT_LOCAL (depth 1), so a late subscriber still gets them.
Topics and QoS: docs/recording.md, "Live topics (--ros2)".
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import re
import time
from collections import Counter

from agentnet.ros_messages import RunMessages, ros_name
from agentnet.tap import dispatch, drain, serve

log = logging.getLogger("agentnet.ros_live")

INSTALL = "live ROS 2 topics (--ros2) need rclpy: pip install 'agentnet[ros2]'"
DISCOVERY_S = 4.0  # Fast DDS re-announces a participant every 3 s: a subscriber missed at first is found by then
SETTLE_S = 0.3  # after the first subscriber is found: others started at the same time
MATCH_S = 0.5  # a new publisher's wait for the subscribers the graph already knows
MATCH_BUDGET_S = 3.0  # all those waits of a run together (a subscriber with an incompatible QoS never matches)
ACK_S = 5.0  # at the end: the last messages acknowledged by every reliable subscriber
DEPTH = 1000
LATCHED = ("scenario", "model/manifest")  # once per run: kept for late subscribers


def msg_class(msgtype: str):
    """The rclpy message class of a type name such as visualization_msgs/msg/MarkerArray."""
    pkg, sub, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{sub}"), name)


class LiveTopics:
    """Frames in (tap.serve), each through RunMessages, its messages published on `node`."""

    def __init__(self, node, team: str, realtime: bool = False):
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        def qos(durability, depth: int) -> QoSProfile:
            return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                              durability=durability)

        self.node, self.ns = node, f"/{team}"
        self.qos_stream = qos(DurabilityPolicy.VOLATILE, DEPTH)
        self.qos_latched = qos(DurabilityPolicy.TRANSIENT_LOCAL, 1)
        self.run = RunMessages(team, self._publish, realtime)
        self.pubs: dict[str, object] = {}  # bag topic -> its publisher (None: its type could not be loaded)
        self.published: Counter[str] = Counter()  # per topic, relative to the team's namespace
        self.errors = 0  # messages not published and frames dropped; the run's topics go on
        self.first_error: str | None = None
        self.match_left = MATCH_BUDGET_S
        self.subscribers = 0  # found before the run
        self.discovery_s = 0.0

    def _fail(self, what: str, e: Exception) -> None:
        self.errors += 1
        if self.first_error is None:
            self.first_error = f"{what}: {type(e).__name__}: {e}"
            log.error("%s (counted in errors; the run's topics go on)", self.first_error)

    def discover(self, timeout: float = DISCOVERY_S) -> int:
        """Wait until the graph shows subscribers of the team's topics, and SETTLE_S more with no new one, at
        most `timeout`; how many it found."""
        t0 = time.monotonic()
        prefix, found, since = ros_name(self.ns) + "/", 0, None
        while (now := time.monotonic()) - t0 < timeout:
            n = sum(self.node.count_subscribers(t) for t, _ in self.node.get_topic_names_and_types()
                    if t.startswith(prefix))
            if n != found:
                found, since = n, now
            elif found and now - since >= SETTLE_S:
                break
            time.sleep(0.02)
        self.subscribers, self.discovery_s = found, round(time.monotonic() - t0, 3)
        return found

    def _publisher(self, topic: str, msgtype: str):
        name = ros_name(topic)
        latched = topic[len(self.ns) + 1:] in LATCHED
        pub = self.node.create_publisher(msg_class(msgtype), name, self.qos_latched if latched else self.qos_stream)
        want, t0 = self.node.count_subscribers(name), time.monotonic()
        end = t0 + min(MATCH_S, self.match_left)
        while pub.get_subscription_count() < want and time.monotonic() < end:
            time.sleep(0.001)
        self.match_left = max(0.0, self.match_left - (time.monotonic() - t0))
        return pub

    def _publish(self, topic: str, msgtype: str, stamp: int, data: bytes) -> None:
        if topic not in self.pubs:
            try:
                self.pubs[topic] = self._publisher(topic, msgtype)
            except Exception as e:  # a type this ROS 2 lacks, say: that topic is not published, the rest are
                self.pubs[topic] = None
                self._fail(f"no publisher for {ros_name(topic)} ({msgtype})", e)
        pub = self.pubs[topic]
        if pub is None:
            self.errors += 1
            return
        try:
            # the CDR bytes as the bag holds them: rclpy sends serialized messages as they are (bytes only: rosbags'
            # serializer returns a memoryview, which rclpy takes for a message and refuses)
            pub.publish(data if type(data) is bytes else bytes(data))
        except Exception as e:
            self._fail(f"publishing on {ros_name(topic)}", e)
            return
        self.published[topic[len(self.ns) + 1:]] += 1

    def frame(self, f: list) -> None:
        try:
            dispatch(self.run, f)
        except Exception as e:  # a malformed frame: dropped and counted, the next one is published
            self._fail("a malformed frame", e)

    def close(self) -> dict:
        """The link statistics still held back, then every message acknowledged (at most ACK_S); the figures."""
        from rclpy.duration import Duration

        try:
            self.run.close()
        except Exception as e:
            self._fail("the run's end", e)
        end, unacked = time.monotonic() + ACK_S, []
        for topic, pub in self.pubs.items():
            left = max(0.0, end - time.monotonic())
            if pub is not None and not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                unacked.append(topic[len(self.ns) + 1:])
        return {"namespace": ros_name(self.ns), "messages": sum(self.published.values()),
                "published": dict(sorted(self.published.items())), "subscribers": self.subscribers,
                "discovery_s": self.discovery_s, "unacked": unacked, "malformed_records": self.run.malformed,
                "errors": self.errors, "first_error": self.first_error,
                "error": None}  # set only when the topics stopped (tap.drain)


def main(argv: list[str] | None = None) -> None:
    """The live topics' process: frames on stdin until it closes, each run event published on ROS 2; then its
    figures as one JSON line."""
    ap = argparse.ArgumentParser(prog="python -m agentnet.ros_live", description=main.__doc__)
    ap.add_argument("--team", required=True)
    ap.add_argument("--realtime", action="store_true")
    ap.add_argument("--discovery-s", type=float, default=float(os.environ.get("AGENTNET_ROS2_DISCOVERY_S",
                                                                              DISCOVERY_S)),
                    help="wait this long at most for subscribers before the run (env AGENTNET_ROS2_DISCOVERY_S)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    empty = {"messages": 0, "published": {}, "errors": 0, "malformed_records": 0}
    try:
        import rclpy
        from rclpy.signals import SignalHandlerOptions
    except ImportError as e:
        drain(f"{INSTALL} ({e})", empty)
        return
    try:
        # the simulator ends this process by closing its pipe, and Ctrl-C is the simulator's (tap.serve)
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node(re.sub(r"\W", "_", f"agentnet_{args.team}"))
        live = LiveTopics(node, args.team, args.realtime)
    except Exception as e:  # no RMW, a bad ROS_DOMAIN_ID, ...: the run goes on without its topics
        drain(f"ROS 2 could not start: {type(e).__name__}: {e}", empty)
        return
    domain = os.environ.get("ROS_DOMAIN_ID", "0")
    found = live.discover(args.discovery_s)
    where = f"{ros_name(live.ns)}/* on ROS_DOMAIN_ID {domain}"
    if found:
        log.info("publishing %s: %d subscriber(s) found in %.2f s", where, found, live.discovery_s)
    else:
        log.info("publishing %s: no subscriber found within %g s; one started later misses the run's first "
                 "messages (start it first; /scenario and /model/manifest are kept for late ones)", where,
                 args.discovery_s)
    try:
        serve(live.frame, live.close, {"namespace": ros_name(live.ns), "domain_id": domain, "subscribers": found,
                                       "discovery_s": live.discovery_s})
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
