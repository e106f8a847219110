"""`trainer sweep SPEC.toml`: a grid of `trainer eval` points, each written to its own results file as soon as it
finishes, with its provenance. A rerun skips the points whose file exists, so a sweep that was stopped (or lost a
worker) goes on where it was; the sweep says which points did not finish. docs/cluster.md shows a spec.

A spec:

    out = "results/docs/radio_{model}_{radio}.json"   # one file per point; {axis} is the point's label on it
    [eval]                                            # settings every point shares (trainer eval's options)
    sizes = "9,15"
    games = 200
    seed = 2026
    [grid]                                            # one point per combination, in this order
    model = ["engineered", "models/fov360-w1"]
    radio = ["disc:2.0", "disc:1.0"]
    [labels]                                          # optional: a value's label in file names
    radio = ["2.0", "1.0"]                            # (default: a model folder's name, else the value)
    [[point]]                                         # optional: single points beside the grid
    out = "results/docs/radio_greedy.json"
    model = "greedy"

A sweep that trains adds `run = "~/runs/x_{width}"`, a `[train]` table (trainer train's settings) and
`[train.grid]` axes (or `[[train.grid.recipe]]` tables, each several settings with a `name`): each run folder's
model is trained once (resumed, or kept when trained), then its points play it; `manifest = "...json"` copies
each trained model's manifest. `[grid]` axes stay evaluation axes.

Keys are trainer eval's options with '_' for '-' (max_age, latency_ms, ...), link options included. Points run
in local worker processes (--jobs) or as Ray tasks (--ray), one task per point; each plays its games in one
process, so its results are those of `trainer eval --jobs 1` with the same settings.
"""

from __future__ import annotations

import itertools
import json
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path

from sim.link import LinkSpec
from trainer.settings import EvalConfig

LINK = {f.name for f in fields(LinkSpec)}
MANIFESTS: dict[str, Path] = {}  # run folder -> where its training manifest is copied (a spec's `manifest`)
EVAL = {f.name for f in fields(EvalConfig)} - {"json", "plot", "jobs", "ray", "threads"}


@dataclass(frozen=True)
class Point:
    out: Path  # its results file
    settings: dict  # trainer eval settings (EvalConfig's and LinkSpec's fields)
    train: dict | None = None  # with [train]: the trainer train settings of the model it plays (settings' model)

    def config(self) -> tuple[EvalConfig, LinkSpec]:
        ev = {k: v for k, v in self.settings.items() if k in EVAL}
        return EvalConfig(**ev), LinkSpec(**{k: v for k, v in self.settings.items() if k in LINK})


def label(axis: str, value) -> str:
    if isinstance(value, dict):  # a [train.grid] recipe: several settings, named
        return str(value["name"])
    if axis == "model" and isinstance(value, str) and "/" in value:
        return Path(value).name
    return str(value)


def _expand(settings: dict) -> dict:
    """A model folder given as ~/... is the user's."""
    m = settings.get("model")
    return {**settings, "model": str(Path(m).expanduser())} if isinstance(m, str) and m.startswith("~") else settings


def _merged(vals: dict) -> dict:
    """A point's axis values as settings: a table ([[grid.NAME]]: several settings, named) gives its settings."""
    out = {}
    for a, v in vals.items():
        out.update({k: x for k, x in v.items() if k != "name"} if isinstance(v, dict) else {a: v})
    return out


def parse(path: Path) -> list[Point]:
    """A spec file -> its points, every one checked as trainer eval checks its options (ValueError naming the
    spec and the point)."""
    try:
        spec = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ValueError(f"{path}: {e}") from None
    unknown = set(spec) - {"out", "run", "manifest", "eval", "train", "grid", "labels", "point", "description"}
    if unknown:
        raise ValueError(f"{path}: unknown keys {sorted(unknown)} (use out, run, manifest, eval, train, grid, labels, "
                         "point)")
    base, grid, labels = spec.get("eval", {}), dict(spec.get("grid", {})), spec.get("labels", {})
    train_base, trains, train_keys = dict(spec.get("train", {})), "train" in spec, set()
    train_grid = train_base.pop("grid", {})  # [train.grid]: the axes that train a model each
    if trains:
        from trainer.train import TrainConfig

        train_keys = {f.name for f in fields(TrainConfig)}
        if "run" not in spec or "point" in spec:
            raise ValueError(f"{path}: a [train] sweep needs run = \"...{{axis}}...\", the run folder of each "
                             "model (points that name the same folder play one model), and no [[point]]")
        recipes = {a for a, vs in train_grid.items() if isinstance(vs, list) and vs and isinstance(vs[0], dict)}
        for a in recipes:
            if not all(isinstance(v, dict) and "name" in v for v in train_grid[a]):
                raise ValueError(f"{path}: train.grid.{a}: every recipe is a table with a name")
        named = set(train_base) | (set(train_grid) - recipes) | {k for a in recipes for v in train_grid[a]
                                                                 for k in v if k != "name"}
        if bad := named - train_keys:
            raise ValueError(f"{path}: unknown train settings {sorted(bad)}")
        if both := set(train_grid) & set(grid):
            raise ValueError(f"{path}: {sorted(both)} both in [train.grid] and [grid]")
    axes_all = {**train_grid, **grid}
    points = []
    if axes_all:
        if "out" not in spec:
            raise ValueError(f"{path}: a [grid] needs out = \"...{{axis}}...json\", the file of each point")
        for axis, values in axes_all.items():
            if not isinstance(values, list) or not values:
                raise ValueError(f"{path}: grid.{axis} must be a non-empty list")
            if axis in labels and len(labels[axis]) != len(values):
                raise ValueError(f"{path}: labels.{axis} has {len(labels[axis])} labels for {len(values)} values")
        axes = list(axes_all)
        runs: dict[str, dict] = {}
        for combo in itertools.product(*(range(len(axes_all[a])) for a in axes)):
            vals = {a: axes_all[a][i] for a, i in zip(axes, combo, strict=True)}
            names = {a: labels[a][i] if a in labels else label(a, vals[a]) for a, i in zip(axes, combo, strict=True)}
            try:
                out = spec["out"].format(**names)
                run = spec["run"].format(**names) if trains else None
            except KeyError as e:
                raise ValueError(f"{path}: out or run names {e}, which is no grid axis") from None
            if trains:  # the [train.grid] axes train the model; the point plays its run folder
                tv = dict(train_base)
                for a, v in vals.items():
                    if a in train_grid:  # a table is a recipe: its settings (but its name)
                        tv.update({k: x for k, x in v.items() if k != "name"} if isinstance(v, dict) else {a: v})
                folder = str(Path(run).expanduser())
                if "manifest" in spec:
                    MANIFESTS[folder] = Path(spec["manifest"].format(**names))
                if runs.setdefault(folder, tv) != tv:
                    raise ValueError(f"{path}: two trainings would write {folder}; name their axes in run")
                points.append(Point(Path(out), {**base, **_merged({a: v for a, v in vals.items() if a in grid}),
                                                "model": folder}, tv))
            else:
                points.append(Point(Path(out), _expand({**base, **_merged(vals)})))
    for extra in spec.get("point", []):
        if "out" not in extra:
            raise ValueError(f"{path}: every [[point]] needs its out file")
        points.append(Point(Path(extra["out"]), _expand({**base, **{k: v for k, v in extra.items() if k != "out"}})))
    seen = set()
    for p in points:
        if p.out in seen:
            raise ValueError(f"{path}: two points write {p.out}")
        seen.add(p.out)
        bad = set(p.settings) - EVAL - LINK
        if bad:
            raise ValueError(f"{path}: point {p.out}: unknown settings {sorted(bad)}")
        try:
            cfg, link = p.config()
            link.validate("link")
            problems = cfg.problems(link)
            if p.train is not None:
                from trainer.train import TrainConfig, check

                check(TrainConfig(**p.train))
        except (TypeError, ValueError) as e:
            raise ValueError(f"{path}: point {p.out}: {e}") from None
        if problems:
            raise ValueError(f"{path}: point {p.out}: {'; '.join(problems)}")
    return points


def done(p: Point) -> bool:
    """A point is done when its file holds results (a file cut short by a kill is not)."""
    try:
        return "results" in json.loads(p.out.read_text())
    except (OSError, ValueError):
        return False


def trained(folder: Path) -> bool:
    """Whether a run folder holds a model its training finished."""
    try:
        t = json.loads((folder / "manifest.json").read_text())["training"]
        return t["iters"] == t["iters_planned"]
    except (OSError, ValueError, KeyError):
        return False


def keep_manifest(folder: str) -> None:
    """Copy a trained model's manifest where the spec's `manifest` says (the docs read training records there)."""
    import shutil

    if folder in MANIFESTS and (Path(folder) / "manifest.json").exists():  # on Ray: if the driver sees the folder
        MANIFESTS[folder].parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(Path(folder) / "manifest.json", MANIFESTS[folder])


def train_model(train: dict, folder: str) -> None:
    """Train one point's model into its run folder (resuming its checkpoint)."""
    import torch

    from trainer.train import TrainConfig
    from trainer.train import train as run_training

    torch.set_num_threads(1)
    run_training(TrainConfig(**train), Path(folder), resume=True, show_progress=False,
                 command=train_command(train, folder))


def play(settings: dict, blob=None, train: dict | None = None) -> dict:
    """One point, in a worker: its results dict. `blob`: the model's files (trainer.cluster), on Ray. `train`:
    first train the model into settings' model folder (resuming its checkpoint), unless it is trained."""
    import torch

    torch.set_num_threads(1)
    if train is not None and not trained(Path(settings["model"])):
        train_model(train, settings["model"])
    p = Point(Path("-"), settings)
    cfg, link = p.config()
    if blob is not None:
        from trainer.cluster import unpacked

        cfg = EvalConfig(**{**{k: v for k, v in settings.items() if k in EVAL}, "model": unpacked(blob)})
    from trainer.evaluate import run_eval

    res = run_eval(cfg, link)
    res["model"] = settings["model"]  # the name the spec gave, not a worker's copy
    return res


def _args(settings: dict) -> list[str]:
    args = []
    for k, v in settings.items():
        name = "--" + k.replace("_", "-")
        if isinstance(v, bool):
            args.append(name if v else "--no-" + name[2:])
        else:
            args += [name, str(v)]
    return args


def train_command(train: dict, out: str) -> str:
    """The trainer train command line that makes a point's model."""
    import shlex

    return shlex.join(["trainer", "train", *_args(train), "--out", out])


def eval_command(settings: dict, train: dict | None = None) -> str:
    """The command line(s) that play one point alone: trainer train (with [train]), then trainer eval."""
    import shlex

    if train is not None:
        return train_command(train, settings["model"]) + " && " + eval_command(settings)
    return shlex.join(["trainer", "eval", *_args(settings)])


def write_point(p: Point, res: dict, spec: Path) -> None:
    """The point's file, whole or not at all (written beside it, then renamed)."""
    import os

    from sim.report import write_results

    res = {**res, "sweep": {"spec": str(spec), "point": p.settings, "eval_command": eval_command(p.settings, p.train)}}
    if p.train is not None:
        res["sweep"]["train"] = p.train
    tmp = p.out.with_name(p.out.name + ".part")
    write_results(tmp, res)
    os.replace(tmp, p.out)


def run(spec: Path, points: list[Point], jobs: int = 1, ray_address: str | None = None, progress: bool = True,
        on_done=None) -> dict:
    """Play every point whose file is missing, writing each as it finishes. Returns {"skipped": [...],
    "written": [...], "failed": {out: why}}: a point that failed (its worker killed, an error) has no file, and a
    rerun plays it."""
    from rich.progress import Progress

    todo = [p for p in points if not done(p)]
    report = {"skipped": [str(p.out) for p in points if p not in todo], "written": [], "failed": {}}
    if not todo:
        return report

    def finished(p: Point, get) -> None:
        try:
            res = get()
        except Exception as e:  # a worker lost, or a point that cannot be played: the others go on
            report["failed"][str(p.out)] = f"{type(e).__name__}: {e}"
            return
        write_point(p, res, spec)
        report["written"].append(str(p.out))
        if on_done is not None:
            on_done(p)

    models = {p.settings["model"]: p.train for p in todo  # the run folders still to train, each once
              if p.train is not None and not trained(Path(p.settings["model"]))}

    def trainings_failed(folder_errors: dict) -> list[Point]:
        """Points whose model could not be trained: failed, the others go on."""
        left = []
        for p in todo:
            why = folder_errors.get(p.settings.get("model")) if p.train is not None else None
            if why is None:
                left.append(p)
            else:
                report["failed"][str(p.out)] = f"training {p.settings['model']}: {why}"
        return left

    with Progress(disable=not progress, transient=False) as bar:
        task = bar.add_task(f"sweep {spec}", total=len(todo) + len(models))
        if ray_address is not None:
            from trainer.cluster import connect, model_blob

            ray, stop = connect(ray_address)
            try:
                if models:  # each model once, before the points that play it
                    trainer_task = ray.remote(num_cpus=1, max_retries=2)(train_model)
                    refs = {trainer_task.remote(t, f): f for f, t in models.items()}
                    errors = {}
                    for r in refs:
                        try:
                            ray.get(r)
                            keep_manifest(refs[r])
                        except Exception as e:
                            errors[refs[r]] = f"{type(e).__name__}: {e}"
                        bar.advance(task)
                    todo[:] = trainings_failed(errors)
                remote = ray.remote(num_cpus=1, max_retries=2)(play)
                blobs = {m: ray.put(model_blob(m)) for m in {p.settings["model"] for p in todo if p.train is None}
                         if Path(m).is_dir()}  # a point that trains makes its model on the worker
                refs = {remote.remote(p.settings, blobs.get(p.settings["model"]), p.train): p for p in todo}
                pending = list(refs)
                while pending:
                    ready, pending = ray.wait(pending, num_returns=1)
                    finished(refs[ready[0]], lambda r=ready[0]: ray.get(r))
                    bar.advance(task)
            finally:
                stop()
        else:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor, as_completed

            with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
                if models:  # each model once, before the points that play it
                    trainings = {pool.submit(train_model, t, f): f for f, t in models.items()}
                    errors = {}
                    for f in as_completed(trainings):
                        try:
                            f.result()
                            keep_manifest(trainings[f])
                        except Exception as e:
                            errors[trainings[f]] = f"{type(e).__name__}: {e}"
                        bar.advance(task)
                    todo[:] = trainings_failed(errors)
                futures = {pool.submit(play, p.settings, None, p.train): p for p in todo}
                for f in as_completed(futures):
                    finished(futures[f], f.result)
                    bar.advance(task)
    return report
