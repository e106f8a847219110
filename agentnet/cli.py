"""The `agentnet` command line: run, sim, launch, demo, plot, router, monitor.

Heavy modules (torch, numpy, the simulator) are imported inside the commands that need them, so
`agentnet --help` and `agentnet monitor` start fast.
"""

from __future__ import annotations

import json
import logging
import os
import re
import sys
import time
from dataclasses import fields, replace
from pathlib import Path
from typing import Annotated

import typer

from agentnet.options import options
from agentnet.settings import Play
from agentnet.wire import VersionError
from sim.link import LinkSpec
from sim.settings import describe, flag

PLAY = {f.name: f for f in fields(Play)}  # the simulator's settings, declared once

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="agentnet runtime: defender daemons, the simulator service, scenarios and the demo.")

# Options shared by every command that opens a Zenoh session (all of them go to agentnet.zconf).
Connect = Annotated[list[str] | None, typer.Option("--connect", "-e", help="Zenoh endpoint to connect to "
                                                  "(repeatable), e.g. tcp/10.0.0.5:7447", rich_help_panel="Zenoh")]
Listen = Annotated[list[str] | None, typer.Option("--listen", "-l", help="Zenoh endpoint to listen on (repeatable)",
                                                 rich_help_panel="Zenoh")]
ZConfig = Annotated[Path | None, typer.Option(
    "--zenoh-config", help="Zenoh JSON5 config file, passed through (TLS, auth, access control); flags apply on top",
    rich_help_panel="Zenoh")]
ZMode = Annotated[str | None, typer.Option("--zenoh-mode", help="peer (default), client or router",
                                          rich_help_panel="Zenoh")]
Multicast = Annotated[bool | None, typer.Option("--multicast/--no-multicast", help="multicast scouting "
                                               "(default: on, zenoh's default)", rich_help_panel="Zenoh")]
LogLevel = Annotated[str, typer.Option("--log-level", help="debug, info, warning or error")]
Backend = Annotated[str | None, typer.Option(
    "--backend",
    help="what runs psi and mu: compiled (AOTInductor, built for this machine at first use and cached; needs a C++ "
         "compiler and policy.pt2 in the model folder), torchscript, or auto: the compiled programs where they are "
         "built for this machine (agentnet compile), else TorchScript  [default: AGENTNET_BACKEND, else auto]")]

# The link emulation options: one per sim.link.LinkSpec field, its default, help and limits declared there.
LINK_PANEL = "Link emulation"
Radio = Annotated[str | None, typer.Option(
    "--radio", help="a radio between teammates: disc:R (delivered within chord distance R, e.g. disc:0.7), "
    "disc:LO-HI (a range per game) or pathloss[:name=value,...] (docs/radio.md)", rich_help_panel="Link emulation")]
Record = Annotated[Path | None, typer.Option(
    "--record", help="record the run as a rosbag2 (MCAP) in this new folder, one bag per sweep value: poses, each "
    "agent's messages and link decisions, actions, events (docs/recording.md); `agentnet replay DIR` draws it")]

Ros2 = Annotated[bool, typer.Option(
    "--ros2", help="publish the run live on ROS 2 topics, the topics and types of a recorded bag "
    "(docs/recording.md, Live topics; needs the ros2 extra: pip install 'agentnet\\[ros2]')",
    rich_help_panel="Live views")]
Foxglove = Annotated[int | None, typer.Option(
    "--foxglove", min=0, max=65535, metavar="PORT", help="serve a live view to the Foxglove app on this port, e.g. "
    "8765 (0: any free port, printed); no ROS needed (docs/foxglove.md; the foxglove extra)",
    rich_help_panel="Live views")]


# Robot I/O (docs/ros2.md): where observations come from and actions go.
ROS_PANEL = "Robot I/O"
Io = Annotated[str, typer.Option(
    "--io", help="the robots' side: zenoh (obs/<id> and act/<id> from the simulator) or ros2 (each robot's "
    "<prefix>/pose, <prefix>/detections and <prefix>/cmd topics; needs the ros2 extra)", rich_help_panel=ROS_PANEL)]
RosPrefix = Annotated[str, typer.Option(
    "--ros-prefix", help="with --io ros2: robot i's topics live under this, {id} replaced by i",
    rich_help_panel=ROS_PANEL)]
Frame = Annotated[str, typer.Option(
    "--frame", help="with --io ros2: the frame of every pose, detection and command (origin: the perimeter's "
    "centre, x: angle 0)", rich_help_panel=ROS_PANEL)]
UnitM = Annotated[float, typer.Option(
    "--unit-m", help="with --io ros2: metres per game unit (the perimeter's radius in metres)",
    rich_help_panel=ROS_PANEL)]
InputTimeout = Annotated[float, typer.Option(
    "--input-timeout-ms", help="with --io ros2: no new pose this long after the last, the agent commands a hold "
    "(zero twist), counted as input_timeout", rich_help_panel=ROS_PANEL)]
RosQos = Annotated[str, typer.Option(
    "--ros-qos", help="with --io ros2: the agent's pose and detections subscriptions, reliable (lockstep loses "
    "nothing) or best-effort (also hears a robot that publishes sensor-data QoS)", rich_help_panel=ROS_PANEL)]


def _ros(io: str, prefix: str, frame: str, unit_m: float, input_timeout_ms: float = 500.0,
         qos: str = "reliable", radio: str | None = None):
    """The --io choice: None for zenoh, else the checked agentnet.ros_io.RosSpec (rclpy is not imported here)."""
    if io not in ("zenoh", "ros2"):
        _fail(f"--io must be zenoh or ros2, got {io!r}")
    if io == "zenoh":
        return None
    if radio:
        _fail("--radio with --io ros2: the emulated radio reads every defender's true position from obs/<id>, and "
              "ROS 2 topics carry none; run the radio on Zenoh I/O")
    import importlib.util

    if importlib.util.find_spec("rclpy") is None:
        _fail("--io ros2 needs rclpy: pip install 'agentnet[ros2]' (or source a ROS 2 installation)")
    from agentnet.ros_io import RosSpec

    try:
        return RosSpec(prefix, frame, unit_m, input_timeout_ms, qos).validate()
    except ValueError as e:
        _fail(str(e))


def _live(ros2: bool, foxglove: int | None) -> dict:
    """The simulator's live views (SimConfig fields). A view whose extra is not installed is a clear error
    before anything starts (find_spec looks without importing: rclpy stays out of this process)."""
    from importlib.util import find_spec

    for on, module, flag_, extra in ((ros2, "rclpy", "--ros2", "ros2"), (foxglove is not None, "foxglove",
                                                                          "--foxglove", "foxglove")):
        if on and find_spec(module) is None:
            _fail(f"{flag_} needs {module}, which is not installed: pip install 'agentnet[{extra}]'")
    return {"ros2": ros2, "foxglove": foxglove}


def _radio(text: str | None):
    if not text:
        return None
    from sim.radio import parse

    try:
        return parse(text)
    except ValueError as e:
        _fail(str(e))


def _zopts(connect, listen, zconfig, zmode, multicast):
    from agentnet.zconf import ZenohOptions

    opts = ZenohOptions(list(connect or []), list(listen or []), str(zconfig) if zconfig else None, zmode, multicast)
    try:
        opts.validate()
    except ValueError as e:
        _fail(str(e))
    return opts


def _logging(level: str) -> None:
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)


def _fail(msg: str, code: int = 2):
    typer.echo(f"agentnet: {msg}", err=True)
    raise typer.Exit(code)


def _link(values: dict, base: LinkSpec | None = None) -> LinkSpec:
    """The link options given (LinkSpec fields by name) over `base`, checked; a bad one names its option."""
    try:
        return replace(base or LinkSpec(), **values).validate("--link")
    except ValueError as e:
        _fail(re.sub(r"--link\.(\w+)", lambda m: flag(m.group(1)), str(e)))


def _write_json(path: Path | None, res: dict) -> None:
    if path is None:
        return
    from sim.report import write_results  # the one results writer: adds the provenance

    write_results(path, res, indent=1)
    typer.echo(f"results: {path}", err=True)


@app.command()
@options("link", LinkSpec, LINK_PANEL)
def run(
    id: Annotated[str, typer.Option("--id", help="the defender's id, 0..N-1; or several hosted in this process: "
                                    "a range 0-4 or a list 0,2,5")],
    model: Annotated[Path, typer.Option("--model", help="exported model folder (psi.pt, mu.pt, manifest.json)")],
    team: Annotated[str, typer.Option("--team", help="team name: keys live under agentnet/<team>/")] = "default",
    link: dict | None = None,
    radio: Radio = None,
    seed: Annotated[int, typer.Option("--seed", help="link emulation seed (the simulator may set it)")] = 0,
    parent_pid: Annotated[int | None, typer.Option("--parent-pid", help="exit when this parent process is gone")]
    = None,
    io: Io = "zenoh", ros_prefix: RosPrefix = "/robot_{id}", frame: Frame = "world", unit_m: UnitM = 1.0,
    input_timeout_ms: InputTimeout = 500.0, ros_qos: RosQos = "reliable",
    connect: Connect = None, listen: Listen = None, zenoh_config: ZConfig = None, zenoh_mode: ZMode = None,
    multicast: Multicast = None, log_level: LogLevel = "info", backend: Backend = None,
    team_size: Annotated[int | None, typer.Option("--team-size", min=1, help="the team's size, if known: a compiled "
                                                  "backend readies its programs for it before joining, and plays "
                                                  "every call on that size's program, as `trainer eval` does")]
    = None,
) -> None:
    """One defender's daemon: observation in, message out, teammates' messages in, action out.

    With --io ros2 the observation is its robot's pose and detections on ROS 2 and the action goes back as the
    robot's cmd; teammates' messages stay on Zenoh (docs/ros2.md). No simulator is needed: a robot drives it.

    With several ids (--id 0-4) one process hosts them all, each the same agent on the wire as in a
    process of its own, with psi and mu batched over them (docs/runtime.md, "Containers").
    Runs until SIGINT/SIGTERM or the simulator's shutdown. The --drop/--latency-ms/... and --radio options
    set each agent's inbound links; a simulator's ctl snapshot can override them per link.
    """
    _logging(log_level)
    zopts = _zopts(connect, listen, zenoh_config, zenoh_mode, multicast)
    spec = _link(link or {})
    ros = _ros(io, ros_prefix, frame, unit_m, input_timeout_ms, ros_qos, radio)
    from agentnet.wire import check_team, parse_ids

    try:
        check_team(team)
    except ValueError as e:
        _fail(str(e))
    try:
        ids = parse_ids(id)
    except ValueError as e:
        _fail(f"--id: {e}")
    # torch.set_num_threads(1) covers only the thread that calls it: any other thread that ran torch would get
    # OpenMP's default team (all cores), spinning between ops. Measured: +60% CPU per psi/mu call off the main
    # thread without this. Set before torch loads.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from agentnet.container import Container
    from agentnet.model import ModelError, load_model

    try:
        m = load_model(model, backend=backend)
        if team_size:
            m.prepare(team_size)
    except ModelError as e:
        _fail(str(e))
    try:
        code = Container(ids, m, team, zopts, spec, seed, parent_pid, _radio(radio), ros).run()
    except ValueError as e:
        _fail(str(e))
    # The session is closed and the summary logged: skip the interpreter's slow teardown (torch), during
    # which default signal handlers are back and a launcher's SIGTERM would count as a crash.
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _play(name: str, spelled: str | None = None):
    """A simulator setting's option: its help text and rule from its one declaration (agentnet.settings.Play).
    A setting whose default is None ("the model's", "auto") says what None means in its help instead."""
    return typer.Option(spelled or flag(name), help=describe(PLAY[name]), show_default=PLAY[name].default is not None)


@app.command()
@options("link", LinkSpec, LINK_PANEL)
def sim(
    n: Annotated[int, _play("n")],
    team: Annotated[str, typer.Option("--team", help="team name")] = "default",
    games: Annotated[int, _play("games")] = PLAY["games"].default,
    seed: Annotated[int, _play("seed")] = PLAY["seed"].default,
    first_index: Annotated[int, _play("first_index")] = PLAY["first_index"].default,
    fov: Annotated[int | None, _play("fov")] = PLAY["fov"].default,
    lockstep: Annotated[bool, typer.Option("--lockstep", help="wait for every live agent (default)")] = True,
    rate: Annotated[float | None, typer.Option("--rate", help="realtime mode: step at HZ")] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the results JSON here")] = None,
    traj: Annotated[Path | None, typer.Option("--traj", help="write the trajectory (.npz) here")] = None,
    start_timeout: Annotated[float, _play("start_timeout_s", "--start-timeout")] = PLAY["start_timeout_s"].default,
    comm_deadline_ms: Annotated[float, _play("comm_deadline_ms")] = PLAY["comm_deadline_ms"].default,
    act_deadline_ms: Annotated[float, _play("act_deadline_ms")] = PLAY["act_deadline_ms"].default,
    max_age: Annotated[int | None, _play("max_age")] = PLAY["max_age"].default,
    tick_ms: Annotated[float, _play("tick_ms")] = PLAY["tick_ms"].default,
    max_steps: Annotated[int, _play("max_steps")] = PLAY["max_steps"].default,
    link: dict | None = None,
    radio: Radio = None, record: Record = None, ros2: Ros2 = False, foxglove: Foxglove = None,
    io: Io = "zenoh", ros_prefix: RosPrefix = "/robot_{id}", frame: Frame = "world", unit_m: UnitM = 1.0,
    connect: Connect = None, listen: Listen = None, zenoh_config: ZConfig = None, zenoh_mode: ZMode = None,
    multicast: Multicast = None, log_level: LogLevel = "info",
) -> None:
    """The simulator service: plays seeded games with the agents of --team and writes the results.

    Waits until agents 0..n-1 are alive (liveliness), up to --start-timeout. Link options set every
    agent's inbound links through the ctl snapshot. With --io ros2 it stands in for the robots on ROS 2:
    each in-play robot's detections and pose out, its cmd back (agents on `run --io ros2`; docs/ros2.md).
    """
    _logging(log_level)
    zopts = _zopts(connect, listen, zenoh_config, zenoh_mode, multicast)
    spec = _link(link or {})
    ros = _ros(io, ros_prefix, frame, unit_m, radio=radio)
    from agentnet.simulator import SimConfig, SimService
    from agentnet.zconf import open_session

    cfg = SimConfig(team=team, n=n, games=games, seed=seed, fov=fov, first_index=first_index,
                    mode="realtime" if rate else "lockstep", rate_hz=rate or PLAY["rate_hz"].default,
                    start_timeout_s=start_timeout, comm_deadline_ms=comm_deadline_ms, act_deadline_ms=act_deadline_ms,
                    max_age=max_age, tick_ms=tick_ms, max_steps=max_steps, link=spec.to_dict(), record=traj is not None,
                    bag=str(record) if record else None, **_live(ros2, foxglove), **_io(ros))
    if (spec := _radio(radio)) is not None:
        cfg.radio = spec.to_dict()
    try:
        cfg.validate()
        if record is not None:
            from agentnet.launcher import prepare_bags

            prepare_bags(record, one=True)
    except ValueError as e:
        _fail(str(e))
    with open_session(zopts) as z:
        try:
            res = SimService(z, cfg).run()
        except (TimeoutError, VersionError, ValueError) as e:
            _fail(str(e), 1)
    if traj is not None:
        import numpy as np

        np.savez_compressed(traj, **res.pop("traj"))
        typer.echo(f"trajectory: {traj}", err=True)
    from agentnet.report import summary

    typer.echo(summary(res))
    _write_json(json_path, res)


def _io(ros) -> dict:
    """SimConfig's io fields for a RosSpec (None: Zenoh I/O)."""
    if ros is None:
        return {}
    return {"io": "ros2", "ros": {k: v for k, v in ros.to_dict().items() if k in ("prefix", "frame", "unit_m")}}


def _progress_bar():
    """A rich progress bar over (sweep point, games done) callbacks; returns (callback, context)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   transient=True, console=Console(stderr=True))
    tasks: dict[int, int] = {}

    def cb(point: int, points: int, done: int, games: int) -> None:
        if point not in tasks:
            label = f"run {point + 1}/{points}" if points > 1 else "games"
            tasks[point] = bar.add_task(label, total=games)
        bar.update(tasks[point], completed=done)

    return cb, bar


def _launch(scenario: Path, model: str | None, zopts, monitor: list[str], logs: Path | None, record: bool,
            log_level: str, secure: Path | None = None, games: int | None = None, radio: str | None = None,
            bags: Path | None = None, link: dict | None = None, live: dict | None = None, ros=None,
            backend: str | None = None) -> dict:
    from agentnet.launcher import Interrupted, launch
    from agentnet.model import ModelError
    from agentnet.scenario import ScenarioError, load

    try:
        sc = load(scenario, model)
    except ScenarioError as e:
        _fail(str(e))
    if games is not None:  # the scenario's faults, if any, were checked against its own games
        sc = replace(sc, games=games)
    if radio:  # the command line's radio replaces the scenario's
        sc = replace(sc, radio=_radio(radio))
    if link:  # the command line's link options replace the scenario's [link] fields
        if sc.sweep_field in link:
            _fail(f"{flag(sc.sweep_field)}: {scenario} sweeps {sc.sweep_field}")
        sc = replace(sc, link=_link(link, sc.link))
    cb, bar = _progress_bar()

    def started(team: str, logdir: Path) -> None:
        bar.console.print(f"team {team}, agent logs in {logdir}", style="dim", soft_wrap=True)
        for ep in monitor:
            bar.console.print(f"watch it: agentnet monitor --team {team} --connect {ep} --no-multicast", style="dim",
                              soft_wrap=True)

    try:
        with bar:
            return launch(sc, zopts, monitor, logs, record=record, log_level=log_level, progress=cb,
                          on_start=started, secure=secure, bags=bags, live=live, ros=ros, backend=backend)
    except (ModelError, ValueError) as e:
        _fail(str(e))
    except Interrupted as e:
        _fail(f"interrupted ({e}); every agent process was stopped", 130)
    except (TimeoutError, VersionError) as e:
        _fail(str(e), 1)


def _print_report(rep: dict) -> None:
    from agentnet.report import summary, table

    if "runs" in rep:
        f = rep["sweep"]["field"]
        typer.echo(table([(f"{f}={r['sweep_point'][f]}", r) for r in rep["runs"]]))
    else:
        typer.echo(summary(rep))
    typer.echo(f"agent logs: {rep['logs']}   wall time {rep['wall_s']:.1f} s", err=True)


@app.command()
@options("link", LinkSpec, LINK_PANEL, unset="the scenario's [link]")
def launch(
    scenario: Annotated[Path, typer.Argument(help="scenario file (TOML), e.g. scenarios/demo.toml")],
    listen: Listen = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the report (results JSON) here")] = None,
    model: Annotated[str | None, typer.Option("--model", help="use this model folder instead of the file's")] = None,
    logs: Annotated[Path | None, typer.Option("--logs", help="folder for the agents' logs (default: a temp dir)")]
    = None,
    traj: Annotated[Path | None, typer.Option("--traj", help="write the (first run's) trajectory .npz here")] = None,
    connect: Connect = None, zenoh_config: ZConfig = None, log_level: LogLevel = "warning",
    secure: Annotated[Path | None, typer.Option("--secure", help="a folder made by `agentnet secure init`: TLS with "
                                                "mutual authentication, user/password and per-agent access control",
                                                rich_help_panel="Zenoh")] = None,
    radio: Radio = None,
    record: Record = None,
    ros2: Ros2 = False,
    foxglove: Foxglove = None,
    link: dict | None = None,
    io: Io = "zenoh", ros_prefix: RosPrefix = "/robot_{id}", frame: Frame = "world", unit_m: UnitM = 1.0,
    input_timeout_ms: InputTimeout = 500.0, backend: Backend = None,
) -> None:
    """Run a scenario: the simulator plus its agent processes, links and timed faults, then the report.

    The launcher starts its own Zenoh router; the simulator and the agents are its clients. --listen
    ENDPOINT (e.g. tcp/127.0.0.1:7600) makes the router listen there too, so an outside Zenoh session can
    connect and watch agentnet/<team>/** live (see `agentnet monitor`); --connect makes it join another
    router or peer. No process is left behind, even on Ctrl-C. With --io ros2 the simulator stands in for the
    robots on ROS 2 and every agent takes its robot's topics (docs/ros2.md).
    """
    _logging(log_level)
    zopts = _zopts(connect, None, zenoh_config, None, None)
    ros = _ros(io, ros_prefix, frame, unit_m, input_timeout_ms, radio=radio)
    rep = _launch(scenario, model, zopts, list(listen or []), logs, traj is not None, log_level, secure, radio=radio,
                  bags=record, link=link, live=_live(ros2, foxglove), ros=ros, backend=backend)
    if traj is not None:
        import numpy as np

        first = rep["runs"][0] if "runs" in rep else rep
        np.savez_compressed(traj, **first.pop("traj"))
        for r in rep.get("runs", []):
            r.pop("traj", None)
        typer.echo(f"trajectory: {traj}", err=True)
    _print_report(rep)
    _write_json(json_path, rep)


@app.command()
def demo(
    model: Annotated[str, typer.Option("--model", help="model folder; if the default is not there yet, "
                                       "another one under models/ is used, with a note")] = "models/fov180-w2",
    out: Annotated[Path, typer.Option("--out", help="folder for demo.png and demo.json")] = Path("out/demo"),
    games: Annotated[int | None, typer.Option("--games", min=1, help="games per link condition (default: the "
                                              "demo scenario's 5); fewer for a quicker look")] = None,
    log_level: LogLevel = "warning",
    record: Record = None,
    ros2: Ros2 = False,
    foxglove: Foxglove = None,
) -> None:
    """The main job: the shipped model as 7 agent processes, clean links vs 30% drop.

    7 defenders vs 7 intruders on 5 seeded games, once on clean links and once with 30% of the messages
    dropped. Prints expert vs team captures and link statistics, and draws one game under both conditions
    (OUT/demo.png). Nothing to configure; about half a minute.
    """
    _logging(log_level)
    from agentnet.demo import DEMO_SCENARIO, find_model, picture, table
    from agentnet.model import ModelError

    try:
        path, note = find_model(model)
    except ModelError as e:
        _fail(str(e))
    if note:
        typer.echo(f"note: {note}", err=True)
    rep = _launch(DEMO_SCENARIO, str(path), _zopts(None, None, None, None, None), [], None, True, log_level,
                  games=games, bags=record, live=_live(ros2, foxglove))
    typer.echo(table(rep))
    import numpy as np

    out.mkdir(parents=True, exist_ok=True)
    for j, r in enumerate(rep["runs"]):
        np.savez_compressed(out / f"traj-{j}.npz", **r["traj"])
    try:
        typer.echo(f"picture: {picture(rep, out / 'demo.png')}")
    except ImportError as e:  # sim.plot belongs to the simulator; the trajectories are saved either way
        typer.echo(f"no picture ({e}); trajectories in {out}/traj-*.npz", err=True)
    for r in rep["runs"]:
        r.pop("traj")
    _write_json(out / "demo.json", rep)
    typer.echo(f"wall time {rep['wall_s']:.1f} s; agent logs: {rep['logs']}", err=True)


@app.command("compile")
def compile_(
    model: Annotated[Path, typer.Argument(help="a model folder with policy.pt2 (trainer export adds one)")],
    team_size: Annotated[str, typer.Option("--team-size", help="the team sizes to build for, a list N1,N2,... "
                                           "(a size beyond the model's buckets runs TorchScript)")],
) -> None:
    """Build MODEL's compiled psi and mu for this machine (AOTInductor), for teams of each --team-size.

    Once per model, torch version and CPU: the programs land in the cache (AGENTNET_CACHE, else
    ~/.cache/agentnet/compiled) and every command on the default backend (auto) uses them from then on;
    without them it runs TorchScript. Needs a C++ compiler (g++, c++ or clang++, or CXX). Each program takes
    1.5-4 minutes of one core on a 2-core VM; a program already built is only checked.
    """
    from agentnet.model import ModelError, load_model

    try:
        sizes = sorted({int(x) for x in team_size.split(",")})
        if not sizes or sizes[0] < 1:
            raise ValueError
    except ValueError:
        _fail(f"--team-size must be positive integers, e.g. 7 or 7,15; got {team_size!r}")
    try:
        m = load_model(model, backend="compiled")
    except ModelError as e:
        _fail(str(e))
    for n in sizes:
        t0 = time.monotonic()
        m.prepare(n)
        S = m.policy.bucket(n)
        what = "TorchScript (beyond every bucket)" if S is None else "psi, " + (f"mu_{S}" if S else "mu")
        typer.echo(f"teams of {n}: {what} ready for this machine ({time.monotonic() - t0:.0f} s)")


@app.command()
def replay(
    path: Annotated[Path, typer.Argument(help="a bag recorded with --record, or a folder of them (a sweep)")],
    game: Annotated[int, typer.Option("--game", min=0, help="which game to draw (0: the run's first)")] = 0,
    out: Annotated[Path, typer.Option("--out", help="picture to write")] = Path("out/replay.png"),
) -> None:
    """Rebuild a recorded run from its bag alone: print each game's captures and breaches, and draw one
    game as `agentnet demo` does (one panel per bag, side by side for a recorded sweep).

    e.g. agentnet launch scenarios/demo.toml --record out/demo-bag && agentnet replay out/demo-bag
    """
    from agentnet.replay import BagError, bags_in, picture, read_bag

    try:
        bags = [(b.name, read_bag(b)) for b in bags_in(path)]
    except BagError as e:
        _fail(str(e))
    for name, b in bags:
        typer.echo(f"{name}: team {b['team']}, {len(b['ticks'])} steps, {b['messages']} messages")
        typer.echo(f"{'game':>5} {'index':>6} {'captures':>9} {'breaches':>9} {'steps':>6} {'expert':>7}")
        for g in b["games"]:
            typer.echo(f"{g['game']:>5} {g['index']:>6} {g['captures']:>9} {g['breaches']:>9} {g['steps']:>6} "
                       f"{'-' if g['expert'] is None else g['expert']:>7}" + ("" if g["complete"] else "  cut short"))
    try:
        typer.echo(f"picture: {picture(bags, out, game)}")
    except BagError as e:
        _fail(str(e))


@app.command()
def plot(
    reports: Annotated[list[Path], typer.Argument(help="launch reports (--json) of sweep scenarios")],
    out: Annotated[Path, typer.Option("--out", help="picture to write")] = Path("out/sweep.png"),
    title: Annotated[str | None, typer.Option("--title")] = None,
) -> None:
    """Draw captures against the swept setting (e.g. drop rate), one line per report, with the expert on
    the same games and the measured vs configured drop rate.

    e.g. agentnet plot out/drop-plain.json out/drop-drop30.json --out out/drop-sweep.png
    """
    from agentnet.plotting import sweep_figure

    reps = []
    for p in reports:
        try:
            reps.append(json.loads(p.read_text()))
        except (OSError, ValueError) as e:
            _fail(f"{p}: cannot read a report ({e})")
    try:
        typer.echo(f"picture: {sweep_figure(reps, out, title)}")
    except (ValueError, KeyError) as e:
        _fail(str(e))


@app.command()
def router(
    listen: Listen = None, connect: Connect = None, zenoh_config: ZConfig = None,
    multicast: Multicast = False,
    parent_pid: Annotated[int | None, typer.Option("--parent-pid", help="exit when this parent process is gone")]
    = None,
    log_level: LogLevel = "warning",
) -> None:
    """A Zenoh router: agents, the simulator and monitors connect to it (--connect) and it forwards
    between them. Use one per site when the team spans machines; `agentnet launch` starts its own.
    Runs until SIGINT/SIGTERM."""
    import signal
    import time

    _logging(log_level)
    from agentnet.zconf import open_session

    if not listen and not (zenoh_config and _config_listens(zenoh_config)):
        listen = ["tcp/0.0.0.0:7447"]
    zopts = _zopts(connect, list(listen or []), zenoh_config, "router", multicast)
    done = []  # a flag, not an Event: Event.set() in a handler can deadlock with the main thread's wait()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.append(True))
    with open_session(zopts) as z:
        typer.echo(f"router {z.zid()} listening on {', '.join(zopts.listen) or 'the config file endpoints'}",
                   err=True)
        while not done:
            time.sleep(0.2)
            if parent_pid is not None and os.getppid() != parent_pid:  # its launcher is gone
                break
    logging.shutdown()
    os._exit(0)


def _config_listens(path: Path) -> bool:
    """Whether a zenoh config file sets listen endpoints of its own (a secured router's)."""
    import zenoh

    try:
        return json.loads(zenoh.Config.from_file(str(path)).get_json("listen/endpoints")) not in (None, [], {})
    except Exception:  # zenoh raises its own error type; a broken file fails later with zenoh's message
        return False


secure_app = typer.Typer(no_args_is_help=True, help="Secured teams: certificates, passwords, access control.")
app.add_typer(secure_app, name="secure")


@secure_app.command("init")
def secure_init(
    folder: Annotated[Path, typer.Argument(help="new folder for the CA, keys, certificates and configs")],
    team: Annotated[str, typer.Option("--team", help="the team's name: the access rules name its keys")],
    agents: Annotated[int, typer.Option("--agents", help="number of agents (ids 0..N-1)")],
    router: Annotated[str, typer.Option("--router", help="the router's endpoint, as clients reach it")]
    = "tls/127.0.0.1:7447",
    host: Annotated[list[str] | None, typer.Option("--host", help="another name or address of the router's "
                                                   "machine, for its certificate (repeatable)")] = None,
) -> None:
    """Write a CA, one certificate, key and password per role, and one Zenoh config per role:
    router.json5, simulator.json5, agent-<i>.json5 and monitor.json5 (read-only).

    Use them with `agentnet launch --secure FOLDER`, or by hand with `--zenoh-config FOLDER/<role>.json5`
    on `agentnet router/run/sim/monitor` (docs/runtime.md, "Secured teams").
    """
    from agentnet import secure

    try:
        m = secure.init(folder, team, agents, router, list(host or []))
    except ValueError as e:
        _fail(str(e))
    typer.echo(f"team {m['team']}: {len(m['roles'])} roles in {folder.resolve()}; the router at {m['router']} "
               f"(certificate names {', '.join(m['router_names'])})")
    typer.echo("keys and passwords are in that folder: give each machine only ca.pem and its own role's files")


@app.command()
def monitor(
    team: Annotated[str, typer.Option("--team", help="team to watch (the launcher prints it)")] = "default",
    kinds: Annotated[str, typer.Option("--keys", help="comma list of obs, msg, act, ctl, alive")]
    = "obs,msg,act,ctl,alive",
    duration: Annotated[float | None, typer.Option("--duration", help="stop after this many seconds")] = None,
    count: Annotated[int | None, typer.Option("--count", help="stop after this many lines")] = None,
    connect: Connect = None, listen: Listen = None, zenoh_config: ZConfig = None, zenoh_mode: ZMode = None,
    multicast: Multicast = None,
) -> None:
    """Print a team's live traffic: observations, messages, actions, ctl and joins/leaves.

    To watch a launch: `agentnet launch scenarios/demo.toml --listen tcp/127.0.0.1:7600` in one shell,
    `agentnet monitor --team demo-<pid> --connect tcp/127.0.0.1:7600` in another.
    """
    from agentnet.monitor import KINDS, watch
    from agentnet.wire import check_team
    from agentnet.zconf import open_session

    want = [k.strip() for k in kinds.split(",") if k.strip()]
    bad = [k for k in want if k not in KINDS]
    if bad:
        _fail(f"--keys: unknown {', '.join(bad)} (use {', '.join(KINDS)})")
    try:
        check_team(team)
    except ValueError as e:
        _fail(str(e))
    zopts = _zopts(connect, listen, zenoh_config, zenoh_mode, multicast)
    with open_session(zopts) as z:
        try:
            watch(z, team, want, duration, count, out=typer.echo)
        except KeyboardInterrupt:
            pass


def main() -> None:
    app()


if __name__ == "__main__":
    main()
