"""Settings declared once (sim.settings): their rules, the options generated from them, and max_age's "auto".

A setting's default, help and limits live on its field (sim.link.LinkSpec, sim.ticks.Ticks, agentnet.settings.Play,
trainer.settings.EvalConfig, trainer.train.TrainConfig); every command's options are generated from them, and a
max_age left unset reads the link's worst-case delay, the same in `trainer eval` and in a lockstep launch.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields

import pytest
import typer
from typer.testing import CliRunner

from agentnet.cli import app as agentnet_app
from agentnet.settings import Play, played_age
from sim.link import LinkSpec
from sim.settings import declared, describe, like, option, problems
from sim.ticks import Ticks
from trainer.cli import app as trainer_app
from trainer.settings import EvalConfig
from trainer.train import TrainConfig, latency_range


@dataclass
class Demo:
    kind: str = option("a", "which", choices=("a", "b"))
    p: float = option(0.5, "a probability", min=0.0, max=1.0)
    n: int = option(1, "a count", min=1, unit=" things")
    t: float = option(1.0, "a time", gt=0)
    auto: int | None = option(None, "left to its caller", min=0)


def test_one_rule_for_every_declared_setting():
    assert problems(Demo()) == []
    bad = Demo(kind="c", p=1.5, n=0, t=0.0, auto=-1)
    assert problems(bad, name=lambda f: f"--{f}") == [
        "--kind must be one of a, b, got 'c'", "--p must be in [0, 1], got 1.5", "--n must be >= 1 things, got 0",
        "--t must be > 0, got 0.0", "--auto must be >= 0, got -1"]
    assert problems({"p": True, "t": float("nan")}, Demo) == ["p must be a number, got True",
                                                              "t must be a number, got nan"]
    assert problems({"n": 5}, Demo) == []  # a mapping is checked on the settings it holds
    assert describe(declared(Demo, "p")) == "a probability (0..1)"
    assert describe(declared(Demo, "kind")) == "which (one of: a, b)"
    again = like(declared(Demo, "n"), help="another count")  # another config's field: the same rule
    assert again.metadata == {"help": "another count", "min": 1, "unit": " things"} and again.default == 1
    with pytest.raises(TypeError, match="unknown rule"):
        option(0, "x", maxi=3)


def test_link_limits_are_declared_on_linkspec_and_read_everywhere():
    with pytest.raises(ValueError, match=r"link\.latency_ms must be in \[0, 60000\] ms, got 70000"):
        LinkSpec(latency_ms=70000).validate()
    with pytest.raises(ValueError, match=r"link\.burst must be >= 1 messages"):
        LinkSpec(burst=0.5).validate()
    top = declared(LinkSpec, "latency_ms").metadata["max"]
    assert latency_range(f"0-{top:g}") == (0.0, top)  # training's --latency-ms range: the link's limit
    with pytest.raises(ValueError, match="60000"):
        latency_range(f"0-{top + 1:g}")
    jit = declared(TrainConfig, "jitter_ms").metadata
    assert (jit["min"], jit["max"]) == (0.0, top)
    for cls in (Play, EvalConfig, TrainConfig):
        assert declared(cls, "tick_ms").default == declared(Ticks, "tick_ms").default


def _options(app: typer.Typer, name: str) -> dict:
    """The options of command `name`, as typer builds them: name -> option (opts, help, default, required)."""
    cmd = typer.main.get_command(app).commands[name]
    return {p.name: p for p in cmd.params if p.param_type_name == "option"}


@pytest.mark.parametrize("app,name", [(agentnet_app, "run"), (agentnet_app, "sim"), (agentnet_app, "launch"),
                                      (trainer_app, "eval")])
def test_every_link_option_comes_from_linkspec(app, name):
    opts = _options(app, name)
    for f in fields(LinkSpec):
        o = opts[f.name]
        assert o.opts == ["--" + f.name.replace("_", "-")]
        assert o.help.startswith(f.metadata["help"])  # its help, and its rule after it
        # launch: unset means the scenario's own [link]
        assert o.default == (None if name == "launch" else f.default), (name, f.name)


def test_eval_and_sim_take_their_other_settings_from_declarations():
    ev = _options(trainer_app, "eval")
    for f in fields(EvalConfig):
        assert f.name in ev and ev[f.name].help.startswith(f.metadata["help"])
    assert ev["model"].required and ev["max_age"].default is None and ev["games"].default == 200
    sim = _options(agentnet_app, "sim")
    for name in ("fov", "max_age", "tick_ms", "games", "seed"):
        assert sim[name].default == declared(Play, name).default, name
    assert sim["fov"].default is None  # the agents' models', not a fixed 360


def test_auto_max_age_is_the_ticks_of_the_worst_case_delay():
    assert LinkSpec().reach_ticks(20.0) == 0
    assert LinkSpec(latency_ms=60, jitter_ms=10).reach_ticks(20.0) == 4  # 70 ms: read at the 4th tick
    assert LinkSpec(latency_ms=40).reach_ticks(20.0) == 2
    assert LinkSpec(latency_ms=40, reorder=0.1, reorder_ms=30).reach_ticks(20.0) == 4  # a held-back copy too
    assert LinkSpec(latency_ms=40, reorder_ms=30).reach_ticks(20.0) == 2  # reorder_ms counts only with reorder
    assert LinkSpec(latency_ms=60).read_age(None, 20.0) == 3 and LinkSpec(latency_ms=60).read_age(0, 20.0) == 0
    play = Play(n=3)
    assert play.max_age is None  # auto is the default
    assert played_age(play, {"latency_ms": 50.0}, []) == 3
    rules = [{"to": [1], "latency_ms": 100.0}, {"from": [2], "drop": 0.5}]
    assert played_age(play, {"latency_ms": 50.0}, rules) == 5  # the slowest link
    assert played_age(Play(n=3, mode="realtime", rate_hz=100.0), {"latency_ms": 50.0}, []) == 5  # 10 ms ticks
    assert played_age(Play(n=3, max_age=1), {"latency_ms": 50.0}, rules) == 1  # as given


def test_eval_without_max_age_reads_the_delayed_messages(tiny_model, tmp_path):
    """`trainer eval --latency-ms 40 --jitter-ms 30` plays max_age 4 (70 ms at 20 ms ticks), says so in its results,
    and plays the games of an explicit --max-age 4; --max-age 0 is still there to ask for."""
    from agentnet.model import load_model
    from sim.rollout import rollout
    from trainer.evaluate import team_policy

    n, games, seed = 4, 3, 2
    args = ["eval", "--model", str(tiny_model), "--sizes", str(n), "--games", str(games), "--seed", str(seed),
            "--latency-ms", "40", "--jitter-ms", "30"]
    out = {}
    for name, extra in (("auto", []), ("zero", ["--max-age", "0"])):
        r = CliRunner().invoke(trainer_app, [*args, *extra, "--json", str(tmp_path / f"{name}.json")])
        assert r.exit_code == 0, r.output
        out[name] = json.loads((tmp_path / f"{name}.json").read_text())
    assert out["auto"]["max_age"] == 4 and out["zero"]["max_age"] == 0
    m = load_model(tiny_model)
    spec = LinkSpec(latency_ms=40.0, jitter_ms=30.0)
    for name, age in (("auto", 4), ("zero", 0)):
        ref = rollout(n, seed, indices=range(games), policy=team_policy(m.psi, m.mu), fov=m.fov, link=spec,
                      tick_ms=20.0, max_age=age)
        assert [g["policy"] for g in out[name]["results"][0]["per_game"]] == ref.captures.tolist(), name


def test_a_launch_without_max_age_plays_trainer_evals_games_without_it(tiny_model, team, tmp_path):
    """The runtime resolves "auto" as trainer eval does: a lockstep launch with a latency and no max_age plays,
    game for game and step for step, the games `trainer eval` plays with the same link and no --max-age."""
    import numpy as np

    from agentnet.launcher import launch
    from agentnet.model import load_model
    from agentnet.scenario import parse
    from sim.rollout import rollout
    from trainer.evaluate import team_policy

    n, games, seed = 4, 2, 5
    link = {"latency_ms": 50.0, "jitter_ms": 20.0}
    run = launch(parse({"model": str(tiny_model), "team": team, "n": n, "games": games, "seed": seed, "link": link,
                        "agents_per_process": 2}, f"{team}.toml"), record=True)
    m = load_model(tiny_model)
    age = LinkSpec(**link).read_age(None, 20.0)
    assert age == 4 and run["max_age"] == age and run["tick_ms"] == 20.0  # the report says what was played
    ref = rollout(n, seed, indices=range(games), policy=team_policy(m.psi, m.mu), fov=m.fov, record=True,
                  link=LinkSpec(**link), tick_ms=20.0, max_age=age)
    np.testing.assert_array_equal(run["traj"]["phi"], ref.traj["phi"])
    r = CliRunner().invoke(trainer_app, ["eval", "--model", str(tiny_model), "--sizes", str(n),
                                                       "--games", str(games), "--seed", str(seed), "--latency-ms", "50",
                                                       "--jitter-ms", "20", "--json", str(tmp_path / "e.json")])
    assert r.exit_code == 0, r.output
    res = json.loads((tmp_path / "e.json").read_text())
    assert [g["policy"] for g in res["results"][0]["per_game"]] == [g["policy"] for g in run["results"][0]["per_game"]]


def test_launch_link_options_replace_the_scenarios_fields_or_say_why_not(tiny_model):
    """`agentnet launch --drop P` replaces [link].drop; a value outside LinkSpec's rule, or a field the scenario
    sweeps, is refused before anything starts."""
    sweep = "scenarios/drop-sweep.toml"
    r = CliRunner().invoke(agentnet_app, ["launch", sweep, "--model", str(tiny_model), "--drop", "0.1"])
    assert r.exit_code == 2 and "--drop: scenarios/drop-sweep.toml sweeps drop" in r.output
    r = CliRunner().invoke(agentnet_app, ["launch", sweep, "--model", str(tiny_model), "--burst", "0.5"])
    assert r.exit_code == 2 and "--burst must be >= 1 messages, got 0.5" in r.output


def test_eval_checks_are_the_declared_rules():
    r = CliRunner().invoke(trainer_app, ["eval", "--model", "expert", "--games", "0", "--fov", "90", "--drop", "2"])
    assert r.exit_code == 2
    assert "--drop must be in [0, 1], got 2.0" in r.output
    r = CliRunner().invoke(trainer_app, ["eval", "--model", "expert", "--games", "0", "--fov", "90"])
    assert r.exit_code == 2
    assert "--games must be >= 1, got 0" in r.output and "--fov must be one of 360, 180, got 90" in r.output
