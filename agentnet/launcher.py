"""`agentnet launch`: the simulator and the agent processes of one scenario, faults on schedule.

Topology: the launcher starts a zenoh router (`agentnet router`, its own process) listening on
tcp/127.0.0.1:0, and reads the port it got from the router process's own socket (no port is probed and freed
first, which another process could take in between); the simulator (a session in this process) and every
agent connect to it as clients. Nothing depends on scouting, each agent sends a message once (the router fans it out, in
Rust), and a monitor that connects to a --listen endpoint of the router sees the whole team. The
user's --connect endpoints and zenoh config file go to the router, so it can bridge to other
machines (docs/runtime.md).

An agent process hosts one defender by default, or a group of them (the scenario's `processes` or
`agents_per_process`: `agentnet run --id 0,1,2`). Process faults act on the whole process: a kill
takes down every agent it hosts at once, as a crash would, and a restart brings them all back.

The router is started with subprocess; the agent processes are forks of a fork server
(agentnet/forkserver.py: a process that imported torch and the agent's modules once, and never opens zenoh), so
a process starts in milliseconds instead of paying about 2 s of CPU for torch's import; this process itself is
never forked after zenoh opened. Each agent process is in its own process group, logging to
<logs>/agent-<id>.log (process-<k>.log when it hosts several agents); router.log and forkserver.log beside them.
Whatever
happens (end, error, Ctrl-C, SIGTERM), every group gets SIGTERM, then SIGKILL, before `launch`
returns; agents and the router also exit by themselves if the launcher disappears.
"""

from __future__ import annotations

import logging
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

from agentnet.forkserver import Forked, ForkServer
from agentnet.model import load_model
from agentnet.scenario import Fault, Scenario, partition_rules
from agentnet.settings import play_of
from agentnet.zconf import ZenohOptions, bound_endpoints, open_session

log = logging.getLogger("agentnet.launch")
ROUTER_START_S = 20.0
# One zenoh receive thread per process (zenoh's default is two): on 2 shared cores, fewer threads
# contending for the GIL measured less CPU per step with 15 agents (docs/performance.md). Set for the
# children, and for this process if its zenoh runtime has not started yet; ZENOH_RUNTIME wins if set.
ZENOH_RUNTIME = "(rx: (worker_threads: 1))"


class Interrupted(BaseException):
    """SIGINT/SIGTERM during a launch. A BaseException, as KeyboardInterrupt is: the handler raises it wherever the
    main thread is, and an `except Exception` there (logging's own, around every record it writes) would swallow
    it and the launch would play on."""


class AgentProcs:
    """The processes of one launch: the agent processes (each hosting the agents of one group) and the router."""

    def __init__(self, model: Path, team: str, zopts: ZenohOptions, logs: Path, log_level: str = "info",
                 groups: list[list[int]] | None = None, configs: dict[int, str] | None = None,
                 agent_args: list[str] | None = None):
        self.model, self.team, self.zopts, self.logs, self.log_level = model, team, zopts, logs, log_level
        self.agent_args = list(agent_args or [])  # more `agentnet run` options for every agent (--io ros2 ...)
        self.configs = configs or {}  # agent id -> its own zenoh config file (a secured team: its identity)
        self.groups = groups or []  # process k hosts the agents groups[k]
        self.procs: dict[int, Forked] = {}  # process index -> its process
        self.dead: list[Forked] = []
        self.router: subprocess.Popen | None = None
        self.router_cpu_s: float | None = None
        self.forks: ForkServer | None = None

    def start_router(self, cmd: list[str]) -> None:
        with open(self.logs / "router.log", "ab") as out:
            self.router = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                           start_new_session=True)

    def start_forks(self) -> None:
        """Start the fork server; it imports torch while the router starts."""
        self.forks = ForkServer(self.logs / "forkserver.log")

    def start(self, k: int) -> Forked:
        ids = self.groups[k]
        zopts = replace(self.zopts, config_file=self.configs[ids[0]]) if self.configs else self.zopts
        # --parent-pid: the fork server, the process's parent; it exits when this process is gone
        argv = ["run", "--id", ",".join(map(str, ids)), "--model", str(self.model), "--team", self.team,
                "--parent-pid", str(self.forks.proc.pid), "--log-level", self.log_level, *self.agent_args,
                *zopts.to_args()]
        p = self.forks.spawn(argv, self.logs / (f"agent-{ids[0]}.log" if len(ids) == 1 else f"process-{k}.log"))
        self.procs[k] = p
        return p

    def kill(self, k: int) -> None:
        """kill -9 the process group of process k (every agent it hosts), and reap it."""
        p = self.procs.pop(k)
        _signal_group(p, signal.SIGKILL)
        p.wait()
        self.dead.append(p)

    def rss_mb(self) -> dict[str, float]:
        """Resident memory now (MB): the agent processes together, the router, and this process."""
        return {"agents": sum(rss_mb(p.pid) or 0.0 for p in self.procs.values()),
                "forkserver": (rss_mb(self.forks.proc.pid) or 0.0) if self.forks is not None else 0.0,
                "router": (rss_mb(self.router.pid) or 0.0) if self.router is not None else 0.0,
                "launcher": rss_mb(os.getpid()) or 0.0}

    def close(self, own_exit: float = 0.0, grace: float = 3.0) -> dict[int, int | None]:
        """Stop everything: let the agents exit by themselves for `own_exit` seconds (after a ctl
        shutdown), then SIGTERM to each group, then SIGKILL after `grace` seconds. Exit codes per agent."""
        end = time.monotonic() + own_exit
        for p in self.procs.values():
            try:
                p.wait(max(end - time.monotonic(), 0.0))
            except subprocess.TimeoutExpired:
                pass
        for p in self.procs.values():
            if p.poll() is None:
                _signal_group(p, signal.SIGTERM)
        end = time.monotonic() + grace
        for p in self.procs.values():
            try:
                p.wait(max(end - time.monotonic(), 0.01))
            except subprocess.TimeoutExpired:
                pass
        for p in list(self.procs.values()) + self.dead:
            _signal_group(p, signal.SIGKILL)  # also reaps any grandchild left in the group
            p.wait()
        codes = {i: p.returncode for k, p in sorted(self.procs.items()) for i in self.groups[k]}
        self.procs.clear()
        if self.forks is not None:  # after the agents: it tells their exit codes
            self.forks.close()
            self.forks = None
        if self.router is not None:  # last: the agents and the simulator talk through it
            self.router_cpu_s = cpu_seconds(self.router.pid)
            _signal_group(self.router, signal.SIGTERM)
            try:
                self.router.wait(grace)
            except subprocess.TimeoutExpired:
                pass
            _signal_group(self.router, signal.SIGKILL)
            self.router.wait()
            self.router = None
        return codes


def rss_mb(pid: int) -> float | None:
    """Resident set size of a live process in MB (Linux /proc), or None."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return None


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a live process (Linux /proc), or None."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _signal_group(p: subprocess.Popen | Forked, sig: int) -> None:
    try:
        os.killpg(p.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


class _Faults:
    """Applies a scenario's faults when the simulator reaches their (game, step)."""

    def __init__(self, sc: Scenario, procs: AgentProcs):
        self.sc, self.procs = sc, procs
        self.todo: dict[tuple[int, int], list[Fault]] = {}
        for f in sc.faults:
            self.todo.setdefault((f.game, f.step), []).append(f)
        self.partition: list[dict] = []

    def __call__(self, svc, game: int, step: int) -> None:
        for f in self.todo.pop((game, step), []):
            self.apply(svc, f)

    def apply(self, svc, f: Fault) -> None:
        rec = f.to_dict()
        if f.process is not None:
            rec["agents"] = self.sc.processes[f.process]
        log.info("fault at game %d step %d: %s", f.game, f.step, rec)
        if f.kind == "kill":
            self.procs.kill(f.process)
        elif f.kind in ("restart", "add"):
            t0 = time.monotonic()
            self.procs.start(f.process)
            if f.wait:
                rec["ready"] = svc.wait_ready(set(self.sc.processes[f.process]), self.sc.start_timeout_s)
                rec["wait_s"] = round(time.monotonic() - t0, 3)
        elif f.kind in ("partition", "heal"):
            self.partition = partition_rules(f.groups) if f.kind == "partition" else []
            svc.set_links(links=self.sc.links + self.partition)
        elif f.kind == "link":
            svc.set_links(link={**svc.link, **f.link})
        svc.record_fault(rec)


def secured(sc: Scenario, folder: Path, zopts: ZenohOptions) -> tuple[str, dict[str, str]]:
    """The team of a `secure init` folder, and the config file of each role; ValueError if the scenario does
    not fit it (a container's one session has one identity, so a secured team runs one agent per process)."""
    from agentnet import secure

    m = secure.load(folder)
    if zopts.config_file:
        raise ValueError("give --secure or --zenoh-config, not both (the secure folder holds every role's config)")
    if sc.team is not None and sc.team != m["team"]:
        raise ValueError(f"the scenario's team {sc.team!r} is not the secured team {m['team']!r}")
    if sc.n > m["agents"]:
        raise ValueError(f"{folder} secures agents 0..{m['agents'] - 1}, the scenario needs {sc.n}")
    if any(len(g) > 1 for g in sc.processes):
        raise ValueError("a secured team runs one agent per process: each agent has its own certificate and "
                         "password, and the access rules confine each to its own keys")
    return m["team"], {r: secure.config_path(folder, r) for r in secure.roles(m["agents"])}


def bag_path(bags: Path, field: str | None, value) -> Path:
    """Where one run's bag goes: `bags` itself, or bags/<field>-<value> for a point of a sweep."""
    if field is None:
        return bags
    return bags / re.sub(r"[^A-Za-z0-9._-]", "_", f"{field}-{value}")


def prepare_bags(bags: Path, one: bool) -> None:
    """A recording never overwrites: the folder must be new, or empty (ValueError otherwise). For `one` bag the
    folder is the bag, which the recorder makes itself: an empty one is removed."""
    if bags.exists() and (not bags.is_dir() or any(bags.iterdir())):
        raise ValueError(f"--record {bags}: the folder exists and is not empty; a recording never overwrites one")
    if one and bags.exists():
        bags.rmdir()


def tail(path: Path, lines: int = 5) -> str:
    """The last lines of a log, indented, for an error message."""
    try:
        text = path.read_text(errors="replace").splitlines()[-lines:]
    except OSError:
        return "  (no log)"
    return "\n".join("  " + t for t in text) or "  (empty log)"


def launch(sc: Scenario, zopts: ZenohOptions | None = None, monitor: list[str] | None = None,
           logs: Path | None = None, record: bool = False, log_level: str = "info", progress=None,
           on_start=None, secure: Path | None = None, bags: Path | None = None, on_listen=None,
           live: dict | None = None, ros=None, backend: str | None = None) -> dict:
    """Run a scenario to the end and return its report: the results dict of docs/design.md, section 7 (one per
    sweep point under "sweep"). `monitor`: extra endpoints the router listens on, for outside sessions.
    `on_start(team, logs)` is called once the router is up, after `on_listen(endpoints)`: the endpoints the router
    listens on (its own first, then zopts.listen and `monitor`, in order), each port 0 replaced by the port it got.
    `secure`: a folder made by `agentnet secure init`: every link is TLS with the role's certificate and password,
    and the router enforces the ACL.
    `bags`: record each run as a rosbag2 there (agentnet/record.py): `bags` itself for one run, bags/<field>-<value>
    for each point of a sweep.
    `live`: the simulator's live views, SimConfig fields: {"ros2": True} (ROS 2 topics), {"foxglove": PORT}.
    `ros`: an agentnet.ros_io.RosSpec: robot I/O on ROS 2, the simulator standing in for the robots and every agent
    on `--io ros2` with these topics (docs/ros2.md).
    `backend`: what runs psi and mu in the agents (agentnet.model.load_model; None: its default). A compiled
    backend's programs for the team's size are built here, before any agent starts, and the agents load them."""
    from agentnet.simulator import SimConfig, SimService

    zopts = zopts or ZenohOptions()
    model = load_model(sc.model, backend=backend)  # a missing or broken model fails here, before anything starts
    model.prepare(sc.n)
    if bags is not None:
        prepare_bags(Path(bags), one=sc.sweep_field is None)
    fov = sc.fov or model.fov
    team = sc.team or f"{sc.name}-{os.getpid()}"
    own_ep = "tcp/127.0.0.1:0"  # the router binds a free port itself; read back once it listens
    conf = {"router": zopts.config_file, "simulator": zopts.config_file}
    agent_conf: dict[int, str] = {}
    if secure is not None:
        team, conf = secured(sc, Path(secure), zopts)
        agent_conf = {i: conf[f"agent-{i}"] for i in range(sc.n)}
        own_ep = "tls/" + own_ep[4:]
    logs = Path(logs or tempfile.mkdtemp(prefix=f"agentnet-{sc.name}-"))
    logs.mkdir(parents=True, exist_ok=True)
    extra = list(zopts.listen) + list(monitor or [])
    router_cmd = [sys.executable, "-m", "agentnet.cli", "router", "--listen", own_ep, "--parent-pid", str(os.getpid()),
                  *[a for e in extra for a in ("--listen", e)],
                  *[a for e in zopts.connect for a in ("--connect", e)],
                  *(["--zenoh-config", conf["router"]] if conf["router"] else [])]
    # For this launch only: a caller's later processes (a test's, a script's) must get zenoh's own default.
    runtime_was = os.environ.get("ZENOH_RUNTIME")
    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)  # this process's zenoh, if not started yet, and children
    io = {} if ros is None else {"io": "ros2", "ros": {"prefix": ros.prefix, "frame": ros.frame, "unit_m": ros.unit_m}}
    agent_args = [] if ros is None else ["--io", "ros2", "--ros-prefix", ros.prefix, "--frame", ros.frame, "--unit-m",
                                         repr(ros.unit_m), "--input-timeout-ms", repr(ros.input_timeout_ms),
                                         "--ros-qos", ros.qos]
    agent_args += ["--backend", model.backend, "--team-size", str(sc.n)]  # what the launcher found works here
    procs = AgentProcs(sc.model, team, None, logs, log_level, sc.processes, agent_conf, agent_args)
    faults = _Faults(sc, procs)
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def stop(signum, frame):
        raise Interrupted(signal.Signals(signum).name)

    main = threading.current_thread() is threading.main_thread()  # handlers can only be set there
    if main:
        for s in old:
            signal.signal(s, stop)
    t0 = time.monotonic()
    runs = []
    rss: dict[str, float] = {}  # the largest resident memory seen at a game's end, per kind of process
    finished = False
    eps: list[str] = []
    try:
        procs.start_router(router_cmd)
        procs.start_forks()
        eps = bound_endpoints([own_ep, *extra], procs.router.pid, ROUTER_START_S,
                              alive=lambda: procs.router.poll() is None)
        if eps is None:
            code = procs.router.poll()
            why = f"exited with code {code}" if code is not None else f"did not listen within {ROUTER_START_S} s"
            raise RuntimeError(f"the launcher's zenoh router on {', '.join([own_ep, *extra])} {why}; see "
                               f"{logs / 'router.log'}:\n" + tail(logs / "router.log"))
        own_ep = eps[0]
        log.info("router listening on %s", ", ".join(eps))
        # The simulator and the agents are clients of the launcher's router; the user's endpoints and config
        # file go to the router (to reach other machines) and the config file to every session.
        client = ZenohOptions(connect=[own_ep], config_file=conf["simulator"], mode="client", multicast=False)
        procs.zopts = client
        if on_listen is not None:
            on_listen(eps)
        if on_start is not None:
            on_start(team, logs)
        with open_session(client) as z:
            started = set(sc.agents)
            for k, grp in enumerate(sc.processes):
                if grp[0] in started:  # a process starts whole (scenario.parse checks it)
                    procs.start(k)
            points = sc.points()
            for j, (fld, value, link, radio) in enumerate(points):
                bag = None if bags is None else bag_path(Path(bags), fld, value)
                cfg = SimConfig(**{**play_of(sc), "fov": fov}, team=team, link=link.to_dict(), links=sc.links,
                                radio=radio.to_dict() if radio else {},
                                expect=sc.agents, record=record, shutdown=j == len(points) - 1,
                                run_id=f"{team}-{j}", bag=str(bag) if bag else None, **(live or {}), **io)
                def prog(d: int, g: int, j: int = j) -> None:  # after each game, before any shutdown
                    for key, mb in procs.rss_mb().items():
                        rss[key] = max(rss.get(key, 0.0), mb)
                    if progress is not None:
                        progress(j, len(points), d, g)

                meta = {"scenario": sc.to_dict(), "manifest": model.manifest}
                res = SimService(z, cfg, on_step=faults, progress=prog, meta=meta).run()
                if fld is not None:
                    res["sweep_point"] = {fld: value}
                runs.append(res)
        finished = True
    finally:
        codes = procs.close(own_exit=5.0 if finished else 0.0)
        if runtime_was is None:
            os.environ.pop("ZENOH_RUNTIME", None)
        if main:
            for s, h in old.items():
                signal.signal(s, h)
    report = dict(runs[0]) if len(runs) == 1 else {"sweep": {"field": sc.sweep_field, "values": sc.sweep_values},
                                                    "runs": runs}
    report["scenario"] = sc.to_dict()
    report["team"] = team
    report["backend"] = model.backend
    report["secure"] = secure is not None
    report["logs"] = str(logs)
    report["wall_s"] = round(time.monotonic() - t0, 2)
    report["agent_exit_codes"] = {str(i): c for i, c in codes.items()}
    report["router_cpu_s"] = procs.router_cpu_s  # the whole launch, start-up included
    report["rss_mb"] = {k: round(v, 1) for k, v in rss.items()}
    return report
