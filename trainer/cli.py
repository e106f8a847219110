"""`trainer`: train, evaluate and plot learned communication policies."""

from __future__ import annotations

import inspect
import json
import re
import shlex
import sys
from pathlib import Path
from typing import Annotated

import typer

from agentnet.options import options, params
from sim.link import LinkSpec
from sim.settings import flag
from trainer.settings import EvalConfig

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

        def opt(name: str, kind: type, default, help: str) -> inspect.Parameter:
            return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=kind,
                                     default=typer.Option(default, help=help))

        return inspect.Signature(
            params(TrainConfig)  # one option per field, its help and rule declared there
            + [opt("out", Path, Path("runs/model"), "Output folder: checkpoint, log, then psi.pt/mu.pt/manifest."),
               opt("resume", bool, True, "Resume from OUT/ckpt.pt if present."),
               opt("minutes", float, None, "Stop (checkpointed and exported) after this many minutes; rerun "
                   "to resume."),
               opt("progress", bool, True, "Show a progress bar."),
               opt("ray", str, None, "Play DAgger's games as Ray tasks ('local': a cluster on this machine for "
                   "this run; or a running cluster's address: auto, HOST:PORT, ray://HOST:10001); the gradient "
                   "steps stay here, and the data and weights are those of a run without it. Needs the cluster "
                   "extra.")])

    def __call__(self, out: Path, resume: bool, minutes: float | None, progress: bool, ray: str | None = None,
                 **settings) -> None:
        from trainer.train import TrainConfig
        from trainer.train import train as run

        cmd = "trainer " + shlex.join(sys.argv[1:])
        try:
            cfg = TrainConfig(**settings)
        except ValueError as e:
            _fail(str(e))
        stop, module = None, None
        if ray:
            from trainer.cluster import connect

            try:
                module, stop = connect(ray)
            except (ValueError, ConnectionError, RuntimeError) as e:
                _fail(f"--ray {ray}: {e}")
        try:
            run(cfg, out, resume=resume, minutes=minutes, command=cmd, show_progress=progress, ray=module)
        except ValueError as e:
            _fail(str(e))
        finally:
            if stop is not None:
                stop()


app.command("train", help=TRAIN_HELP)(TrainCommand())


@app.command("eval")
@options("link", LinkSpec, "Link emulation")
@options("settings", EvalConfig)
def eval_(settings: dict, link: dict) -> None:
    """Closed-loop games to the end, the policy and the expert on the same seeded games.

    Message loss and delay are drawn by the project's one link model (sim.link), seeded by --seed as
    `agentnet sim` seeds its links, so a lockstep run with the same link options plays these very games.
    With a delay (--latency-ms, --jitter-ms, --reorder) or --max-age, each agent reads the freshest message
    of each teammate that has arrived, up to --max-age steps old; left unset, --max-age is the ticks the
    worst-case delay takes, as in `agentnet sim` and scenario files (docs/training.md)."""
    try:
        cfg = EvalConfig(**settings)
        spec = LinkSpec(**link).validate("--link")
    except ValueError as e:
        _fail(re.sub(r"--link\.(\w+)", lambda m: flag(m.group(1)), str(e)))
    if bad := cfg.problems(spec):
        _fail("; ".join(bad))
    import torch

    torch.set_num_threads(cfg.threads)
    from rich.console import Console
    from rich.progress import track
    from rich.table import Table

    from sim.radio import parse as radio_parse
    from trainer.evaluate import BASELINES, run_eval

    if cfg.model not in BASELINES:  # a broken folder fails here, before any worker starts
        from agentnet.model import load_model

        try:
            load_model(cfg.model, backend=cfg.backend)
        except ValueError as e:
            _fail(str(e))
    pool, stop = None, None
    if cfg.ray:  # Ray tasks, in chunks as --jobs deals them (trainer/cluster.py)
        from trainer.cluster import RayPool, connect

        try:
            ray, stop = connect(cfg.ray)
        except (ValueError, ConnectionError, RuntimeError) as e:
            _fail(f"--ray {cfg.ray}: {e}")
        pool = RayPool(ray, cfg.model, chunks=min(cfg.games, max(int(ray.cluster_resources().get("CPU", 1)), 1)))
    elif cfg.jobs > 1:  # spawned, so a worker starts clean of this process's torch threads
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(cfg.jobs, mp_context=multiprocessing.get_context("spawn"))
    try:
        res = run_eval(cfg, spec, pool=pool, jobs=pool.chunks if cfg.ray else cfg.jobs,
                       sizes=lambda sz: track(sz, description=f"eval {cfg.model}"))
    except ValueError as e:
        _fail(str(e))
    except Exception as e:  # a Ray task that failed for good (a lost node, after Ray's retries): nothing written
        if not cfg.ray:
            raise
        _fail(f"--ray {cfg.ray}: a task failed, nothing was written: {type(e).__name__}: {e}")
    finally:
        if pool is not None:
            pool.shutdown()
        if stop is not None:
            stop()
    if cfg.ray:  # where the games ran: games per Ray node id
        res["ray"] = {"address": cfg.ray, "chunks": pool.chunks, "nodes": dict(sorted(pool.nodes.items()))}
    model, f, drop, seed, games, json_path, plot = (res["model"], res["fov"], res["drop"], res["seed"], cfg.games,
                                                    cfg.json, cfg.plot)
    rows, radio_spec, stale = res["results"], cfg.radio, res["tick_ms"] is not None
    latency_ms, jitter_ms, tick_ms, max_age = spec.latency_ms, spec.jitter_ms, res["tick_ms"], res["max_age"]
    where = f", radio {radio_parse(radio_spec).label()}" if radio_spec else ""
    if stale:
        where += f", latency {latency_ms:g}+-{jitter_ms:g} ms at {tick_ms:g} ms ticks, max age {max_age}"
    t = Table("n", "expert", "policy", "ratio",
              title=f"{model} ({res['backend'] + ', ' if res['backend'] else ''}fov {f}, drop {drop}{where}, "
                    f"seed {seed}, {games} games)")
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
def export(
    model: Annotated[Path, typer.Argument(help="an exported model folder (psi.pt, mu.pt, manifest.json)")],
    buckets: Annotated[str, typer.Option(help="a scan's mu programs: up to S intruders and S messages each, "
                                         "a list S1,S2,...; larger calls run TorchScript")] = "9,15,30",
) -> None:
    """Add policy.pt2 to a model folder: its psi and mu as torch.export programs, from the weights in psi.pt and
    mu.pt (left as they are), listed in its manifest. The compiled backend builds them for each machine at first
    use (--backend on trainer eval and agentnet run/launch). `trainer train` writes it already."""
    from agentnet.model import ModelError, load_model
    from trainer.export import add_programs

    try:
        load_model(model, backend="torchscript")
        sizes = tuple(sorted({int(b) for b in buckets.split(",")}))
        if not sizes or min(sizes) < 1:
            raise ValueError
    except ModelError as e:
        _fail(str(e))
    except ValueError:
        _fail(f"--buckets must be positive integers, e.g. 9,15,30; got {buckets!r}")
    entry = add_programs(model, sizes)
    typer.echo(f"{model / entry['file']}: psi, mu buckets {entry['mu']['buckets']}")


@app.command()
def sweep(
    spec: Path = typer.Argument(..., help="A sweep spec (TOML): the grid of trainer eval points and the file of each "
                                "(sweeps/*.toml; docs/cluster.md)."),
    jobs: int = typer.Option(1, min=1, help="Local worker processes, one point each at a time."),
    ray: str | None = typer.Option(None, help="Run the points as Ray tasks: 'local' starts a cluster on this "
                                   "machine for this run; or a running cluster's address (auto, HOST:PORT, "
                                   "ray://HOST:10001). Needs the cluster extra."),
    dry_run: bool = typer.Option(False, "--dry-run", help="List the points and which are done; play nothing."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
) -> None:
    """Play a grid of `trainer eval` points, each written to its results file (with its provenance) as soon as it
    finishes. A rerun skips the points whose file exists; points that did not finish are listed, and exit 1."""
    from trainer import sweep as sw

    try:
        points = sw.parse(spec)
    except ValueError as e:
        _fail(str(e))
    if dry_run:
        for p in points:
            typer.echo(f"{'done' if sw.done(p) else 'todo'}  {p.out}  {sw.eval_command(p.settings, p.train)}")
        return
    try:
        rep = sw.run(spec, points, jobs=jobs, ray_address=ray, progress=progress)
    except (ValueError, ConnectionError, RuntimeError) as e:
        _fail(f"--ray {ray}: {e}" if ray else str(e))
    typer.echo(f"{len(rep['written'])} points written, {len(rep['skipped'])} already done, "
               f"{len(rep['failed'])} failed")
    if rep["failed"]:
        typer.echo("rerun the sweep to play these again:", err=True)
        for out, why in rep["failed"].items():
            typer.echo(f"  {out}: {why}", err=True)
        raise typer.Exit(1)


@app.command()
def tune(
    spec: Path = typer.Argument(..., help="A tune spec (TOML): the trials' shared settings, the search space and "
                                "the probe that scores them (docs/cluster.md)."),
    ray: str | None = typer.Option(None, help="The Ray cluster's address (auto, HOST:PORT, ray://HOST:10001); "
                                   "default: one started on this machine for this run."),
    dry_run: bool = typer.Option(False, "--dry-run", help="List the trials and their settings; train nothing."),
) -> None:
    """Trials of `trainer train` on Ray Tune, each in its own run folder with its own seed, scored by a held-out
    probe; the best trial is written to OUT/best (a model folder whose manifest holds every trial's record).
    A rerun resumes unfinished trials from their checkpoints and skips finished ones. Needs the cluster extra
    with Ray Tune: pip install 'agentnet\\[cluster]'."""
    from trainer import tune as tn

    try:
        sp = tn.parse(spec)
    except ValueError as e:
        _fail(str(e))
    if dry_run:
        for k, t in enumerate(sp["trials"]):
            done = (sp["out"] / "trials" / f"{k:03d}" / "score.json").exists()
            typer.echo(f"{k:3d} {'done' if done else 'todo'}  {json.dumps(t)}")
        return
    try:
        rec = tn.run(spec, ray)
    except (ValueError, ConnectionError, RuntimeError) as e:
        _fail(str(e))
    for t in rec["trials"]:
        typer.echo(f"trial {t['trial']:3d}: score {t['score']:.3f}  {json.dumps(t['ratio'])}")
    typer.echo(f"best: trial {rec['best']} -> {sp['out'] / 'best'}")
    if rec["failed"]:
        typer.echo(f"{len(rec['failed'])} trials failed; rerun to resume them", err=True)
        raise typer.Exit(1)


@app.command()
def figures(
    out: Path = typer.Option(Path("docs/figures"), help="Folder for the figures."),
    results: Path = typer.Option(Path("results/docs"), help="Folder of eval results JSON (from trainer eval --json)."),
    models: Path = typer.Option(Path("models"), help="Folder of exported models (for the message and action maps)."),
    grid: int = typer.Option(101, min=5, max=401, help="Points per side of the action maps' grid of intruder "
                             "positions (each point one game; fewer for a quick look)."),
):
    """The paper's figures, from real eval results and models."""
    from trainer.figures import make_all

    try:
        for p in make_all(results, models, out, grid=grid):
            typer.echo(f"wrote {p}")
    except (ValueError, FileNotFoundError) as e:
        _fail(str(e))


if __name__ == "__main__":
    app()
