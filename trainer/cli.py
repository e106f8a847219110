"""`trainer`: train, evaluate and plot learned communication policies."""

from __future__ import annotations

import json
import shlex
import sys
from pathlib import Path

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Learn what to communicate: imitate the matching expert, export psi/mu, evaluate.")


def _fail(msg: str) -> None:
    typer.secho(f"error: {msg}", fg="red", err=True)
    raise typer.Exit(2)


@app.command()
def train(
    arch: str = typer.Option("deepsets", help="deepsets: the paper's network; scan: a recurrence over items in "
                             "bearing order (fits the matching far better)."),
    fov: int = typer.Option(360, help="Field of view: 360 or 180."),
    width: int = typer.Option(1, help="Message width w (values of 8 bits each), 0..7."),
    comm_dropout: float = typer.Option(0.0, help="Drop each received teammate message with this probability."),
    dagger: int = typer.Option(4, help="DAgger rounds: add states from the policy's own games, expert-labelled."),
    dagger_games: int = typer.Option(24, help="Games per team size in each DAgger round."),
    iters: int = typer.Option(12_000, help="Optimizer steps."),
    batch: int = typer.Option(256, help="States per step."),
    groups: int = typer.Option(4, help="Team sizes mixed in one step (the batch is split between them)."),
    lr: float = typer.Option(1e-3, help="Adam learning rate (cosine decay to 5%)."),
    hidden: int = typer.Option(128, help="Hidden layer size of every module."),
    layers: int = typer.Option(3, help="Layers per module."),
    feat: int = typer.Option(128, help="Feature size of rho_d, rho_a and sigma."),
    paper_perception: bool = typer.Option(False, help="rho_a sees absolute (x, y) only, as in the paper."),
    msg_norm: bool = typer.Option(False, help="Batch-norm on the message pre-activation."),
    msg_l1: float = typer.Option(0.0, help="L1 penalty on message values."),
    msg_l2: float = typer.Option(0.0, help="L2 penalty on message values."),
    scan_dim: int = typer.Option(64, help="scan: GRU state size."),
    scan_layers: int = typer.Option(1, help="scan: stacked GRU layers."),
    scan_core: str = typer.Option("halves", help="scan: halves (two sweeps that end at the agent; cheap), bigru "
                                  "(bidirectional GRUs over the whole bearing order, read out at the agent) or "
                                  "mingru (bidirectional minGRU layers, computed without a step loop)."),
    scan_context: int = typer.Option(0, help="scan: residual layers mixing each item with its neighbours in "
                                     "bearing order (+-1, +-2, +-4 ..) before the core."),
    scan_stride: int = typer.Option(1, help="scan, bigru: items per recurrent step; 2 takes neighbours in bearing "
                                    "order as one token, for half the steps."),
    bearing: str = typer.Option("learned", help="scan: learned (messages are learned) or exact (message byte 0 "
                                "is fixed to the sender's angle: an oracle protocol, for ablations)."),
    bearing_loss: float = typer.Option(0.0, help="scan: weight of a training-only loss that makes the decoded "
                                       "message a bearing: 1 - cos(decoded - sender's true angle)."),
    n_max: int = typer.Option(9, help="Largest team size sampled in training."),
    size_bias: float = typer.Option(1.5, help="Half of the sizes are drawn ~ k**SIZE_BIAS (0: uniform)."),
    seed: int = typer.Option(0, help="Training seed (evaluate on another)."),
    probe_every: int = typer.Option(0, help="Log a quick closed-loop capture ratio (n = 3, 6, 9, 15) every N steps."),
    out: Path = typer.Option(Path("runs/model"), help="Output folder: checkpoint, log, then psi.pt/mu.pt/manifest."),
    resume: bool = typer.Option(True, help="Resume from OUT/ckpt.pt if present."),
    minutes: float = typer.Option(None, help="Stop (checkpointed) after this many minutes; rerun to resume."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
):
    """Train psi/mu on expert-labelled states and export them to OUT."""
    from trainer.train import TrainConfig
    from trainer.train import train as run

    cfg = TrainConfig(arch=arch, scan_dim=scan_dim, scan_layers=scan_layers, scan_core=scan_core,
                      scan_context=scan_context, scan_stride=scan_stride, bearing=bearing,
                      bearing_loss=bearing_loss, fov=fov, width=width, comm_dropout=comm_dropout, dagger=dagger,
                      dagger_games=dagger_games, iters=iters, batch=batch, groups=groups,
                      lr=lr, seed=seed, hidden=hidden, layers=layers, feat=feat, body_frame=not paper_perception,
                      msg_norm=msg_norm, msg_l1=msg_l1, msg_l2=msg_l2, n_max=n_max, size_bias=size_bias,
                      probe_every=probe_every)
    cmd = "trainer " + shlex.join(sys.argv[1:])
    try:
        run(cfg, out, resume=resume, minutes=minutes, command=cmd, show_progress=progress)
    except ValueError as e:
        _fail(str(e))


@app.command("eval")
def eval_(
    model: str = typer.Option(..., help="A model folder, or expert | greedy | engineered."),
    fov: int = typer.Option(None, help="Field of view (defaults to the model's; 360 for baselines)."),
    sizes: str = typer.Option("1-15", help="Team sizes n (n vs n): a range 1-15 or a list 3,6,9."),
    games: int = typer.Option(200, help="Games per size."),
    seed: int = typer.Option(2026, help="Seed of the games (pick one you did not train on)."),
    drop: float = typer.Option(0.0, help="Probability that a teammate's message is lost, per receiver."),
    json_path: Path = typer.Option(None, "--json", help="Write the results JSON here."),
    plot: Path = typer.Option(None, help="Write a captures-vs-size plot here."),
    threads: int = typer.Option(1, help="Torch threads. The calls are small: one thread is fastest, and "
                                "more than the free cores makes them spin."),
):
    """Closed-loop games to the end, the policy and the expert on the same seeded games."""
    import torch

    torch.set_num_threads(max(1, threads))
    from rich.console import Console
    from rich.progress import track
    from rich.table import Table

    from trainer.evaluate import BASELINES, baseline_policy, evaluate, parse_sizes, team_policy

    try:
        sz = parse_sizes(sizes)
        if games < 1:
            raise ValueError(f"--games must be >= 1, got {games}")
        if not 0 <= drop <= 1:
            raise ValueError(f"--drop must be in [0, 1], got {drop}")
        if fov is not None and fov not in (360, 180):
            raise ValueError(f"--fov must be 360 or 180, got {fov}")
        if model in BASELINES:
            width, comm = None, None
            f = fov or 360
            policy = baseline_policy(model, drop, seed)
        else:
            from agentnet.model import load_model

            m = load_model(model)
            f = fov or m.fov
            width, comm = m.width, m.manifest.get("comm_dropout")
            policy = team_policy(m.psi, m.mu, drop, seed)
    except ValueError as e:
        _fail(str(e))
    rows = []
    for n in track(sz, description=f"eval {model}"):
        rows += evaluate(policy, f, [n], games, seed)
    res = {"model": model, "fov": f, "width": width, "comm_dropout": comm, "drop": drop, "seed": seed,
           "results": rows}
    t = Table("n", "expert", "policy", "ratio", title=f"{model} (fov {f}, drop {drop}, seed {seed}, {games} games)")
    for r in rows:
        t.add_row(str(r["n"]), f"{r['expert_captures']:.2f}", f"{r['policy_captures']:.2f}", f"{r['ratio']:.3f}")
    Console().print(t)
    if json_path:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(res) + "\n")
    if plot:
        from trainer.figures import plot_sizes

        plot_sizes([res], plot)


@app.command()
def figures(
    out: Path = typer.Option(Path("docs/figures"), help="Folder for the figures."),
    results: Path = typer.Option(Path("results"), help="Folder of eval results JSON (from trainer eval --json)."),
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
