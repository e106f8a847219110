"""Robot I/O through ROS 2 (docs/ros2.md): an agent's observation from its robot's topics, its action back as one.

Per robot i, under a prefix (default /robot_{id}):
    <prefix>/pose        geometry_msgs/msg/PoseStamped   the robot's own x, y (metres, in `frame`)
    <prefix>/detections  geometry_msgs/msg/PoseArray     the intruders it sees (same frame; empty: none)
    <prefix>/cmd         geometry_msgs/msg/TwistStamped  the action: angular.z = a rad/s, linear = a * unit_m *
                                                         (-sin phi, cos phi) m/s; stamped with the pose it answers
The frame's origin is the perimeter's centre; one game unit is `unit_m` metres. A stamp T is tick
round(T / DT_NS) (sim time in lockstep: tick k is stamped k * sim.game.DT s).

Two sides, both here so that they agree on every conversion:
- AgentRos: the subscriptions and publishers of a container's hosted agents (agentnet/container.py). It joins a
  pose stamped T with the detections stamped T (waiting up to the comm deadline for them), checks every message
  (a bad one is dropped and counted in the agent's drops, never a crash), hands the agent a wire.Obs, and
  publishes the agent's action as cmd. With no pose for `input_timeout_ms` it publishes a hold (zero twist).
- StandIn: `agentnet sim --io ros2`, the robots' side: each in-play robot's detections, then its pose, and
  each cmd read back as an action (sign of angular.z).
rclpy is imported here only, inside the classes that need it, so that the rest of agentnet runs without it.
Each process runs one rclpy context of its own, one node and a SingleThreadedExecutor on a daemon thread;
callbacks only decode, take the caller's lock briefly and wake its main loop.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from agentnet import wire
from agentnet.ros_messages import DT_NS

log = logging.getLogger("agentnet.ros")
DEPTH = 10  # KEEP_LAST depth of every topic: a lockstep run has one message per topic in flight
DETECTIONS_KEPT = 16  # detections kept per robot, by stamp, for the join
ALL = (1 << wire.MAX_AGENTS) - 1  # the roster of a ROS-fed observation, before the consumed are taken out
QOS = ("reliable", "best-effort")


@dataclass
class RosSpec:
    """How a team's robots are reached on ROS 2 (the --ros-* options)."""

    prefix: str = "/robot_{id}"  # a format string: the topics of robot i live under prefix.format(id=i)
    frame: str = "world"  # every pose, detection and command is in this frame
    unit_m: float = 1.0  # metres per game unit (the perimeter's radius in metres)
    input_timeout_ms: float = 500.0  # no pose this long after the last: hold (a zero twist)
    qos: str = "reliable"  # the agent's subscriptions; best-effort also hears sensor-data publishers

    def validate(self) -> RosSpec:
        try:
            names = [self.prefix.format(id=i) for i in (0, 1)]
        except (KeyError, IndexError, ValueError) as e:
            raise ValueError(f"--ros-prefix {self.prefix!r} is not a format string with only {{id}} ({e})") from None
        if names[0] == names[1]:
            raise ValueError(f"--ros-prefix {self.prefix!r} names every robot's topics the same: put {{id}} in it")
        for name in names:
            if not _topic_ok(name):
                raise ValueError(f"--ros-prefix {self.prefix!r} gives {name!r}, not a ROS 2 topic name "
                                 "(/, letters, digits, _; no // and no trailing /)")
        if not self.frame or not all(c.isalnum() or c in "_/" for c in self.frame):
            raise ValueError(f"--frame {self.frame!r}: a frame id is letters, digits, _ and /")
        if not (math.isfinite(self.unit_m) and self.unit_m > 0):
            raise ValueError(f"--unit-m must be a positive number of metres, got {self.unit_m}")
        if not (math.isfinite(self.input_timeout_ms) and self.input_timeout_ms > 0):
            raise ValueError(f"--input-timeout-ms must be positive, got {self.input_timeout_ms}")
        if self.qos not in QOS:
            raise ValueError(f"--ros-qos must be {' or '.join(QOS)}, got {self.qos!r}")
        return self

    def topics(self, i: int) -> tuple[str, str, str]:
        base = self.prefix.format(id=i)
        return f"{base}/pose", f"{base}/detections", f"{base}/cmd"

    def to_dict(self) -> dict:
        return asdict(self)


def _topic_ok(name: str) -> bool:
    body = name[1:] if name.startswith("/") else name
    if not body or "//" in name or name.endswith("/"):
        return False
    return all(part and not part[0].isdigit() and all(c.isalnum() or c == "_" for c in part)
               for part in body.split("/"))


# Conversions (no rclpy: they take and fill message objects) --------------------------------------------------

class BadInput(ValueError):
    """A ROS message that is dropped; `reason` is the drop counter it lands in."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def stamp_ns(header) -> int:
    return int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)


def set_stamp(header, ns: int) -> None:
    header.stamp.sec, header.stamp.nanosec = divmod(int(ns), 10**9)


def tick_of(ns: int) -> int:
    """The tick a stamp stands for: round(ns / DT_NS), in integers (a wall-clock stamp has more digits than a
    float holds)."""
    return (ns + DT_NS // 2) // DT_NS


def pose_xy(msg, spec: RosSpec) -> np.ndarray:
    """A PoseStamped -> the robot's (x, y) in game units, float32 as psi and mu take it."""
    if msg.header.frame_id != spec.frame:
        raise BadInput("wrong_frame")
    p = msg.pose.position
    xy = np.array([p.x, p.y], np.float64) / spec.unit_m
    if not np.isfinite(xy).all():
        raise BadInput("not_finite")
    return xy.astype(np.float32)


def detections_xy(msg, spec: RosSpec) -> np.ndarray:
    """A PoseArray -> (m, 2) intruder positions in game units, float32."""
    if msg.header.frame_id != spec.frame:
        raise BadInput("wrong_frame")
    if len(msg.poses) > wire.MAX_INTRUDERS:
        raise BadInput("too_many_detections")
    xy = np.array([(q.position.x, q.position.y) for q in msg.poses], np.float64).reshape(-1, 2) / spec.unit_m
    if not np.isfinite(xy).all():
        raise BadInput("not_finite")
    return xy.astype(np.float32)


def fill_cmd(msg, spec: RosSpec, ns: int, action: int, own) -> None:
    """A TwistStamped for `action` (-1, 0, +1) of the robot at `own` (game units), stamped `ns`: angular.z in
    rad/s about the centre, and the same motion as a velocity along the perimeter for a holonomic base."""
    set_stamp(msg.header, ns)
    msg.header.frame_id = spec.frame
    phi = math.atan2(float(own[1]), float(own[0]))
    msg.twist.angular.z = float(action)
    msg.twist.linear.x = action * spec.unit_m * -math.sin(phi)
    msg.twist.linear.y = action * spec.unit_m * math.cos(phi)


def action_of(msg, spec: RosSpec) -> int:
    """A TwistStamped -> the action it carries, sign(angular.z)."""
    if msg.header.frame_id != spec.frame:
        raise BadInput("wrong_frame")
    z = msg.twist.angular.z
    if not math.isfinite(z):
        raise BadInput("not_finite")
    return (z > 0) - (z < 0)


def fill_pose(msg, spec: RosSpec, ns: int, xy) -> None:
    set_stamp(msg.header, ns)
    msg.header.frame_id = spec.frame
    msg.pose.position.x, msg.pose.position.y = float(xy[0]) * spec.unit_m, float(xy[1]) * spec.unit_m
    msg.pose.orientation.w = 1.0


def fill_detections(msg, spec: RosSpec, ns: int, xy, pose_type) -> None:
    set_stamp(msg.header, ns)
    msg.header.frame_id = spec.frame
    poses = []
    for x, y in np.asarray(xy, np.float64).reshape(-1, 2):
        q = pose_type()
        q.position.x, q.position.y = float(x) * spec.unit_m, float(y) * spec.unit_m
        q.orientation.w = 1.0
        poses.append(q)
    msg.poses = poses


# One rclpy context, node and executor thread per process -----------------------------------------------------

def qos(kind: str = "reliable"):
    """RELIABLE (or BEST_EFFORT), VOLATILE, KEEP_LAST DEPTH: a lockstep run must not lose an observation, and a
    late subscriber has no use for old poses."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    rel = ReliabilityPolicy.RELIABLE if kind == "reliable" else ReliabilityPolicy.BEST_EFFORT
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEPTH, reliability=rel,
                      durability=DurabilityPolicy.VOLATILE)


class RosNode:
    """rclpy in this process: its own context (no signal handlers: the process keeps its own), one node, a
    SingleThreadedExecutor spinning on a daemon thread. `close` ends all of it."""

    def __init__(self, name: str, on_death: Callable[[str, BaseException], None] | None = None):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context, start_parameter_services=False,
                                      enable_rosout=False, use_global_arguments=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.on_death = on_death
        self.thread = threading.Thread(target=self._spin, daemon=True, name="ros")
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except BaseException as e:  # a callback that raised: the caller decides (a container exits)
            from rclpy.executors import ExternalShutdownException

            if isinstance(e, ExternalShutdownException) or not self.context.ok():
                return
            if self.on_death is not None:
                self.on_death("ros", e)
            else:
                log.exception("ROS 2 executor died")

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        if self.context.ok():
            self.rclpy.shutdown(context=self.context)
        self.thread.join(2.0)


# The agent's side -------------------------------------------------------------------------------------------

class Robot:
    """One hosted agent's robot: what has come in and not been joined yet, and its input timeout."""

    def __init__(self, agent):
        self.agent = agent
        self.run = object()  # the agent's run this state belongs to (a new run starts stamps again)
        self.reset()
        self.last_arrival: float | None = None  # when the last good pose came (monotonic)
        self.holding = False  # in an outage: a hold went out, and no pose has come since

    def reset(self) -> None:
        self.run = self.agent.run_id
        self.last_ns = -1  # the last pose joined
        self.pose: tuple[int, np.ndarray, float] | None = None  # (stamp, xy, give up waiting at) to join
        self.dets: dict[int, np.ndarray] = {}  # stamp -> intruders
        self.stamps: dict[int, int] = {}  # tick -> stamp of the pose it was built from (for the cmd)
        self.last_pose_xy: np.ndarray | None = None

    def fresh(self) -> None:
        if self.agent.run_id != self.run:
            self.reset()


class AgentRos:
    """The ROS side of a container: `lock` is the container's, `wake()` is called under it when there is work.
    `cmds` collects (agent id, TwistStamped) to publish, taken by the container's main loop."""

    def __init__(self, agents: list, spec: RosSpec, lock: threading.Lock, wake: Callable[[], None],
                 on_death: Callable[[str, BaseException], None] | None = None):
        from geometry_msgs.msg import PoseArray, PoseStamped, TwistStamped

        self.spec, self.lock, self.wake = spec.validate(), lock, wake
        self.Twist = TwistStamped
        self.robots = {a.id: Robot(a) for a in agents}
        self.timeout_s = spec.input_timeout_ms / 1000.0
        ids = "_".join(str(a.id) for a in agents[:4]) + ("_more" if len(agents) > 4 else "")  # a node name: no "-"
        self.ros = RosNode(f"agentnet_agent_{ids}", on_death)
        node, sub_qos = self.ros.node, qos(spec.qos)
        self.pubs, self.subs = {}, []
        for a in agents:
            pose, dets, cmd = spec.topics(a.id)
            self.pubs[a.id] = node.create_publisher(TwistStamped, cmd, qos())
            self.subs.append(node.create_subscription(PoseArray, dets, lambda m, i=a.id: self._on_dets(i, m), sub_qos))
            self.subs.append(node.create_subscription(PoseStamped, pose, lambda m, i=a.id: self._on_pose(i, m),
                                                      sub_qos))
        self.cmds: list[tuple[int, object]] = []
        log.info("ROS 2 I/O for agents %s: %s (frame %s, %g m per unit, QoS %s)",
                 sorted(self.robots), ", ".join(spec.topics(min(self.robots))), spec.frame, spec.unit_m, spec.qos)

    def matched(self) -> bool:
        """Every robot's pose and detections have a publisher and its cmd a subscriber."""
        return (all(s.get_publisher_count() for s in self.subs)
                and all(p.get_subscription_count() for p in self.pubs.values()))

    # Callbacks (executor thread) -------------------------------------------------------------------------------

    def _on_pose(self, i: int, msg) -> None:
        ns = stamp_ns(msg.header)
        now = time.monotonic()
        with self.lock:
            r = self.robots[i]
            r.fresh()
            try:
                xy = pose_xy(msg, self.spec)
                if ns <= r.last_ns or (r.pose is not None and ns <= r.pose[0]):
                    raise BadInput("past_stamp")
            except BadInput as e:
                r.agent.drop(e.reason, f"pose stamped {ns}")
                return
            if r.pose is not None:
                r.agent.drop("overtaken", f"pose stamped {r.pose[0]} (no detections for it yet)")
            r.pose = (ns, xy, now + r.agent.proto.comm_deadline_s)
            r.last_arrival = now
            if r.holding:
                r.holding = False
                log.info("agent %d: poses again (stamp %d)", i, ns)
            self._join(r, now)
            self.wake()

    def _on_dets(self, i: int, msg) -> None:
        ns = stamp_ns(msg.header)
        with self.lock:
            r = self.robots[i]
            r.fresh()
            try:
                xy = detections_xy(msg, self.spec)
                if ns <= r.last_ns:
                    raise BadInput("past_stamp")
            except BadInput as e:
                r.agent.drop(e.reason, f"detections stamped {ns}")
                return
            r.dets[ns] = xy
            if len(r.dets) > DETECTIONS_KEPT:
                del r.dets[min(r.dets)]
            if r.pose is not None:
                self._join(r, time.monotonic())
                self.wake()

    # The join (under the lock) ----------------------------------------------------------------------------

    def _join(self, r: Robot, now: float) -> None:
        """The pose at T with the detections stamped T; once detections stamped after T came, or at the comm
        deadline, with the newest stamped before T instead (none: it sees nothing), counted."""
        ns, xy, give_up = r.pose
        intr = r.dets.get(ns)
        if intr is None:
            later = any(t > ns for t in r.dets)
            if not later and now < give_up:
                return  # wait for them
            older = [t for t in r.dets if t < ns]
            if older:
                intr = r.dets[max(older)]
                r.agent.drop("detections_older", f"pose stamped {ns}: detections of {max(older)}")
            else:
                intr = np.zeros((0, 2), np.float32)
                r.agent.drop("no_detections", f"pose stamped {ns}")
        r.pose, r.last_ns = None, ns
        keep = max((t for t in r.dets if t <= ns), default=None)
        r.dets = {t: v for t, v in r.dets.items() if keep is not None and t >= keep}
        a = r.agent
        tick = tick_of(ns)
        out = a.out_ids()
        roster = ALL & ~wire.mask(out)
        o = wire.Obs(tick, a.game_of(tick), a.id not in out, roster, 0, xy.tobytes(), intr.tobytes())
        if a.observe_ros(o):
            r.stamps[tick] = ns
            r.last_pose_xy = xy
            for t in [t for t in r.stamps if t < tick - 64]:
                del r.stamps[t]

    def next_timer(self) -> float:
        t = math.inf
        for r in self.robots.values():
            if r.pose is not None:
                t = min(t, r.pose[2])
            if self._timing(r):
                t = min(t, r.last_arrival + self.timeout_s)
        return t

    def _timing(self, r: Robot) -> bool:
        a = r.agent
        return (r.last_arrival is not None and not r.holding and a.in_game and a.id not in a.out_ids()
                and r.pose is None and a.obs is None and a.next_obs is None)

    def timers(self, now: float) -> None:
        """Joins whose wait is over; robots that stopped publishing get a hold."""
        for r in self.robots.values():
            if r.pose is not None and now >= r.pose[2]:
                self._join(r, now)
            if self._timing(r) and now >= r.last_arrival + self.timeout_s:
                r.holding = True
                a = r.agent
                a.drop("input_timeout", f"no pose for {self.spec.input_timeout_ms:g} ms")
                log.warning("agent %d: no pose for %g ms after stamp %d: holding (a zero command) until poses "
                            "come again", a.id, self.spec.input_timeout_ms, r.last_ns)
                # Stamped with the robot's time now, as well as the agent knows it: the last pose's stamp plus
                # the time since it came.
                ns = r.last_ns + round((now - r.last_arrival) * 1e9)
                self.cmds.append((a.id, self._cmd(ns, 0, np.array([1.0, 0.0]))))

    def _cmd(self, ns: int, action: int, own):
        m = self.Twist()
        fill_cmd(m, self.spec, ns, action, own)
        return m

    def acted(self, i: int, tick: int, action: int, own) -> None:
        """Agent i's action for `tick` (under the lock): its cmd, stamped with the pose it answers."""
        r = self.robots[i]
        ns = r.stamps.pop(tick, None)
        if ns is None:  # never: the tick came from a pose
            r.agent.drop("no_stamp", f"action of tick {tick}")
            return
        self.cmds.append((i, self._cmd(ns, action, own)))

    def publish(self, cmds: list) -> None:
        """Outside the lock (the container's main thread)."""
        for i, m in cmds:
            self.pubs[i].publish(m)

    def close(self) -> None:
        self.ros.close()


# The stand-in for the robots (`agentnet sim --io ros2`) -----------------------------------------------------

class StandIn:
    """The robots of a simulator run on ROS 2: publishes detections and pose, reads cmd back.
    `on_cmd(i, tick, action)` is called on the executor thread for each good cmd; `on_bad(i, reason)` for a bad
    one."""

    def __init__(self, spec: RosSpec, n: int, on_cmd: Callable[[int, int, int], None],
                 on_bad: Callable[[int, str], None]):
        from geometry_msgs.msg import Pose, PoseArray, PoseStamped, TwistStamped

        self.spec, self.on_cmd, self.on_bad = spec.validate(), on_cmd, on_bad
        self.PoseStamped, self.PoseArray, self.Pose = PoseStamped, PoseArray, Pose
        self.ros = RosNode("agentnet_sim")
        node, q = self.ros.node, qos()
        self.pose_pubs, self.det_pubs, self.cmd_subs = [], [], []
        for i in range(n):
            pose, dets, cmd = spec.topics(i)
            self.pose_pubs.append(node.create_publisher(PoseStamped, pose, q))
            self.det_pubs.append(node.create_publisher(PoseArray, dets, q))
            self.cmd_subs.append(node.create_subscription(TwistStamped, cmd, lambda m, i=i: self._on_cmd(i, m), q))
        log.info("standing in for robots 0..%d on ROS 2: %s, ... (frame %s, %g m per unit)", n - 1,
                 ", ".join(spec.topics(0)), spec.frame, spec.unit_m)

    def _on_cmd(self, i: int, msg) -> None:
        try:
            action = action_of(msg, self.spec)
        except BadInput as e:
            self.on_bad(i, e.reason)
            return
        self.on_cmd(i, tick_of(stamp_ns(msg.header)), action)

    def matched(self, ids) -> bool:
        """Robot i's topics are matched both ways: its agent's subscriptions and cmd publisher are discovered."""
        return all(self.pose_pubs[i].get_subscription_count() and self.det_pubs[i].get_subscription_count()
                   and self.cmd_subs[i].get_publisher_count() for i in ids)

    def publish(self, i: int, tick: int, own, intr) -> None:
        """Robot i at `tick`: its detections first, then its pose (the agent joins them by stamp)."""
        ns = tick * DT_NS
        d = self.PoseArray()
        fill_detections(d, self.spec, ns, intr, self.Pose)
        self.det_pubs[i].publish(d)
        p = self.PoseStamped()
        fill_pose(p, self.spec, ns, own)
        self.pose_pubs[i].publish(p)

    def close(self) -> None:
        self.ros.close()
