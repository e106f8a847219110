"""`trainer tune SPEC.toml`: trials of `trainer train` over a search space, on Ray Tune, each scored by a held-out
probe; the best trial is written out as a model folder with the whole record (docs/cluster.md).

A spec:

    out = "~/runs/tune-relay"          # trials/<k>/ (each a trainer train run folder), best/, tune.json
    samples = 2                        # draws of the random axes per grid point (default 1)
    [train]                            # trainer train settings every trial shares
    fov = 360
    iters = 1000
    [search]                           # grid axes (lists) and random ones ({uniform = [lo, hi]},
    lr = [3e-4, 7e-4]                  #  {loguniform = [lo, hi]}, {choice = [...]}); seed: each trial's own
    comm_dropout = {uniform = [0.0, 0.3]}
    [score]                            # the probe: trainer eval settings, on a seed no trial trains on
    sizes = "9,15"
    games = 60
    seed = 555

Trials are numbered in a fixed order (grid point, then sample), their random values drawn from the spec's
`draw_seed` (default 0), so a rerun names the same trials. A trial without `seed` in the search trains with seed
1000 + its number. A trial resumes from its own checkpoint; a finished one (its score written) is not played again.
"""

from __future__ import annotations

import itertools
import json
import shutil
import tomllib
from dataclasses import fields
from pathlib import Path

import numpy as np

from sim.link import LinkSpec
from trainer.settings import EvalConfig

RANDOM = ("uniform", "loguniform", "choice")


def parse(path: Path) -> dict:
    """A spec -> {"out", "trials": [train settings per trial], "score": (EvalConfig fields, LinkSpec fields)};
    ValueError naming the spec for anything trainer train or trainer eval would refuse."""
    from trainer.train import TrainConfig, check

    try:
        spec = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ValueError(f"{path}: {e}") from None
    if bad := set(spec) - {"out", "samples", "draw_seed", "train", "search", "score", "description"}:
        raise ValueError(f"{path}: unknown keys {sorted(bad)} (use out, samples, draw_seed, train, search, score)")
    if "out" not in spec:
        raise ValueError(f"{path}: needs out, the folder of the trials and the best model")
    known = {f.name for f in fields(TrainConfig)}
    base, search = spec.get("train", {}), spec.get("search", {})
    if bad := (set(base) | set(search)) - known:
        raise ValueError(f"{path}: unknown train settings {sorted(bad)}")
    grid = {k: v for k, v in search.items() if isinstance(v, list)}
    rand = {k: v for k, v in search.items() if not isinstance(v, list)}
    for k, v in grid.items():
        if not v:
            raise ValueError(f"{path}: search.{k} is an empty list")
    for k, v in rand.items():
        if not (isinstance(v, dict) and len(v) == 1 and next(iter(v)) in RANDOM):
            raise ValueError(f"{path}: search.{k} must be a list (grid) or one of {{{', '.join(RANDOM)} = [...]}}")
    rng = np.random.default_rng(int(spec.get("draw_seed", 0)))
    trials = []
    for combo in itertools.product(*grid.values()):
        for _ in range(int(spec.get("samples", 1))):
            t = {**base, **dict(zip(grid, combo, strict=True))}
            for k, v in rand.items():
                kind, arg = next(iter(v.items()))
                if kind == "choice":
                    t[k] = arg[int(rng.integers(len(arg)))]
                else:
                    lo, hi = (np.log(arg[0]), np.log(arg[1])) if kind == "loguniform" else arg
                    x = float(rng.uniform(lo, hi))
                    t[k] = float(np.exp(x)) if kind == "loguniform" else x
            t.setdefault("seed", 1000 + len(trials))
            t["probe_every"] = t.get("probe_every", 0)
            try:
                check(TrainConfig(**t))
            except (TypeError, ValueError) as e:
                raise ValueError(f"{path}: trial {len(trials)} ({t}): {e}") from None
            trials.append(t)
    score = spec.get("score", {})
    link = {k: v for k, v in score.items() if k in {f.name for f in fields(LinkSpec)}}
    ev = {k: v for k, v in score.items() if k not in link}
    try:
        probe = EvalConfig(model="-", **ev)
        if problems := probe.problems(LinkSpec(**link)):
            raise ValueError("; ".join(problems))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: score: {e}") from None
    if any(t["seed"] == probe.seed for t in trials):
        raise ValueError(f"{path}: score.seed {probe.seed} is a trial's training seed; probe on a seed no trial "
                         "trains on")
    return {"out": Path(spec["out"]).expanduser().resolve(), "trials": trials, "score": (ev, link)}


def trial(k: int, settings: dict, folder: Path, score: tuple[dict, dict]) -> dict:
    """Train trial k in `folder` (resuming its checkpoint), then probe it: {"trial", "settings", "score",
    "ratio": per size}. A trial that has its score file is not trained again."""
    import torch

    from trainer.evaluate import run_eval
    from trainer.train import TrainConfig, train

    done = folder / "score.json"
    if done.exists():
        return json.loads(done.read_text())
    torch.set_num_threads(1)
    train(TrainConfig(**settings), folder, resume=True, show_progress=False,
          command=f"trainer tune (trial {k}): trainer train " + " ".join(f"--{a.replace('_', '-')} {v}"
                                                                        for a, v in settings.items()))
    ev, link = score
    res = run_eval(EvalConfig(model=str(folder), **ev), LinkSpec(**link))
    ratios = {str(r["n"]): r["ratio"] for r in res["results"]}
    out = {"trial": k, "settings": settings, "score": float(np.mean([v for v in ratios.values() if v is not None])),
           "ratio": ratios, "probe": {**ev, **link}}
    done.write_text(json.dumps(out, indent=1) + "\n")
    return out


def run(spec_path: Path, ray_address: str | None = None) -> dict:
    """Every trial on Ray Tune (a local cluster, or the one at `ray_address`), then the best one copied to
    out/best with the record of every trial (out/tune.json). Returns that record."""
    from trainer.cluster import connect

    spec = parse(spec_path)
    out, trials, score = spec["out"], spec["trials"], spec["score"]
    (out / "trials").mkdir(parents=True, exist_ok=True)
    ray, stop = connect(ray_address)
    try:
        from ray import tune

        def trainable(config: dict) -> None:
            k = config["trial"]
            tune.report(trial(k, trials[k], out / "trials" / f"{k:03d}", score))

        tuner = tune.Tuner(tune.with_resources(trainable, {"cpu": 1}),
                           param_space={"trial": tune.grid_search(list(range(len(trials))))},
                           tune_config=tune.TuneConfig(metric="score", mode="max"),
                           run_config=tune.RunConfig(storage_path=str(out / "ray_results"), name="tune",
                                                     verbose=0))
        grid = tuner.fit()
        results = [r.metrics for r in grid if r.metrics and "score" in r.metrics]
        failed = [str(r.error) for r in grid if r.error is not None]
    finally:
        stop()
    if not results:
        raise RuntimeError(f"no trial finished: {failed}")
    keep = ("trial", "settings", "score", "ratio", "probe")
    record = {"spec": str(spec_path), "trials": sorted(({k: r[k] for k in keep} for r in results),
                                                       key=lambda r: r["trial"]), "failed": failed}
    best = max(record["trials"], key=lambda r: (r["score"], -r["trial"]))
    record["best"] = best["trial"]
    dest = out / "best"
    shutil.rmtree(dest, ignore_errors=True)
    src = out / "trials" / f"{best['trial']:03d}"
    shutil.copytree(src, dest, ignore=shutil.ignore_patterns("ckpt.pt"))
    manifest = json.loads((dest / "manifest.json").read_text())
    manifest["tune"] = record  # the whole record travels with the model
    (dest / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    from sim.report import write_results

    write_results(out / "tune.json", record)
    return record
