"""`trainer`: train, evaluate and plot learned communication policies."""

from __future__ import annotations

import dataclasses
import inspect
import shlex
import sys
import typing
from pathlib import Path

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Learn what to communicate: imitate the matching expert, export psi/mu, evaluate.")


def _fail(msg: str) -> None:
    typer.secho(f"error: {msg}", fg="red", err=True)
    raise typer.Exit(2)


TRAIN_HELP = (
    "Train psi/mu on expert-labelled states and export them to OUT.\n\n"
    "Every default is the shipped recipe (scripts/train_shipped.sh): `trainer train --fov 360 --width 1 --out "
    "runs/x` trains what models/fov360-w1 ships (arch scan with two bidirectional GRU layers, bearing loss 1.0, "
    "2 DAgger rounds, seed 1, 6,800 steps, a probe every 3,400).\n\n"
    "The paper's Deep-Sets network, as models/fov360-w1-deepsets was trained: `--arch deepsets --bearing-loss 0 "
    "--dagger 6 --iters 20000 --probe-every 5000`.")


class TrainCommand:
    """The `train` command: one option per TrainConfig field, with the default and help text declared
    there, then the run's own options. Its signature is built when typer asks for it, so importing this
    module does not import torch."""

    __name__ = "train"
    __annotations__: dict = {}  # typer reads the types from the signature

    @property
    def __signature__(self) -> inspect.Signature:
        from trainer.train import TrainConfig

        types = typing.get_type_hints(TrainConfig)

        def opt(name: str, kind: type, default, help: str) -> inspect.Parameter:
            return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=kind,
                                     default=typer.Option(default, help=help))

        return inspect.Signature(
            [opt(f.name, types[f.name], f.default, f.metadata["help"]) for f in dataclasses.fields(TrainConfig)]
            + [opt("out", Path, Path("runs/model"), "Output folder: checkpoint, log, then psi.pt/mu.pt/manifest."),
               opt("resume", bool, True, "Resume from OUT/ckpt.pt if present."),
               opt("minutes", float, None, "Stop (checkpointed and exported) after this many minutes; rerun "
                   "to resume."),
               opt("progress", bool, True, "Show a progress bar.")])

    def __call__(self, out: Path, resume: bool, minutes: float | None, progress: bool, **settings) -> None:
        from trainer.train import TrainConfig
        from trainer.train import train as run

        cmd = "trainer " + shlex.join(sys.argv[1:])
        try:
            run(TrainConfig(**settings), out, resume=resume, minutes=minutes, command=cmd, show_progress=progress)
        except ValueError as e:
            _fail(str(e))


app.command("train", help=TRAIN_HELP)(TrainCommand())


@app.command("eval")
def eval_(
    model: str = typer.Option(..., help="A model folder, or expert | greedy | engineered | flood (engineered, "
                              "relaying every angle it knows, one hop per step)."),
    fov: int = typer.Option(None, help="Field of view (defaults to the model's; 360 for baselines)."),
    sizes: str = typer.Option("1-15", help="Team sizes n (n vs n): a range 1-15 or a list 3,6,9."),
    games: int = typer.Option(200, help="Games per size."),
    seed: int = typer.Option(2026, help="Seed of the games (pick one you did not train on)."),
    drop: float = typer.Option(0.0, help="Probability that a teammate's message is lost, per receiver."),
    loss: str = typer.Option("independent", help="Loss model: independent, or gilbert (bursts of losses)."),
    burst: float = typer.Option(1.0, help="gilbert: mean length of a loss burst, in messages."),
    latency_ms: float = typer.Option(0.0, "--latency-ms", help="Message delay, ms (counted in ticks of --tick-ms)."),
    jitter_ms: float = typer.Option(0.0, "--jitter-ms", help="The delay is uniform in latency +- jitter, ms."),
    tick_ms: float = typer.Option(20.0, "--tick-ms", help="How long one step stands for, ms: a message delayed "
                                  "by L ms is read at the first step at or after L (50 Hz: 20)."),
    max_age: int = typer.Option(0, "--max-age", help="The oldest teammate message an agent reads, in steps "
                                "(its freshest one that has arrived)."),
    radio: str = typer.Option("", help="A radio between teammates (sim.radio): disc:R (delivered within chord "
                              "distance R, e.g. disc:0.7), disc:LO-HI (a range per game), or "
                              "pathloss[:name=value,...]. Empty: every teammate in range."),
    json_path: Path = typer.Option(None, "--json", help="Write the results JSON here."),
    plot: Path = typer.Option(None, help="Write a captures-vs-size plot here."),
    threads: int = typer.Option(1, help="Torch threads. The calls are small: one thread is fastest, and "
                                "more than the free cores makes them spin."),
    jobs: int = typer.Option(1, help="Worker processes, each playing every JOBS-th game (one thread each): "
                             "the same games, game for game, in less time on several cores."),
):
    """Closed-loop games to the end, the policy and the expert on the same seeded games.

    Message loss and delay are drawn by the project's one link model (sim.link), seeded by --seed as
    `agentnet sim` seeds its links, so a lockstep run with the same --drop/--loss/--burst plays these very
    games. With --latency-ms, --jitter-ms or --max-age, each agent reads the freshest message of each
    teammate that has arrived, up to --max-age steps old (docs/training.md)."""
    import torch

    torch.set_num_threads(max(1, threads))
    from rich.console import Console
    from rich.progress import track
    from rich.table import Table

    from sim.link import LinkSpec
    from sim.radio import parse as radio_parse
    from trainer.evaluate import BASELINES, baseline_policy, evaluate, parse_sizes, team_policy

    try:
        sz = parse_sizes(sizes)
        if games < 1:
            raise ValueError(f"--games must be >= 1, got {games}")
        link = LinkSpec(drop=drop, loss=loss, burst=burst, latency_ms=latency_ms,
                        jitter_ms=jitter_ms).validate("--link")
        if not tick_ms > 0:
            raise ValueError(f"--tick-ms must be > 0, got {tick_ms}")
        if max_age < 0:
            raise ValueError(f"--max-age must be >= 0, got {max_age}")
        stale = bool(latency_ms or jitter_ms or max_age)
        if stale and model in ("engineered", "flood"):
            raise ValueError(f"--latency-ms, --jitter-ms and --max-age are played by learned models; {model} "
                             "reads each step's own angles")
        radio_spec = radio_parse(radio) if radio else None
        if fov is not None and fov not in (360, 180):
            raise ValueError(f"--fov must be 360 or 180, got {fov}")
        if jobs < 1:
            raise ValueError(f"--jobs must be >= 1, got {jobs}")
        if model in BASELINES:
            width, comm = None, None
            f = fov or 360
            policy = baseline_policy(model)
            w = 1
        else:
            from agentnet.model import load_model

            m = load_model(model)
            f = fov or m.fov
            width, comm = m.width, m.manifest.get("comm_dropout")
            w = max(m.width, 1)
            policy = team_policy(m.psi, m.mu, m.relay, w)
    except ValueError as e:
        _fail(str(e))
    rows = []
    pool = None
    if jobs > 1:  # spawned, so a worker starts clean of this process's torch threads
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"))
        policy = model
    try:
        for n in track(sz, description=f"eval {model}"):
            rows += evaluate(policy, f, [n], games, seed, link=link, radio=radio_spec, width=w, pool=pool, jobs=jobs,
                             tick_ms=tick_ms if stale else None, max_age=max_age)
    finally:
        if pool is not None:
            pool.shutdown()
    res = {"model": model, "fov": f, "width": width, "comm_dropout": comm, "drop": drop, "seed": seed,
           "link": link.to_dict(), "radio": radio_spec.to_dict() if radio_spec else None,
           "tick_ms": tick_ms if stale else None, "max_age": max_age, "results": rows}
    where = f", radio {radio_spec.label()}" if radio_spec else ""
    if stale:
        where += f", latency {latency_ms:g}+-{jitter_ms:g} ms at {tick_ms:g} ms ticks, max age {max_age}"
    t = Table("n", "expert", "policy", "ratio",
              title=f"{model} (fov {f}, drop {drop}{where}, seed {seed}, {games} games)")
    for r in rows:
        ratio = "-" if r["ratio"] is None else f"{r['ratio']:.3f}"  # None: the expert captured nothing (sim.report)
        t.add_row(str(r["n"]), f"{r['expert_captures']:.2f}", f"{r['policy_captures']:.2f}", ratio)
    Console().print(t)
    if json_path:
        from sim.report import write_results

        write_results(json_path, res)
    if plot:
        from trainer.figures import plot_sizes

        plot_sizes([res], plot)


@app.command()
def figures(
    out: Path = typer.Option(Path("docs/figures"), help="Folder for the figures."),
    results: Path = typer.Option(Path("results/docs"), help="Folder of eval results JSON (from trainer eval --json)."),
    models: Path = typer.Option(Path("models"), help="Folder of exported models (for the message and action maps)."),
):
    """The paper's figures, from real eval results and models."""
    from trainer.figures import make_all

    try:
        for p in make_all(results, models, out):
            typer.echo(f"wrote {p}")
    except (ValueError, FileNotFoundError) as e:
        _fail(str(e))


if __name__ == "__main__":
    app()
