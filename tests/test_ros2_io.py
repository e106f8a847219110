"""Robot I/O through ROS 2 (`--io ros2`, agentnet/ros_io.py, docs/ros2.md), with real processes and real rclpy
nodes: a lockstep launch whose simulator stands in for the robots plays trainer eval's games on lossy links; a
robot written here (not the project's code) drives an agent with no simulator at all, and every command it gets
is mu's; bad input is dropped and counted, a robot that stops publishing gets a hold. Each test has a ROS domain
of its own (ros_env) and leaves nothing running (no_leaks)."""

from __future__ import annotations

import ast
import json
import math
import os
import re
import signal
import subprocess
import sys

import numpy as np
import pytest
import torch

from agentnet.link import LinkSpec
from agentnet.model import load_model
from agentnet.ros_messages import DT_NS
from sim.rollout import rollout
from trainer.evaluate import evaluate, team_policy

pytest.importorskip("rclpy")
CLI = [sys.executable, "-m", "agentnet.cli"]
pytestmark = pytest.mark.usefixtures("no_leaks")

# The robot: a plain rclpy script that plays a plan and writes down every command it gets. It knows nothing of
# agentnet: the topics, types, QoS and conventions of docs/ros2.md are all it uses.
ROBOT = r'''
import json, math, sys, time
import rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, TwistStamped

plan = json.load(open(sys.argv[1]))
pre, unit, dt = plan["prefix"], plan["unit_m"], plan["dt"]
rclpy.init()
node = rclpy.create_node("test_robot")
qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.VOLATILE)
sensor = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.BEST_EFFORT,
                    durability=DurabilityPolicy.VOLATILE)  # what many drivers publish with (sensor data)
out_qos = sensor if plan.get("qos") == "best-effort" else qos
pose_pub = node.create_publisher(PoseStamped, pre + "/pose", out_qos)
det_pub = node.create_publisher(PoseArray, pre + "/detections", out_qos)
got = []
sub = node.create_subscription(TwistStamped, pre + "/cmd", lambda m: got.append(m), qos)
end = time.monotonic() + 60
while not (pose_pub.get_subscription_count() and det_pub.get_subscription_count() and sub.get_publisher_count()):
    rclpy.spin_once(node, timeout_sec=0.05)
    if time.monotonic() > end:
        sys.exit("no agent on the topics")
end = time.monotonic() + plan.get("settle", 0.0)  # best effort: the reader may not have matched the writer yet
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.01)

def stamp(h, ns, frame):
    h.stamp.sec, h.stamp.nanosec = divmod(ns, 10**9)
    h.frame_id = frame

def cmd(m):
    t = m.twist
    return {"stamp": m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, "frame": m.header.frame_id,
            "az": t.angular.z, "lx": t.linear.x, "ly": t.linear.y}

phi, log = plan["phi0"], []
for ev in plan["events"]:
    ns, frame = ev.get("stamp", 0), ev.get("frame", "world")
    if ev["do"] == "dets":
        m = PoseArray()
        stamp(m.header, ns, frame)
        for x, y in ev["xy"]:
            q = Pose()
            q.position.x, q.position.y = x * unit, y * unit
            m.poses.append(q)
        det_pub.publish(m)
        log.append({"sent": "dets", "stamp": ns, "xy_m": [[p.position.x, p.position.y] for p in m.poses]})
    elif ev["do"] == "pose":
        xy = ev.get("xy") or [math.cos(phi), math.sin(phi)]
        m = PoseStamped()
        stamp(m.header, ns, frame)
        m.pose.position.x, m.pose.position.y = xy[0] * unit, xy[1] * unit
        pose_pub.publish(m)
        log.append({"sent": "pose", "stamp": ns, "xy_m": [m.pose.position.x, m.pose.position.y]})
        if ev.get("answer"):  # wait for the command that answers it, then move by it
            end = time.monotonic() + 10
            while not any(cmd(c)["stamp"] == ns for c in got) and time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.01)
            c = [cmd(c) for c in got if cmd(c)["stamp"] == ns]
            if c:
                phi += ((c[0]["az"] > 0) - (c[0]["az"] < 0)) * dt
    elif ev["do"] == "pause":
        end = time.monotonic() + ev["s"]
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.01)
end = time.monotonic() + plan.get("linger", 0.3)  # commands still on their way
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.01)
json.dump({"sent": log, "cmds": [cmd(c) for c in got]}, open(sys.argv[2], "w"))
node.destroy_node()
rclpy.shutdown()
'''


def start_agent(model, team, ros_env, log_path, *args):
    out = open(log_path, "w")
    try:
        return subprocess.Popen(CLI + ["run", "--id", "0", "--model", str(model), "--team", team, "--io", "ros2",
                                       "--no-multicast", "--parent-pid", str(os.getpid()), *args],
                                env=ros_env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    finally:
        out.close()


def drive(tmp_path, ros_env, plan: dict) -> dict:
    """Run the robot on `plan`; what it sent and every command it got."""
    (tmp_path / "robot.py").write_text(ROBOT)
    (tmp_path / "plan.json").write_text(json.dumps(plan))
    r = subprocess.run([sys.executable, str(tmp_path / "robot.py"), str(tmp_path / "plan.json"),
                        str(tmp_path / "got.json")], env=ros_env, capture_output=True, text=True, timeout=90)
    assert r.returncode == 0, r.stderr
    return json.loads((tmp_path / "got.json").read_text())


def stop(p: subprocess.Popen, log_path) -> str:
    p.send_signal(signal.SIGTERM)
    assert p.wait(30) == 0
    return log_path.read_text()


def summary_drops(log_text: str) -> dict:
    """The drops in an agent's exit summary ("... drops {'a': 1}" or "... drops none")."""
    m = re.search(r"agent 0 exits: .* drops (\{.*\}|none)$", log_text, re.M)
    assert m, log_text
    return {} if m.group(1) == "none" else ast.literal_eval(m.group(1))


def mu_action(model, own, intr) -> int:
    """What the exported psi and mu give one agent alone (its own message the only one), computed here."""
    own_t = torch.tensor(np.asarray(own, np.float32)[None])
    intr_t = torch.tensor(np.asarray(intr, np.float32).reshape(1, -1, 2))
    seen = torch.ones(intr_t.shape[:2], dtype=torch.bool)
    with torch.no_grad():
        msg = model.psi(own_t, intr_t, seen)
        return int(model.mu(own_t, intr_t, seen, msg.unsqueeze(1), torch.ones(1, 1, dtype=torch.bool))[0])


def scripted_intruders(k: int) -> list[list[float]]:
    """Three intruders coming in on straight lines, in game units (close enough for the tiny model to move)."""
    r = 1.3 - 0.005 * k
    return [[r * math.cos(a), r * math.sin(a)] for a in (1.0, 1.5, -2.0)]


# 1. Lockstep through the stand-in: trainer eval's games ----------------------------------------------------------

def test_lockstep_on_ros2_plays_trainer_evals_games_with_drop(tiny_model, team, tmp_path, ros_env):
    """`agentnet launch --io ros2`: the simulator stands in for the robots (sim --io ros2) and every agent takes its
    robot's topics; 30 % drop on the agents' links; a container of two and an agent alone. The same games as
    trainer eval --drop 0.3, step for step, consumed defenders included (the out acknowledgement). Recorded
    (--record): the actions come from cmd, and each agent's record still reaches the bag on act/<id>, one per
    action and one per game's report."""
    n, games, seed = 3, 2, 1  # the tiny model captures once in these games: a consumed defender's ctl out
    sc = tmp_path / "s.toml"
    sc.write_text(f'model = "{tiny_model}"\nteam = "{team}"\nn = {n}\ngames = {games}\nseed = {seed}\n'
                  "processes = [[0, 1], [2]]\n")
    out, traj, bag = tmp_path / "rep.json", tmp_path / "traj.npz", tmp_path / "bag"
    r = subprocess.run(CLI + ["launch", str(sc), "--io", "ros2", "--unit-m", "2.5", "--drop", "0.3", "--json",
                              str(out), "--traj", str(traj), "--logs", str(tmp_path / "logs"), "--record", str(bag)],
                       env=ros_env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rep = json.loads(out.read_text())
    m = load_model(tiny_model)
    ref = rollout(n, seed, indices=range(games), policy=team_policy(m.psi, m.mu), fov=m.fov, record=True,
                  link=LinkSpec(drop=0.3))
    (ev,) = evaluate(team_policy(m.psi, m.mu), m.fov, [n], games, seed, link=LinkSpec(drop=0.3))
    per = rep["results"][0]["per_game"]
    assert [(g["index"], g["expert"], g["policy"]) for g in per] == [(g["index"], g["expert"], g["policy"])
                                                                     for g in ev["per_game"]]
    assert sum(g["policy"] for g in per) >= 1  # a defender was consumed: agents learnt it from ctl out
    got = np.load(traj)
    for k in ("phi", "d_alive", "p", "i_alive"):
        np.testing.assert_array_equal(got[k], ref.traj[k])  # step for step
    assert rep["missing_acts"] == {} and rep["malformed"] == 0
    assert set(rep["drops"]) == {"link_drop"}  # nothing else dropped: no overtaken pose, no late join
    assert abs(rep["link"]["measured_drop_rate"] - 0.3) < 4 * (0.21 / rep["link"]["offered"]) ** 0.5
    assert rep["agent_exit_codes"] == {str(i): 0 for i in range(n)}
    assert all(rep["agents"][str(i)]["acted"] > 0 for i in range(n))
    from agentnet.replay import read_bag

    b = read_bag(bag)
    assert [g["captures"] for g in b["games"]] == [g["policy"] for g in per]
    for i in range(n):
        assert len(b["agents"][i]["records"]) == rep["agents"][str(i)]["acted"] + games  # actions' and reports
    assert rep["bag"]["error"] is None


# 2. An outside robot drives an agent ------------------------------------------------------------------------------

def test_an_outside_robot_drives_an_agent(tiny_model, team, tmp_path, ros_env):
    """No simulator: a robot publishes a scripted game's detections and its pose on a wall-clock time base, moves
    by each command, and every command is what psi and mu give that observation; the command's stamp is the
    pose's, its velocity the same motion along the perimeter."""
    unit, base, steps = 1.7, 1_766_400_000 * 10**9, 40  # metres per unit; a wall-clock stamp (2025-12-22)
    events = []
    for k in range(steps):
        ns = base + k * DT_NS
        events += [{"do": "dets", "stamp": ns, "xy": scripted_intruders(k)}, {"do": "pose", "stamp": ns,
                                                                            "answer": True}]
    log_path = tmp_path / "agent.log"
    p = start_agent(tiny_model, team, ros_env, log_path, "--unit-m", str(unit))
    try:
        got = drive(tmp_path, ros_env, {"prefix": "/robot_0", "unit_m": unit, "dt": 0.01, "phi0": 1.5,
                                        "events": events})
    finally:
        text = stop(p, log_path)
    m = load_model(tiny_model)
    sent = {e["stamp"]: e for e in got["sent"] if e["sent"] == "pose"}
    dets = {e["stamp"]: e for e in got["sent"] if e["sent"] == "dets"}
    cmds = got["cmds"]
    assert [c["stamp"] for c in cmds] == sorted(sent)  # one command per pose, stamped with it, in order
    actions = []
    for c in cmds:
        own = (np.asarray(sent[c["stamp"]]["xy_m"]) / unit).astype(np.float32)
        intr = (np.asarray(dets[c["stamp"]]["xy_m"]) / unit).astype(np.float32)
        a = mu_action(m, own, intr)
        actions.append(a)
        assert c["az"] == a and c["frame"] == "world"
        phi = math.atan2(own[1], own[0])
        assert (c["lx"], c["ly"]) == pytest.approx((a * unit * -math.sin(phi), a * unit * math.cos(phi)))
    assert set(actions) == {-1, 0}  # the robot moved, then held: the check is not of holds alone
    # Nothing was dropped (the exit summary), but for the hold once the robot had finished, if it came before the
    # agent was stopped.
    assert set(summary_drops(text)) <= {"input_timeout"}


def test_a_sensor_data_robot_with_ros_qos_best_effort(tiny_model, team, tmp_path, ros_env):
    """A robot that publishes best-effort (sensor-data QoS) cannot match a reliable subscriber; with
    --ros-qos best-effort the agent hears it, and answers every pose. A custom prefix and frame, too."""
    events = []
    for k in range(1, 11):
        events += [{"do": "dets", "stamp": k * DT_NS, "xy": scripted_intruders(k), "frame": "odom"},
                   {"do": "pose", "stamp": k * DT_NS, "frame": "odom", "answer": True}]
    log_path = tmp_path / "agent.log"
    p = start_agent(tiny_model, team, ros_env, log_path, "--ros-qos", "best-effort", "--ros-prefix", "/team_a/d{id}",
                    "--frame", "odom")
    try:
        got = drive(tmp_path, ros_env, {"prefix": "/team_a/d0", "unit_m": 1.0, "dt": 0.01, "phi0": 1.5,
                                        "events": events, "qos": "best-effort", "settle": 1.0})
    finally:
        text = stop(p, log_path)
    assert [round(c["stamp"] / DT_NS) for c in got["cmds"]][:10] == list(range(1, 11))
    assert all(c["frame"] == "odom" for c in got["cmds"])
    assert set(summary_drops(text)) <= {"input_timeout"}


# 3. Bad input, and a robot that stops publishing ------------------------------------------------------------------

def test_bad_input_is_dropped_and_counted_and_a_silent_robot_gets_a_hold(tiny_model, team, tmp_path, ros_env):
    def good(k):
        return [{"do": "dets", "stamp": k * DT_NS, "xy": scripted_intruders(k)},
                {"do": "pose", "stamp": k * DT_NS, "answer": True}]

    nan = float("nan")
    events = [*good(1),
              {"do": "dets", "stamp": 2 * DT_NS, "xy": scripted_intruders(2)},
              {"do": "pose", "stamp": 2 * DT_NS, "xy": [nan, 0.0]},  # a NaN pose
              *good(3),
              {"do": "dets", "stamp": 4 * DT_NS, "xy": scripted_intruders(4)},
              {"do": "pose", "stamp": 4 * DT_NS, "frame": "map"},  # the wrong frame
              *good(5),
              {"do": "dets", "stamp": 6 * DT_NS, "xy": scripted_intruders(6), "frame": "map"},  # wrong frame
              *good(6),
              {"do": "dets", "stamp": 7 * DT_NS, "xy": [[3.0, 0.0]] * 257},  # too many detections
              *good(7),
              {"do": "dets", "stamp": 8 * DT_NS, "xy": [[nan, 1.0]]},  # a NaN detection
              *good(8),
              {"do": "pose", "stamp": 5 * DT_NS},  # a pose from the past
              {"do": "dets", "stamp": 3 * DT_NS, "xy": []},  # detections from the past
              *good(9),
              {"do": "pause", "s": 1.2},  # the robot stops publishing: a hold comes
              *good(10), *good(11)]  # ... and poses again: commands again; then it stops for good
    log_path = tmp_path / "agent.log"
    p = start_agent(tiny_model, team, ros_env, log_path, "--input-timeout-ms", "300")
    try:
        got = drive(tmp_path, ros_env, {"prefix": "/robot_0", "unit_m": 1.0, "dt": 0.01, "phi0": 1.0,
                                        "events": events, "linger": 1.0})
        assert p.poll() is None  # it kept running through all of it
    finally:
        text = stop(p, log_path)
    cmds = got["cmds"]
    good_ticks = [1, 3, 5, 6, 7, 8, 9, 10, 11]
    hold = [c for c in cmds if c["stamp"] % DT_NS or c["stamp"] // DT_NS not in good_ticks]
    assert len(hold) == 2, cmds  # one hold per outage: the pause, and the end
    for h, after in zip(hold, (9, 11), strict=True):
        assert (h["az"], h["lx"], h["ly"]) == (0.0, 0.0, 0.0)
        # stamped with the robot's time when it was held: the last pose's stamp and the time since
        assert after * DT_NS + 0.3e9 <= h["stamp"] <= after * DT_NS + 1.2e9
    answered = [round(c["stamp"] / DT_NS) for c in cmds if c not in hold]
    assert answered == good_ticks  # every good pose, and no bad one, got its command
    assert [cmds.index(h) for h in hold] == [7, 10]  # the first between the poses before and after the pause
    assert summary_drops(text) == {"not_finite": 2, "wrong_frame": 2, "too_many_detections": 1, "past_stamp": 2,
                     "input_timeout": 2}
    assert text.count("holding (a zero command)") == 2 and "poses again" in text  # logged once per outage


# The messages' bytes --------------------------------------------------------------------------------------------

def test_cdr_is_what_rclpy_writes_and_reads():
    """ros_io packs and reads the three types' CDR itself: rclpy reads what it packs, and it reads what rclpy
    packs (the padding bytes rclpy leaves are not zeroed, so the bytes are compared through both readers)."""
    from geometry_msgs.msg import Pose, PoseArray, PoseStamped, TwistStamped
    from rclpy.serialization import deserialize_message, serialize_message

    from agentnet.ros_io import RosSpec, pose_cdr, poses_cdr, read_pose, read_poses, read_twist, twist_cdr

    rng = np.random.default_rng(0)
    for frame in ("world", "w", "map_frame1"):
        spec = RosSpec(frame=frame)
        for k in (0, 1, 5):
            xy = rng.normal(size=(k, 2))
            mine = deserialize_message(poses_cdr(1_766_400_000_123_456_789, frame, xy), PoseArray)
            assert (mine.header.stamp.sec, mine.header.stamp.nanosec, mine.header.frame_id) == (1_766_400_000,
                                                                                                 123_456_789, frame)
            assert [(q.position.x, q.position.y) for q in mine.poses] == [tuple(v) for v in xy]
            m = PoseArray()
            m.header.frame_id, m.header.stamp.sec, m.header.stamp.nanosec = frame, 3, 7
            for x, y in xy:
                q = Pose()
                q.position.x, q.position.y = x, y
                m.poses.append(q)
            ns, got = read_poses(serialize_message(m), spec)
            assert ns == 3 * 10**9 + 7 and np.array_equal(got, xy.astype(np.float32))
        p = deserialize_message(pose_cdr(5, frame, 1.5, -2.0), PoseStamped)
        assert (p.pose.position.x, p.pose.position.y, p.pose.orientation.w, p.header.frame_id) == (1.5, -2.0, 1.0,
                                                                                                     frame)
        m = PoseStamped()
        m.header.frame_id, m.header.stamp.nanosec, m.pose.position.x, m.pose.position.y = frame, 5, 1.5, -2.0
        assert read_pose(serialize_message(m), spec)[0] == 5
        assert read_pose(serialize_message(m), spec)[1].tolist() == [1.5, -2.0]
        t = deserialize_message(twist_cdr(9, frame, 0.25, -0.5, -1.0), TwistStamped)
        assert (t.twist.linear.x, t.twist.linear.y, t.twist.angular.z) == (0.25, -0.5, -1.0)
        m = TwistStamped()
        m.header.frame_id, m.header.stamp.nanosec, m.twist.angular.z = frame, 9, 0.3
        assert read_twist(serialize_message(m), spec) == (9, 1)


def test_garbage_bytes_are_malformed_never_a_crash():
    from agentnet.ros_io import BadInput, RosSpec, pose_cdr, poses_cdr, read_pose, read_poses, read_twist, twist_cdr

    spec, rng = RosSpec(), np.random.default_rng(1)
    good = [(read_pose, pose_cdr(1, "world", 1.0, 0.0)), (read_poses, poses_cdr(1, "world", np.ones((3, 2)))),
            (read_twist, twist_cdr(1, "world", 0.0, 1.0, 1.0))]
    for read, b in good:
        read(b, spec)
        for cut in range(len(b)):  # every truncation
            with pytest.raises(BadInput, match="malformed"):
                read(b[:cut], spec)
        for _ in range(300):  # random bytes in place of some
            bad = bytearray(b)
            for j in rng.integers(0, len(b), 3):
                bad[j] = rng.integers(0, 256)
            try:
                read(bytes(bad), spec)
            except BadInput as e:
                assert e.reason in ("malformed", "wrong_frame", "not_finite", "too_many_detections")


# Command-line values ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("args,why", [
    (["sim", "--n", "2", "--io", "ros2", "--radio", "disc:0.7"], "--radio with --io ros2"),
    (["sim", "--n", "2", "--io", "dds"], "--io must be zenoh or ros2"),
    (["sim", "--n", "2", "--io", "ros2", "--ros-prefix", "/robot"], "put {id} in it"),
    (["sim", "--n", "2", "--io", "ros2", "--ros-prefix", "/robot {id}"], "not a ROS 2 topic name"),
    (["sim", "--n", "2", "--io", "ros2", "--ros-prefix", "/r_{name}"], "not a format string"),
    (["sim", "--n", "2", "--io", "ros2", "--unit-m", "0"], "--unit-m must be a positive"),
    (["sim", "--n", "2", "--io", "ros2", "--frame", "my frame"], "--frame"),
    (["run", "--id", "0", "--model", "x", "--io", "ros2", "--input-timeout-ms", "-1"], "--input-timeout-ms"),
    (["run", "--id", "0", "--model", "x", "--io", "ros2", "--ros-qos", "sometimes"], "--ros-qos must be"),
])
def test_bad_ros_options_are_clear_errors(args, why, ros_env):
    r = subprocess.run(CLI + args, env=ros_env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and why in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
