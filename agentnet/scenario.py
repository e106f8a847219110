"""Scenario files (TOML): what `agentnet launch` runs. The schema is in docs/runtime.md.

`load(path)` reads and checks a file; every bad value raises ScenarioError naming the field, before
anything starts. Paths in a scenario (model) are taken relative to the working directory, then to
the scenario file's folder, then to that folder's parent (the repository, for scenarios/*.toml).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from agentnet import wire
from agentnet.link import LinkSpec, check_rules
from agentnet.settings import PLAY_FIELDS, Play, problems, types
from sim.radio import RadioSpec
from sim.radio import parse as radio_parse

FAULT_KINDS = ("kill", "restart", "add", "partition", "heal", "link")
LINK_FIELDS = tuple(LinkSpec().to_dict())


class ScenarioError(ValueError):
    """A scenario file that cannot run; the message names the file and the field."""


@dataclass
class Fault:
    kind: str
    game: int = 0
    step: int = 0
    agent: int | None = None  # kill, restart, add: the process that hosts this agent ...
    process: int | None = None  # ... or this process (an index into Scenario.processes); resolved at parse
    groups: list[list[int]] | None = None  # partition
    link: dict | None = None  # link: new default link settings (fields of [link])
    wait: bool = True  # restart/add: pause the game until the agent is up (lockstep reproducibility)

    def to_dict(self) -> dict:
        d = {"kind": self.kind, "game": self.game, "step": self.step}
        for k in ("agent", "process", "groups", "link"):
            if getattr(self, k) is not None:
                d[k] = getattr(self, k)
        if self.kind in ("restart", "add"):
            d["wait"] = self.wait
        return d


@dataclass(kw_only=True)
class Scenario(Play):
    """A launch: the simulator's settings (Play: the top-level fields of agentnet.settings), the model and the
    agent processes, links, faults and an optional sweep."""

    name: str
    model: Path
    team: str | None = None  # default: <name>-<pid>, unique per launch
    agents: list[int] = field(default_factory=list)  # started at launch (default 0..n-1)
    processes: list[list[int]] = field(default_factory=list)  # the agent ids each process hosts, every id once
    link: LinkSpec = field(default_factory=LinkSpec)
    links: list[dict] = field(default_factory=list)
    faults: list[Fault] = field(default_factory=list)
    radio: RadioSpec | None = None  # [radio]: the agents' radio (sim.radio); None: every teammate in reach
    sweep_field: str | None = None  # a [link] field, or "radio", swept over sweep_values, one run per value
    sweep_values: list = field(default_factory=list)
    description: str = ""
    source: str | None = None

    def points(self) -> list[tuple[str | None, object, LinkSpec, RadioSpec | None]]:
        """(field, value, link, radio) for each run: one per sweep value, or the single run."""
        if not self.sweep_field:
            return [(None, None, self.link, self.radio)]
        if self.sweep_field == "radio":
            return [("radio", v, self.link, _radio(v, "sweep.radio")) for v in self.sweep_values]
        return [(self.sweep_field, v, replace(self.link, **{self.sweep_field: v}), self.radio)
                for v in self.sweep_values]

    def to_dict(self) -> dict:
        return {"name": self.name, "source": self.source, "model": str(self.model),
                **{k: getattr(self, k) for k in PLAY_FIELDS}, "agents": self.agents, "processes": self.processes,
                "link": self.link.to_dict(), "links": self.links, "faults": [f.to_dict() for f in self.faults],
                "radio": self.radio.to_dict() if self.radio else None,
                "sweep": {self.sweep_field: self.sweep_values} if self.sweep_field else None}


# The top-level fields: the simulator's settings (agentnet.settings.Play), then the launch's own.
TOP = {"name": str, "description": str, "model": str, **types(), "team": str, "agents": (int, list),
       "agents_per_process": int, "processes": list, "link": dict, "links": list, "faults": list, "sweep": dict,
       "radio": (dict, str)}


def _radio(v, where: str) -> RadioSpec:
    """A radio as a scenario writes it: a table ({model = "disc", range = 0.7}) or the command line's
    spelling ("disc:0.7")."""
    if isinstance(v, str):
        return radio_parse(v, where)
    return RadioSpec.from_dict(v, where)
FAULT_KEYS = {"kind": str, "game": int, "step": int, "agent": int, "process": int, "groups": list, "link": dict,
              "wait": bool}
PROCESS_FAULTS = ("kill", "restart", "add")


def _type(where: str, v, t) -> None:
    ts = t if isinstance(t, tuple) else (t,)
    if isinstance(v, bool) and bool not in ts:
        ok = False
    else:
        ok = isinstance(v, ts)
    if not ok:
        names = " or ".join({int: "an integer", float: "a number", str: "a string", list: "a list", dict: "a table",
                             bool: "true/false"}[x] for x in ts)
        raise ScenarioError(f"{where} must be {names}, got {v!r}")


def _resolve_model(model: str, base: Path | None) -> Path:
    p = Path(model)
    if p.is_absolute() or base is None:
        return p
    for root in (Path.cwd(), base, base.parent):
        if (root / p).exists():
            return root / p
    return p


def parse(data: dict, where: str = "scenario", base: Path | None = None, model: str | None = None) -> Scenario:
    """Check a scenario table (from TOML) and build the Scenario; errors start with `where` (the file).
    `model` overrides the file's."""
    def err(msg: str):
        raise ScenarioError(f"{where}: {msg}")

    try:
        for k, v in data.items():
            if k not in TOP:
                err(f"unknown field {k!r} (known: {', '.join(TOP)})")
            try:
                _type(k, v, TOP[k])
            except ScenarioError as e:
                err(str(e))
        if model is not None:
            data = {**data, "model": model}
        for k in ("model", "n"):
            if k not in data:
                err(f"missing field {k!r}")
        bad = problems(data)
        if bad:
            err("; ".join(bad))
        n = data["n"]
        if "team" in data:
            try:
                wire.check_team(data["team"])
            except ValueError as e:
                err(f"team: {e}")
        agents = data.get("agents", n)
        if isinstance(agents, int):
            if not 0 <= agents <= n:
                err(f"agents must be in 0..n={n}, got {agents}")
            agents = list(range(agents))
        elif not all(isinstance(i, int) and not isinstance(i, bool) and 0 <= i < n for i in agents) \
                or len(set(agents)) != len(agents):
            err(f"agents must be distinct ids in 0..{n - 1}, got {agents}")
        try:
            link = LinkSpec.from_dict(data.get("link", {}), "link")
            links = check_rules(data.get("links", []), "links")
            radio = _radio(data["radio"], "radio") if "radio" in data else None
        except ValueError as e:
            err(str(e))
        for j, r in enumerate(links):
            for k in ("from", "to"):
                if any(i >= n for i in r.get(k, [])):
                    err(f"links[{j}].{k} holds ids outside 0..{n - 1}")
        processes = _processes(data, n, agents, err)
        games = data.get("games", 1)
        faults = [_fault(f, j, n, games, processes, err) for j, f in enumerate(data.get("faults", []))]
        _check_order(faults, processes, agents, err)
        sweep_field, sweep_values = None, []
        if "sweep" in data:
            sw = data["sweep"]
            if len(sw) != 1:
                err(f"sweep must have exactly one field (radio, or one of {', '.join(LINK_FIELDS)}), got {list(sw)}")
            (sweep_field, sweep_values), = sw.items()
            if sweep_field not in LINK_FIELDS + ("radio",):
                err(f"sweep.{sweep_field} is not a link setting or radio (one of radio, {', '.join(LINK_FIELDS)})")
            if not isinstance(sweep_values, list) or not sweep_values:
                err(f"sweep.{sweep_field} must be a non-empty list")
            for j, v in enumerate(sweep_values):
                try:
                    if sweep_field == "radio":
                        if not isinstance(v, (str, dict)):
                            raise ValueError(f"sweep.radio[{j}] must be a radio such as \"disc:0.7\" or a table")
                        _radio(v, f"sweep.radio[{j}]")
                    else:
                        replace(link, **{sweep_field: v}).validate(f"sweep.{sweep_field}[{j}]")
                except ValueError as e:
                    err(str(e).replace(f".{sweep_field}[{j}].{sweep_field}", f".{sweep_field}[{j}]"))
            if faults:
                err("faults cannot be combined with a sweep (each sweep point reuses the same agent processes)")
    except ScenarioError:
        raise
    except (TypeError, ValueError) as e:  # anything not caught above still names the file
        err(str(e))
    return Scenario(
        **{k: data[k] for k in PLAY_FIELDS if k in data}, name=data.get("name", Path(where).stem),
        model=_resolve_model(data["model"], base), team=data.get("team"), agents=agents, processes=processes,
        link=link, links=links, faults=faults, radio=radio, sweep_field=sweep_field, sweep_values=sweep_values,
        description=data.get("description", ""),
    )


def _fault(f, j: int, n: int, games: int, processes: list[list[int]], err) -> Fault:
    w = f"faults[{j}]"
    if not isinstance(f, dict):
        err(f"{w} must be a table")
    for k, v in f.items():
        if k not in FAULT_KEYS:
            err(f"{w}: unknown field {k!r} (known: {', '.join(FAULT_KEYS)})")
        try:
            _type(f"{w}.{k}", v, FAULT_KEYS[k])
        except ScenarioError as e:
            err(str(e))
    kind = f.get("kind")
    if kind not in FAULT_KINDS:
        err(f"{w}.kind must be one of {', '.join(FAULT_KINDS)}, got {kind!r}")
    if not 0 <= f.get("game", 0) < games:
        err(f"{w}.game must be in 0..games-1 = {games - 1}, got {f.get('game')}")
    if f.get("step", 0) < 0:
        err(f"{w}.step must be >= 0, got {f.get('step')}")
    need = {"partition": "groups", "link": "link"}.get(kind)
    if kind in PROCESS_FAULTS:
        named = [k for k in ("agent", "process") if k in f]
        if len(named) != 1:
            err(f"{w}: a {kind} fault needs 'agent' or 'process' (one of them)")
        need = named[0]
    if need and need not in f:
        err(f"{w}: a {kind} fault needs '{need}'")
    extra = [k for k in ("agent", "process", "groups", "link") if k in f and k != need]
    if extra:
        err(f"{w}: a {kind} fault takes no {', '.join(repr(k) for k in extra)}")
    if "agent" in f and not 0 <= f["agent"] < n:
        err(f"{w}.agent must be in 0..{n - 1}, got {f['agent']}")
    if "process" in f and not 0 <= f["process"] < len(processes):
        err(f"{w}.process must be in 0..{len(processes) - 1} (an index into processes), got {f['process']}")
    proc = f.get("process")
    if "agent" in f:
        proc = next(k for k, grp in enumerate(processes) if f["agent"] in grp)
    if "groups" in f:
        g = f["groups"]
        flat = [i for grp in g if isinstance(grp, list) for i in grp]
        if len(g) < 2 or not all(isinstance(grp, list) and grp for grp in g) \
                or not all(isinstance(i, int) and not isinstance(i, bool) and 0 <= i < n for i in flat) \
                or len(set(flat)) != len(flat):
            err(f"{w}.groups must be two or more disjoint, non-empty lists of ids in 0..{n - 1}")
    if "link" in f:
        try:
            LinkSpec.from_dict(f["link"], f"{w}.link")
        except ValueError as e:
            err(str(e))
    return Fault(kind, f.get("game", 0), f.get("step", 0), f.get("agent"), proc, f.get("groups"), f.get("link"),
                 f.get("wait", True))


def _processes(data: dict, n: int, agents: list[int], err) -> list[list[int]]:
    """The agent ids each process hosts. `processes = [[0, 1, 2], [3, 4]]` lists them; `agents_per_process = k`
    puts the agents started at launch k to a process, in id order. Either way every other id (never started,
    or added later) runs in a process of its own, and a process is started, killed, restarted or added whole."""
    if "processes" in data and "agents_per_process" in data:
        err("give processes or agents_per_process, not both")
    started = sorted(agents)
    if "processes" in data:
        groups = data["processes"]
        flat = [i for g in groups if isinstance(g, list) for i in g]
        if not all(isinstance(g, list) and g for g in groups) \
                or not all(isinstance(i, int) and not isinstance(i, bool) and 0 <= i < n for i in flat) \
                or len(set(flat)) != len(flat):
            err(f"processes must be disjoint, non-empty lists of agent ids in 0..{n - 1}, got {groups}")
        on = set(started)
        for k, g in enumerate(groups):
            if 0 < len(on & set(g)) < len(g):
                err(f"processes[{k}] = {g} mixes agents started at launch with agents that are not "
                    f"(agents = {started}): a process starts whole")
        groups = [sorted(g) for g in groups]
    else:
        k = data.get("agents_per_process", 1)
        if k < 1:
            err(f"agents_per_process must be >= 1, got {k}")
        groups = [started[i:i + k] for i in range(0, len(started), k)]
    listed = {i for g in groups for i in g}
    return groups + [[i] for i in range(n) if i not in listed]


def _check_order(faults: list[Fault], processes: list[list[int]], started: list[int], err) -> None:
    """Process faults must make sense in time order: kill a running process, restart a killed one, add one
    never started."""
    running = {k for k, g in enumerate(processes) if g[0] in started}
    ever = set(running)
    for j, f in sorted(enumerate(faults), key=lambda jf: (jf[1].game, jf[1].step, jf[0])):
        if f.kind not in PROCESS_FAULTS:
            continue
        k = f.process
        who = f"agent {f.agent}" if f.agent is not None else f"process {k}"
        w = f"faults[{j}] ({f.kind} {who} at game {f.game} step {f.step})"
        if f.kind == "kill":
            if k not in running:
                err(f"{w}: that process is not running then")
            running.discard(k)
        elif f.kind == "restart":
            if k not in ever or k in running:
                err(f"{w}: only a killed process can be restarted (use 'add' for a new one)")
            running.add(k)
        elif f.kind == "add":
            if k in ever:
                err(f"{w}: that process was already started (use 'restart' after a kill)")
            running.add(k)
            ever.add(k)


def load(path: str | Path, model: str | None = None) -> Scenario:
    """Read and check a scenario file."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"scenario file {path} does not exist")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{path}: not valid TOML: {e}") from None
    sc = parse(data, str(path), path.resolve().parent, model)
    sc.source = str(path)
    return sc


def partition_rules(groups: list[list[int]]) -> list[dict]:
    """Link rules for a partition: drop 1.0 between every two groups."""
    return [{"from": a, "to": b, "drop": 1.0} for a in groups for b in groups if a is not b]
