"""Shared fixtures of the runtime tests: a tiny exported model, unique team names, and a check that
a test leaves no agent process and no listening port behind."""

from __future__ import annotations

import functools
import os
import time
import uuid
from pathlib import Path

import pytest

# One OpenMP thread per process that runs torch (this one, each xdist worker, and, inherited, every CLI child
# and spawned eval worker; the agents set it themselves): the suite's networks are tiny, and a team of threads
# per process busy-waits against the other worker's on 2 cores (test_manifest_records_the_probes on a busy
# machine: 29 s of wall time with 2 threads, 11 s with 1). Set before torch loads; a caller's setting wins.
os.environ.setdefault("OMP_NUM_THREADS", "1")
# TorchScript, and no policy.pt2 in the models the tests export: compiling a model's programs takes a minute and
# exporting them 5-30 s, for every model the suite trains. tests/test_compiled.py builds and checks them.
os.environ.setdefault("AGENTNET_BACKEND", "torchscript")
os.environ.setdefault("AGENTNET_EXPORT_PROGRAMS", "0")

# The repository: tests read models/ and docs/ through it, whatever folder pytest runs from.
REPO = Path(__file__).resolve().parents[1]


def listening_session(**kw):
    """A zenoh session of this process listening on tcp/127.0.0.1:0, and the endpoint it really got, read from
    the session's own admin space: no port is probed and freed first, so no other socket can take it in between.
    `kw`: more ZenohOptions (connect, mode, ...)."""
    import json

    import zenoh

    from agentnet.zconf import ZenohOptions, make_config

    conf = make_config(ZenohOptions(listen=["tcp/127.0.0.1:0"], multicast=False, **kw))
    conf.insert_json5("adminspace/enabled", "true")  # read-only (zenoh's default permissions): its locators
    z = zenoh.open(conf)
    try:
        (reply,) = list(z.get(f"@/{z.zid()}/*"))
        (ep,) = json.loads(reply.ok.payload.to_bytes())["locators"]
    except BaseException:
        z.close()
        raise
    return z, ep


def png_pixels(path):
    """A PNG's pixels, decoded (matplotlib.image): (H, W, 3) uint8 RGB."""
    import matplotlib.image
    import numpy as np

    img = matplotlib.image.imread(str(path))
    return np.round(img[..., :3] * 255).astype(np.uint8) if img.dtype != np.uint8 else img[..., :3]


def share_of_colour(pixels, colour: str, tol: int = 6) -> float:
    """The share of pixels within `tol` (per channel, 0-255) of a matplotlib colour ("C0", "0.94", "red")."""
    import matplotlib.colors
    import numpy as np

    rgb = np.round(np.array(matplotlib.colors.to_rgb(colour)) * 255)
    return float((np.abs(pixels.astype(int) - rgb).max(-1) <= tol).mean())


@functools.cache
def reference_expert(n: int, seed: int, games: int) -> tuple[int, ...]:
    """The expert's captures in games 0..games-1 of (n, seed), computed another way than sim.rollout's expert
    (which trainer.evaluate and the simulator both call): one game at a time, a plain loop of steps, each
    matching from tests/expert_reference.py's plain solver (numpy masks, its own Hungarian search) instead of
    sim.expert's, its matched defenders chasing (sim.oneonone) and the rest holding."""
    import expert_reference as plain
    import numpy as np

    from sim.game import DT, MAX_TIME, initial_states, step
    from sim.oneonone import EPS, HOLD_TOL, chase, heading

    out = []
    for g in range(games):
        s = initial_states(n, seed, [g])
        for _ in range(int(round(MAX_TIME / DT))):
            if s.done[0]:
                break
            j = plain.assign(s.phi, s.p, s.d_alive, s.i_alive)  # (1, N): intruder index or -1
            pj = np.take_along_axis(s.p, np.maximum(j, 0)[..., None], axis=-2)
            act = np.where(j >= 0, chase(s.phi, heading(s.phi, pj), HOLD_TOL), 0)
            step(s, act, DT, EPS)
        out.append(int(s.captures[0]))
    return tuple(out)


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory) -> Path:
    """A tiny exported Deep-Sets model (width 2, fov 360): trainer.export.export_model(TeamNet(...))."""
    import torch

    from trainer.export import export_model
    from trainer.model import Config, TeamNet

    torch.manual_seed(0)
    net = TeamNet(Config(arch="deepsets", width=2, hidden=8, feat=8, layers=2))
    return export_model(net, tmp_path_factory.mktemp("tiny"))


@pytest.fixture(scope="session")
def tiny_relay(tmp_path_factory) -> Path:
    """A tiny exported relay model (scan, width 2, fov 360): its psi reads what the agent heard the step before."""
    import torch

    from trainer.export import export_model
    from trainer.model import Config, TeamNet

    torch.manual_seed(0)
    net = TeamNet(Config(width=2, hidden=8, feat=8, layers=2, scan_dim=4, scan_layers=1, relay=True))
    with torch.no_grad():  # larger weights, so that what an agent heard before changes what it says and does
        for p in [*net.sigma_r.parameters(), *net.tau.parameters()]:
            p.mul_(6.0)
    return export_model(net, tmp_path_factory.mktemp("relay"))


@pytest.fixture(autouse=True)
def _temp_in_tmp_path(tmp_path, monkeypatch):
    """Temporary folders go under the test's tmp_path, which pytest prunes: a launch without `logs` keeps its
    agents' logs in a tempfile.mkdtemp folder, in this process and in every CLI child (TMPDIR)."""
    import tempfile

    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))


@pytest.fixture(autouse=True)
def _seeded():
    """Every test starts from the same global random state (a fresh network's weights, any unseeded draw),
    whatever ran before it."""
    import numpy as np
    import torch

    torch.manual_seed(0)
    np.random.seed(0)


@pytest.fixture
def team() -> str:
    """A team name no other test (or engineer) on this machine uses."""
    return f"t{os.getpid()}-{uuid.uuid4().hex[:8]}"


_ros_domains = iter(range(1, 1000))


@pytest.fixture
def ros_env() -> dict[str, str]:
    """The environment for this test's ROS 2 processes: a ROS_DOMAIN_ID no other test uses at the same time
    (pytest-xdist worker gwK takes ids 1 + 50K .. 50 + 50K, one per test in turn; DDS allows 0..232 on one host),
    and discovery kept on this host, so tests on one machine never hear each other."""
    worker = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0)
    domain = 1 + 50 * (worker % 4) + next(_ros_domains) % 50
    return {**os.environ, "ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


def is_ray(cmd: bytes) -> bool:
    """A process of Ray's own (raylet, gcs_server, its Python agents and workers), from its command line."""
    return b"/site-packages/ray/" in cmd or cmd.startswith(b"ray::") or b"default_worker.py" in cmd


def ray_processes() -> list[str]:
    """Ray's processes on this machine."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes()
            except OSError:
                continue
            if is_ray(cmd):
                out.append(cmd.replace(b"\0", b" ").decode(errors="replace")[:120])
    return out


def _children_agents() -> list[int]:
    """Processes started for this test process: its children (agents, routers, CLI runs), and any process
    that still names it with --parent-pid. Not the Ray cluster of test_cluster.py, whose module fixture may
    outlive a test of this worker: it checks that Ray leaves nothing behind itself."""
    me, out = str(os.getpid()), []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = (d / "stat").read_text().rsplit(")", 1)[1].split()[1]
            raw = (d / "cmdline").read_bytes()
        except (OSError, IndexError):
            continue
        cmd = raw.split(b"\0")
        if is_ray(raw) or b"multiprocessing.resource_tracker" in raw:  # the tracker lives as long as this process
            continue
        if ppid == me or (b"--parent-pid" in cmd and cmd[cmd.index(b"--parent-pid") + 1].decode() == me):
            out.append(int(d.name))
    return out


def agents_of(pid: int) -> list[int]:
    """The agent and router processes a launcher started (they name it with --parent-pid)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"--parent-pid" in cmd and cmd[cmd.index(b"--parent-pid") + 1] == str(pid).encode():
                out.append(int(d.name))
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")[:200]
    except OSError:
        return f"{pid} (gone)"


def _listening_inodes() -> set[str]:
    """Inodes of the TCP sockets this process listens on."""
    from agentnet.zconf import listening_sockets

    return set(listening_sockets(os.getpid()))


@pytest.fixture
def no_leaks():
    """Fails the test if it leaves agent processes or listening sockets behind. Both are this process's own (its
    children, its sockets): under pytest-xdist, each worker's, so a test running on another worker at the same
    time never counts, and every test of this worker still does."""
    before = _listening_inodes()
    yield
    deadline = time.monotonic() + 5
    while _children_agents() and time.monotonic() < deadline:
        time.sleep(0.1)
    left = _children_agents()
    assert left == [], f"agent processes left behind: {[_cmdline(pid) for pid in left]}"
    deadline = time.monotonic() + 5
    while _listening_inodes() - before and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _listening_inodes() - before == set(), "listening sockets left open"


# The slowest tests first (seconds on the CI machine, one worker): pytest-xdist deals tests out in collection
# order, so one of these dealt last would run alone at the end while the other core idles. Only the order
# changes; a test missing from here (renamed) just keeps its place.
SLOW_FIRST = (
    "test_trainer_figures.py::test_eval_json_then_figures",  # 82
    "test_trainer.py::test_tiny_scan_trains_and_learns_a_bearing",  # 44
    "test_trainer.py::test_eval_jobs_play_the_same_games",  # 43
    "test_runtime_container.py::test_grouped_lockstep_plays_trainer_eval_games",  # 4 x 15-25
    "test_trainer.py::test_manifest_records_the_probes",  # 37
    "test_radio.py::test_lockstep_with_radio_and_relays_plays_trainer_evals_games",  # 25
    "test_radio.py::test_agentnet_run_radio_and_its_no_positions_fallback",
    "test_secure.py::",  # one worker plays the module's launch (22) for every test of it
    "test_cluster.py::",  # one worker: a two-node Ray cluster (5) for the module's tests (20)
    "test_sweep.py::test_a_killed_sweep",  # 12
    "test_sweep.py::test_a_worker_killed",  # 11
    "test_runtime_launch.py::test_kill_restart_and_join",  # 24
    "test_ros2_io.py::test_lockstep_on_ros2_plays_trainer_evals_games_with_drop",  # 18-25
    "test_foxglove.py::test_a_subscriber_sees_every_step_of_a_launch",  # 12-16
    "test_ros2_live.py::test_a_live_launch_reaches_a_subscriber_as_its_bag_holds_it",  # 10-12
    "test_runtime_cli.py::test_demo_with_a_tiny_model",  # 20
    "test_record.py::test_recorded_launch_holds_the_games_and_every_link_decision",  # 19
    "test_trainer.py::test_stale_fine_tuning_starts_from_a_model",  # 19
    "test_link_model.py::test_lockstep_with_bursty_drop_plays_trainer_evals_games",  # 17
    "test_runtime_cli.py::test_realtime_max_age",  # 15
    "test_runtime_launch.py::test_bursty_delayed_duplicated_links",  # 15
    "test_runtime_launch.py::test_interrupted_launch_leaves_no_process",  # 2 x 14
    "test_netns.py::",
)


def pytest_collection_modifyitems(config, items):
    def rank(item):
        nodeid = item.nodeid.split("/")[-1]
        return next((k for k, s in enumerate(SLOW_FIRST) if nodeid.startswith(s)), len(SLOW_FIRST))

    items.sort(key=rank)  # stable: the rest keep pytest's order
