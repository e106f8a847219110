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
Each process runs one rclpy context of its own, one node and a daemon thread that waits on its subscriptions
(RosNode); callbacks only decode, take the caller's lock briefly and wake its main loop.
"""

from __future__ import annotations

import contextlib
import logging
import math
import struct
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


# Conversions: the three types' CDR bytes, packed and read here (no rclpy) ----------------------------------------
# rclpy publishes bytes as they are and hands a raw subscription the bytes: building and reading message objects
# took about 100 us per pose and detections pair on each side, the larger part of what ROS I/O costs per step.
# Layouts (XCDR1, as Fast DDS writes them): a 4-byte encapsulation header (00 01: little-endian, 00 00: big), then
# std_msgs/Header (int32 sec, uint32 nanosec, string frame_id: uint32 length with the NUL, bytes, NUL), then the
# body, each field aligned to its size counted from after the encapsulation header. Pose: 7 float64 (position
# x, y, z, orientation x, y, z, w); PoseArray: uint32 count, then the poses; Twist: 6 float64 (linear, angular).

class BadInput(ValueError):
    """A ROS message that is dropped; `reason` is the drop counter it lands in."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def tick_of(ns: int) -> int:
    """The tick a stamp stands for: round(ns / DT_NS), in integers (a wall-clock stamp has more digits than a
    float holds)."""
    return (ns + DT_NS // 2) // DT_NS


def _pad(buf: bytearray, n: int) -> None:
    buf += bytes(-(len(buf) - 4) % n)


def _header(ns: int, frame: str) -> bytearray:
    sec, nsec = divmod(int(ns), 10**9)
    f = frame.encode() + b"\0"
    return bytearray(b"\x00\x01\x00\x00" + struct.pack("<iII", sec, nsec, len(f)) + f)


def pose_cdr(ns: int, frame: str, x: float, y: float) -> bytes:
    """A PoseStamped at (x, y) metres."""
    b = _header(ns, frame)
    _pad(b, 8)
    return bytes(b + struct.pack("<7d", x, y, 0.0, 0.0, 0.0, 0.0, 1.0))


def poses_cdr(ns: int, frame: str, xy: np.ndarray) -> bytes:
    """A PoseArray of the points xy (m, 2) metres."""
    b = _header(ns, frame)
    _pad(b, 4)
    b += struct.pack("<I", len(xy))
    if len(xy):
        _pad(b, 8)
        rows = np.zeros((len(xy), 7), "<f8")
        rows[:, :2] = xy
        rows[:, 6] = 1.0
        b += rows.tobytes()
    return bytes(b)


def twist_cdr(ns: int, frame: str, vx: float, vy: float, wz: float) -> bytes:
    """A TwistStamped: linear (vx, vy, 0) m/s, angular (0, 0, wz) rad/s."""
    b = _header(ns, frame)
    _pad(b, 8)
    return bytes(b + struct.pack("<6d", vx, vy, 0.0, 0.0, 0.0, wz))


def _read_header(b: bytes) -> tuple[str, int, str, int]:
    """(byte order, stamp ns, frame_id, offset of the body) of a stamped message's CDR."""
    if len(b) < 16 or b[0] != 0 or b[1] not in (0, 1):
        raise BadInput("malformed")
    e = "<" if b[1] == 1 else ">"
    sec, nsec, n = struct.unpack_from(e + "iII", b, 4)
    if not 1 <= n <= len(b) - 16 or b[15 + n] != 0 or nsec >= 10**9 or sec < 0:
        raise BadInput("malformed")
    try:
        frame = b[16:15 + n].decode()
    except UnicodeDecodeError:
        raise BadInput("malformed") from None
    return e, sec * 10**9 + nsec, frame, 16 + n


def _at(off: int, n: int) -> int:
    return off + (-(off - 4) % n)


def _doubles(b: bytes, e: str, off: int, k: int) -> np.ndarray:
    off = _at(off, 8)
    if off + 8 * k > len(b):
        raise BadInput("malformed")
    return np.frombuffer(b, e + "f8", k, off)


def _game_units(xy_m: np.ndarray, spec: RosSpec) -> np.ndarray:
    """Metres -> game units, float32 as psi and mu take it; not finite there (NaN, inf, or past float32's range):
    BadInput."""
    with np.errstate(over="ignore", invalid="ignore"):
        xy = (xy_m / spec.unit_m).astype(np.float32)
    if not np.isfinite(xy).all():
        raise BadInput("not_finite")
    return xy


def read_pose(b: bytes, spec: RosSpec) -> tuple[int, np.ndarray]:
    """A PoseStamped's CDR -> (stamp ns, the robot's (x, y) in game units, float32 as psi and mu take it)."""
    e, ns, frame, off = _read_header(b)
    if frame != spec.frame:
        raise BadInput("wrong_frame")
    return ns, _game_units(_doubles(b, e, off, 7)[:2], spec)  # the whole pose must be there


def read_poses(b: bytes, spec: RosSpec) -> tuple[int, np.ndarray]:
    """A PoseArray's CDR -> (stamp ns, (m, 2) intruder positions in game units, float32)."""
    e, ns, frame, off = _read_header(b)
    if frame != spec.frame:
        raise BadInput("wrong_frame")
    off = _at(off, 4)
    if off + 4 > len(b):
        raise BadInput("malformed")
    (m,) = struct.unpack_from(e + "I", b, off)
    if m > wire.MAX_INTRUDERS:
        raise BadInput("too_many_detections")
    return ns, _game_units(_doubles(b, e, off + 4, 7 * m).reshape(m, 7)[:, :2] if m else np.zeros((0, 2)), spec)


def read_twist(b: bytes, spec: RosSpec) -> tuple[int, int]:
    """A TwistStamped's CDR -> (stamp ns, the action it carries: sign(angular.z))."""
    e, ns, frame, off = _read_header(b)
    if frame != spec.frame:
        raise BadInput("wrong_frame")
    z = float(_doubles(b, e, off, 6)[5])
    if not math.isfinite(z):
        raise BadInput("not_finite")
    return ns, (z > 0) - (z < 0)


def cmd_cdr(spec: RosSpec, ns: int, action: int, own) -> bytes:
    """The cmd for `action` (-1, 0, +1) of the robot at `own` (game units), stamped `ns`: angular.z in rad/s about
    the centre, and the same motion as a velocity along the perimeter for a holonomic base."""
    phi = math.atan2(float(own[1]), float(own[0]))
    v = action * spec.unit_m
    return twist_cdr(ns, spec.frame, v * -math.sin(phi), v * math.cos(phi), float(action))


# One rclpy context, node and executor thread per process -----------------------------------------------------

def qos(kind: str = "reliable"):
    """RELIABLE (or BEST_EFFORT), VOLATILE, KEEP_LAST DEPTH: a lockstep run must not lose an observation, and a
    late subscriber has no use for old poses."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    rel = ReliabilityPolicy.RELIABLE if kind == "reliable" else ReliabilityPolicy.BEST_EFFORT
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEPTH, reliability=rel,
                      durability=DurabilityPolicy.VOLATILE)


class RosNode:
    """rclpy in this process: its own context (no signal handlers: the process keeps its own), one node, and a
    daemon thread that waits on the node's subscriptions and runs their callbacks. Create the subscriptions, then
    `start`; `close` ends all of it.

    The thread is a lean wait loop, not rclpy's SingleThreadedExecutor: the executor rebuilds its wait set and
    wraps every callback in a task, which cost about 300 us of CPU per message received on the 2-core VM, against
    75 us for this loop (2026-12-22, 3,000 raw PoseStamped at 2 kHz: the executor also fell behind and its
    KEEP_LAST queue lost 1 %). It uses rclpy's own wait set, as the executor does."""

    def __init__(self, name: str, on_death: Callable[[str, BaseException], None] | None = None):
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions

        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context, start_parameter_services=False,
                                      enable_rosout=False, use_global_arguments=False)
        self.guard = self.node.create_guard_condition(lambda: None)  # wakes the wait loop to end it
        self.on_death = on_death
        self.closing = False
        self.thread: threading.Thread | None = None

    def start(self) -> None:
        self.thread = threading.Thread(target=self._spin, daemon=True, name="ros")
        self.thread.start()

    def _spin(self) -> None:
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        subs = list(self.node.subscriptions)
        try:
            with contextlib.ExitStack() as held:  # the handles stay valid while the loop uses them
                held.enter_context(self.context.handle)
                for s in subs:
                    held.enter_context(s.handle)
                held.enter_context(self.guard.handle)
                ws = _rclpy.WaitSet(len(subs), 1, 0, 0, 0, 0, self.context.handle)
                while not self.closing:
                    ws.clear_entities()
                    for s in subs:
                        ws.add_subscription(s.handle)
                    ws.add_guard_condition(self.guard.handle)
                    ws.wait(-1)
                    ready = ws.get_ready_entities("subscription")
                    for s in subs:
                        if not self.closing and s.handle.pointer in ready:
                            while (m := s.handle.take_message(s.msg_type, s.raw)) is not None:
                                s.callback(m[0])
        except BaseException as e:  # a callback that raised: the caller decides (a container exits)
            if self.closing:
                return
            if self.on_death is not None:
                self.on_death("ros", e)
            else:
                log.exception("ROS 2 thread died")

    def close(self) -> None:
        self.closing = True
        self.guard.trigger()
        if self.thread is not None:
            self.thread.join(2.0)
        self.node.destroy_node()
        if self.context.ok():
            self.rclpy.shutdown(context=self.context)


# The agent's side -------------------------------------------------------------------------------------------

class Robot:
    """One hosted agent's robot: what has come in and not been joined yet, and its input timeout."""

    def __init__(self, agent):
        self.agent = agent
        self.run = object()  # the agent's run this state belongs to (a new run starts stamps again)
        self.reset()
        self.last_arrival: float | None = None  # when the last good pose came (monotonic)
        self.armed = -1  # the agent's game (starts_seen) of that pose: the timeout runs only in that game
        self.holding = False  # in an outage: a hold went out, and no pose has come since

    def reset(self) -> None:
        self.run = self.agent.run_id
        self.last_ns = -1  # the last pose joined
        self.pose: tuple[int, np.ndarray, float] | None = None  # (stamp, xy, give up waiting at) to join
        self.dets: dict[int, np.ndarray] = {}  # stamp -> intruders
        self.stamps: dict[int, int] = {}  # tick -> stamp of the pose it was built from (for the cmd)

    def fresh(self) -> None:
        if self.agent.run_id != self.run:
            self.reset()


class AgentRos:
    """The ROS side of a container: `lock` is the container's, `wake()` is called under it when there is work.
    `cmds` collects (agent id, TwistStamped CDR bytes) to publish, taken by the container's main loop."""

    def __init__(self, agents: list, spec: RosSpec, lock: threading.Lock, wake: Callable[[], None],
                 on_death: Callable[[str, BaseException], None] | None = None):
        from geometry_msgs.msg import PoseArray, PoseStamped, TwistStamped

        self.spec, self.lock, self.wake = spec.validate(), lock, wake
        self.robots = {a.id: Robot(a) for a in agents}
        self.timeout_s = spec.input_timeout_ms / 1000.0
        ids = "_".join(str(a.id) for a in agents[:4]) + ("_more" if len(agents) > 4 else "")  # a node name: no "-"
        self.ros = RosNode(f"agentnet_agent_{ids}", on_death)
        node, sub_qos = self.ros.node, qos(spec.qos)
        self.pubs, self.subs = {}, []
        for a in agents:
            pose, dets, cmd = spec.topics(a.id)
            self.pubs[a.id] = node.create_publisher(TwistStamped, cmd, qos())
            self.subs.append(node.create_subscription(PoseArray, dets, lambda m, i=a.id: self._on_dets(i, m), sub_qos,
                                                      raw=True))
            self.subs.append(node.create_subscription(PoseStamped, pose, lambda m, i=a.id: self._on_pose(i, m),
                                                      sub_qos, raw=True))
        self.cmds: list[tuple[int, bytes]] = []
        self.ros.start()
        log.info("ROS 2 I/O for agents %s: %s (frame %s, %g m per unit, QoS %s)",
                 sorted(self.robots), ", ".join(spec.topics(min(self.robots))), spec.frame, spec.unit_m, spec.qos)

    # Callbacks (executor thread) -------------------------------------------------------------------------------

    def _on_pose(self, i: int, data: bytes) -> None:
        now = time.monotonic()
        with self.lock:
            r = self.robots[i]
            r.fresh()
            ns = None
            try:
                ns, xy = read_pose(data, self.spec)
                if ns <= r.last_ns or (r.pose is not None and ns <= r.pose[0]):
                    raise BadInput("past_stamp")
            except BadInput as e:
                r.agent.drop(e.reason, f"pose stamped {ns}")
                return
            if r.pose is not None:
                r.agent.drop("overtaken", f"pose stamped {r.pose[0]} (no detections for it yet)")
            r.pose = (ns, xy, now + r.agent.proto.comm_deadline_s)
            r.last_arrival, r.armed = now, r.agent.starts_seen
            if r.holding:
                r.holding = False
                log.info("agent %d: poses again (stamp %d)", i, ns)
            self._join(r, now)
            self.wake()

    def _on_dets(self, i: int, data: bytes) -> None:
        with self.lock:
            r = self.robots[i]
            r.fresh()
            ns = None
            try:
                ns, xy = read_poses(data, self.spec)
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
        return (r.last_arrival is not None and r.armed == a.starts_seen and not r.holding and a.in_game
                and a.id not in a.out_ids() and r.pose is None and a.obs is None and a.next_obs is None)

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
                self.cmds.append((a.id, cmd_cdr(self.spec, ns, 0, (1.0, 0.0))))

    def acted(self, i: int, tick: int, action: int, own) -> None:
        """Agent i's action for `tick` (under the lock): its cmd, stamped with the pose it answers."""
        r = self.robots[i]
        ns = r.stamps.pop(tick, None)
        if ns is None:  # never: the tick came from a pose
            r.agent.drop("no_stamp", f"action of tick {tick}")
            return
        self.cmds.append((i, cmd_cdr(self.spec, ns, action, own)))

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
        from geometry_msgs.msg import PoseArray, PoseStamped, TwistStamped

        self.spec, self.on_cmd, self.on_bad = spec.validate(), on_cmd, on_bad
        self.ros = RosNode("agentnet_sim")
        node, q = self.ros.node, qos()
        self.pose_pubs, self.det_pubs, self.cmd_subs = [], [], []
        for i in range(n):
            pose, dets, cmd = spec.topics(i)
            self.pose_pubs.append(node.create_publisher(PoseStamped, pose, q))
            self.det_pubs.append(node.create_publisher(PoseArray, dets, q))
            self.cmd_subs.append(node.create_subscription(TwistStamped, cmd, lambda m, i=i: self._on_cmd(i, m), q,
                                                         raw=True))
        self.ros.start()
        log.info("standing in for robots 0..%d on ROS 2: %s, ... (frame %s, %g m per unit)", n - 1,
                 ", ".join(spec.topics(0)), spec.frame, spec.unit_m)

    def _on_cmd(self, i: int, data: bytes) -> None:
        try:
            ns, action = read_twist(data, self.spec)
        except BadInput as e:
            self.on_bad(i, e.reason)
            return
        self.on_cmd(i, tick_of(ns), action)

    def matched(self, ids) -> bool:
        """Robot i's topics are matched both ways: its agent's subscriptions and cmd publisher are discovered."""
        return all(self.pose_pubs[i].get_subscription_count() and self.det_pubs[i].get_subscription_count()
                   and self.cmd_subs[i].get_publisher_count() for i in ids)

    def publish(self, i: int, tick: int, own, intr) -> None:
        """Robot i at `tick`: its detections first, then its pose (the agent joins them by stamp)."""
        ns, u = tick * DT_NS, self.spec.unit_m
        self.det_pubs[i].publish(poses_cdr(ns, self.spec.frame, np.asarray(intr, np.float64).reshape(-1, 2) * u))
        self.pose_pubs[i].publish(pose_cdr(ns, self.spec.frame, float(own[0]) * u, float(own[1]) * u))

    def close(self) -> None:
        self.ros.close()
