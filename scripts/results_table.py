"""The Markdown tables of README.md and docs/*.md, from the files in results/ (results/README.md), the shipped
models' manifests and docs/expert_captures.json (`python -m sim.demo`).

    python scripts/results_table.py                  # every table
    python scripts/results_table.py headline drop    # the named ones
    python scripts/results_table.py --check          # README.md and docs/*.md hold exactly these tables
    python scripts/results_table.py --write          # rewrite the marked tables that differ

In a page, a generated table starts on the line after `<!-- results_table.py NAME -->` and runs while lines
start with `|`. --check regenerates every such table from the files and exits 1, naming each table that
differs and printing what it expected; it also fails on an unknown NAME. The tests run it.

The tables are declared in TABLES below: which files, which rows and columns. Every figure in a cell or a
label is read from a file; a label's prose says what a row is, and `{fact[file]}` in it reads a number
(steps, CPU minutes, games, drop) from that file (Facts). The pages' prose stays outside the tables.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "results" / "docs"
BENCH = ROOT / "results" / "benchmarks"
MARK = "<!-- results_table.py "
READ: set[Path] = set()  # every file a table read (tests/test_results.py checks their provenance)


def where(name: str) -> Path:
    """A file by its short name: `sizes_expert` (results/docs/), `bench:bench_policy` (results/benchmarks/),
    `models/M` (that model's manifest), `docs/expert_captures` (under the repository)."""
    if name.startswith("bench:"):
        return BENCH / f"{name[6:]}.json"
    if name.startswith("models/"):
        return ROOT / name / "manifest.json"
    if name.startswith("docs/"):
        return ROOT / f"{name}.json"
    return DOCS / f"{name}.json"


def load(name: str) -> dict | None:
    f = where(name)
    if not f.exists():
        return None
    READ.add(f)
    return json.loads(f.read_text())


def by_n(d: dict | None, key: str = "ratio") -> dict[int, float]:
    return {r["n"]: r[key] for r in d["results"]} if d else {}


def row(cells) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def head(cells, right: int) -> list[str]:
    """Header and rule: the first len(cells) - right columns left-aligned, the rest right-aligned."""
    return [row(cells), "|" + "---|" * (len(cells) - right) + "---:|" * right]


def _training(name: str) -> dict:
    d = load(name)
    if d is None:
        raise FileNotFoundError(where(name))
    return d["training"]


class _Fact:
    def __init__(self, get: Callable[[str], str]):
        self.get = get

    def __getitem__(self, name: str) -> str:
        return self.get(name)


class Facts:
    """Numbers a label quotes, each read from a file: `{steps[models/fov360-w1]}` in a label is that
    manifest's training steps."""

    steps = _Fact(lambda f: f"{_training(f)['iters']:,}")
    init_steps = _Fact(lambda f: f"{_training(f)['init']['training']['iters']:,}")  # a fine-tune's start
    n_max = _Fact(lambda f: str(_training(f)["config"]["n_max"]))
    cpu = _Fact(lambda f: f"{(t := _training(f)).get('cpu_s_with_init', t['cpu_s']) / 60:.0f}")  # with its start
    init_cpu = _Fact(lambda f: f"{_training(f)['init']['training']['cpu_s'] / 60:.0f}")
    comm_dropout = _Fact(lambda f: f"{(load(f) or {}).get('comm_dropout') or _training(f)['config']['comm_dropout']:g}")
    drop_pct = _Fact(lambda f: f"{load(f)['drop'] * 100:.0f} %")
    games = _Fact(lambda f: str(load(f)["results"][0]["games"]))


def fill(text: str) -> str:
    return text.format_map(Facts.__dict__) if "{" in text else text


def cell(x: float | None, fmt: str = ".3f") -> str:
    """A figure as the tables print it; None (sim.report.ratio: the expert captured nothing) as "-"."""
    return "-" if x is None else format(x, fmt)


# ---- table kinds -------------------------------------------------------------------------------------------

@dataclass
class Col:
    """A column of a by-size table: `key` of each size's entry in `files` (the first file holding a size wins)."""

    label: str
    files: tuple[str, ...]
    key: str = "ratio"
    fmt: str = ".3f"

    def values(self) -> dict[int, float]:
        out: dict[int, float] = {}
        for f in self.files:
            for n, v in by_n(load(f), self.key).items():
                out.setdefault(n, v)
        return out


@dataclass
class BySize:
    """One row per team size n: n, then each column's value at n."""

    first: str
    cols: list[Col]
    sizes: Sequence[int] | str = "union"  # explicit sizes, "union" of the columns', or "first" (the first column's)
    mean_row: bool = False  # a last row: each column's mean over the rows
    n_left: bool = False  # the n column left-aligned (as the large-team table has it)

    def render(self) -> list[str]:
        cols = [(c, c.values()) for c in self.cols]
        cols = [(c, v) for c, v in cols if v]
        if not cols:
            return []
        if self.sizes == "union":
            ns = sorted(set().union(*(v for _, v in cols)))
        elif self.sizes == "first":
            ns = sorted(cols[0][1])
        else:
            ns = [n for n in self.sizes if any(n in v for _, v in cols)]
        out = head([self.first] + [c.label for c, _ in cols], len(cols) + (not self.n_left))
        for n in ns:
            out.append(row([n] + [cell(v[n], c.fmt) if n in v else "" for c, v in cols]))
        if self.mean_row:
            out.append(row(["mean"] + [format(sum(v.values()) / len(v), c.fmt) for c, v in cols]))
        return out


@dataclass
class Point:
    """A column of a sweep: `key` fills `{p}` in each row's file pattern; `sizes` are the team sizes its cell
    shows (joined by ' / '); `head` may quote facts."""

    key: str
    head: str
    sizes: tuple[int, ...] = ()


@dataclass
class Line:
    """A row of a sweep or of a by-file table: its leading cells (prose, facts) and the file pattern it reads
    (`{p}`: the point's key); `sizes` overrides the points' sizes."""

    cells: tuple[str, ...]
    pattern: str
    sizes: tuple[int, ...] = ()


@dataclass
class Sweep:
    """Rows of models, columns of a swept setting: each cell the captures / expert at the point's sizes."""

    heads: tuple[str, ...]
    lines: list[Line]
    points: list[Point] | Callable[[], list[Point]]
    fmt: str = ".3f"
    right: int | None = None  # right-aligned columns (default: the points')

    def render(self) -> list[str]:
        pts = self.points() if callable(self.points) else self.points
        out = head(list(self.heads) + [fill(p.head) for p in pts],
                   len(pts) if self.right is None else self.right)
        for ln in self.lines:
            cells = []
            for p in pts:
                r = by_n(load(ln.pattern.format(p=p.key)))
                ns = ln.sizes or p.sizes
                cells.append(" / ".join(cell(r[n], self.fmt) for n in ns) if all(n in r for n in ns) else "")
            if any(cells):
                out.append(row([fill(c) for c in ln.cells] + cells))
        return out


@dataclass
class Custom:
    """A table with a shape of its own: `render` reads its files."""

    render: Callable[[], list[str]]


@dataclass
class Table:
    name: str
    what: str
    kind: BySize | Sweep | Custom


# ---- tables with a shape of their own ----------------------------------------------------------------------

FIT = [("learned", "deepsets, learned 1-byte message (the paper's network)"),
       ("scan-exact", "scan, teammate bearings exact (message byte 0 = the sender's angle)"),
       ("scan-unshaped", "scan, learned 1-byte message, nothing shapes it"),
       ("scan", "scan, learned 1-byte message + training-only bearing loss (the shipped recipe)")]


def fit() -> list[str]:
    curves = {v: load(f"fit_{v}") for v, _ in FIT}
    steps = sorted({c["step"] for d in curves.values() if d for c in d["curve"]})
    out = head(["variant (360°, random states, no DAgger)"] + [f"{s:,} steps: n = 3 / 6 / 9" for s in steps],
               len(steps))
    for v, what in FIT:
        if d := curves[v]:
            at = {c["step"]: c["agreement"] for c in d["curve"]}
            out.append(row([f"{v}: {what}"] + [" / ".join(f"{at[s][k]:.3f}" for k in "369") if s in at else ""
                                               for s in steps]))
    return out


RUNTIME_DROP = (("fov360-w1", "runtime/drop-plain"), ("fov360-w1-drop30", "runtime/drop-drop30"))


def runtime_drop() -> list[str]:
    reps = {m: d for m, f in RUNTIME_DROP if (d := load(f))}
    if not reps:
        return []
    first = next(iter(reps.values()))
    drops = [r["sweep_point"]["drop"] for r in first["runs"]]
    out = head(["drop"] + [f"{p:g}" for p in drops], len(drops))
    out.append(row(["expert"] + [f"{r['results'][0]['expert_captures']:.2f}" for r in first["runs"]]))
    for m, rep in reps.items():
        out.append(row([m] + [f"{r['results'][0]['policy_captures']:.2f}" for r in rep["runs"]]))
    for m, rep in reps.items():
        out.append(row([f"measured drop, {m}"] + [f"{r['link']['measured_drop_rate']:.3f}" for r in rep["runs"]]))
    for m, rep in reps.items():
        out.append(row([f"bytes per message, {m}"] + [f"{r['bytes_per_msg']:.2f}" for r in rep["runs"]]))
    return out


def policy_cost() -> list[str]:
    d = load("bench:bench_policy")
    if not d:
        return []
    out = head(["model", "arch", "backend", "µs per call (median)", "min - max of rounds", "ratio to the first"], 3)
    for r in d["results"]:
        out.append(row([f"`{r['model']}`", r.get("core", r["arch"]), r.get("backend", "torchscript"),
                        f"{r['psi_mu_us_median']:.0f}", f"{r['min']:.0f} - {r['max']:.0f}",
                        f"{r['ratio_to_first']:.2f}"]))
    return out


# key in the fits, model in bench_cores, what the core is
CORES = [("halves-1", "halves", "halves: two GRU sweeps that end at the agent, 1 layer"),
         ("halves-1-context2", "halves-context2", "halves + 2 neighbour layers (+-1, +-2) before it"),
         ("halves-1-context3", "halves-context3", "halves + 3 neighbour layers (+-1, +-2, +-4) before it"),
         ("mingru-2", "mingru-2", "mingru: 2 bidirectional minGRU layers, no step loop"),
         ("mingru-3", "mingru-3", "mingru, 3 layers"),
         ("bigru-2", "bigru-2", "bigru: 2 bidirectional GRU layers (the shipped core)"),
         ("bigru-2-stride2", "bigru-2-stride2", "bigru, stride 2: neighbours in pairs, half the steps"),
         ("conv-5", "conv-5", "conv: 5 neighbour layers (+-1 .. +-16), no step loop")]


def cores() -> list[str]:
    """Per-step fit with exact teammate angles (fit_cores, and the shipped core's fit_scan-exact) beside the
    cost of one psi + mu call (bench_cores)."""
    fits: dict[str, dict] = {}
    for r in (load("fit_cores") or {}).get("runs", []):
        fits[f"{r['core']}-{r['scan_layers']}" + (f"-context{r['scan_context']}" if r["scan_context"] else "")] = r
    if shipped_fit := load("fit_scan-exact"):
        fits["bigru-2"] = shipped_fit
    cost = {r["model"]: r for r in (load("bench:bench_cores") or {}).get("results", [])}
    out = head(["core (d = 64)", "fit, 500 steps: n = 3 / 6 / 9", "1,000 steps", "psi + mu, µs", "x Deep-Sets"], 4)
    if base := cost.get("deepsets"):
        out.append(row(["deepsets (the paper's network)", "", "", f"{base['psi_mu_us_median']:.0f}",
                        f"{base['ratio_to_first']:.2f}"]))
    for key, bench, what in CORES:
        f, c = fits.get(key), cost.get(bench)
        if not f and not c:
            continue
        at = {x["step"]: x["agreement"] for x in f["curve"]} if f else {}
        cells = [" / ".join(f"{at[s][k]:.3f}" for k in "369") if s in at else "" for s in (500, 1000)]
        out.append(row([what] + cells + ([f"{c['psi_mu_us_median']:.0f}", f"{c['ratio_to_first']:.2f}"] if c
                                         else ["", ""])))
    return out


SHIPPED = ("fov360-w1", "fov180-w2", "fov360-w1-drop30", "fov360-w1-deepsets", "fov360-w1-radio", "fov360-w2-relay",
           "fov360-w3-relay")


def shipped() -> list[str]:
    """Architecture, training command, steps and time, from each manifest."""
    out = head(["model", "arch", "command (also in its `manifest.json`)", "steps", "CPU min", "wall min"], 3)
    for m in SHIPPED:
        man = load(f"models/{m}")
        if not man:
            continue
        t = man["training"]
        stages = [t]  # a fine-tuned model (--init): the run it started from, then its own
        while "init" in stages[0]:
            stages.insert(0, stages[0]["init"]["training"])
        commands = [x["command"] for x in stages]
        if "warm_start" in stages[0]:  # scripts/warm_start.py trained nothing: the run whose weights it took
            stages[0] = stages[0]["warm_start"]["source_training"]
            commands[:1] = [stages[0]["command"], f"scripts/warm_start.py {stages[0]['command'].split('--out ')[-1]}"]
        cpu = f"{t.get('cpu_s_with_init', t.get('cpu_s', 0)) / 60:.0f}" if "cpu_s" in t else ""
        out.append(row([f"`models/{m}`", man.get("arch", "deepsets"), ", then ".join(f"`{c}`" for c in commands),
                        " + ".join(f"{x['iters']:,} of {x['iters_planned']:,}" for x in stages), cpu,
                        f"{sum(x['wall_s'] for x in stages) / 60:.0f}"]))
    return out


# Runs kept for the ablation (their manifests): file, what differs from the shipped recipe
RUNS = [("run_halves-360_nodagger", "360°, w = 1, one-layer `halves` core, no DAgger, {steps[run_halves-360_nodagger]} "
         "steps"),
        ("run_bigru2-360_nodagger", "360°, w = 1, shipped core (2-layer `bigru`), no DAgger, "
         "{steps[run_bigru2-360_nodagger]} steps"),
        ("run_conv5-360_nodagger", "360°, w = 1, `conv` core (5 neighbour layers), no DAgger, "
         "{steps[run_conv5-360_nodagger]} steps"),
        ("run_bigru2s2-fov360-w1", "`fov360-w1`'s recipe with `--scan-stride 2`, since removed "
         "({cpu[run_bigru2s2-fov360-w1]} CPU minutes, not {init_cpu[models/fov360-w1]})"),
        ("run_bigru2s2-fov180-w2", "`fov180-w2`'s recipe with `--scan-stride 2`, since removed "
         "({cpu[run_bigru2s2-fov180-w2]} CPU minutes, not {cpu[models/fov180-w2]})")]


def probes() -> list[str]:
    """The closed-loop probes logged during training (paired games, seed 777), from the manifests."""
    out = head(["model", "step", "n = 3", "n = 6", "n = 9", "n = 15"], 5)
    mans = [(f"`{m}`", f"models/{m}") for m in SHIPPED] + [(fill(what), f) for f, what in RUNS]
    for name, f in mans:
        if man := load(f):
            before = (man["training"].get("init") or {}).get("evaluation") or {}  # a fine-tune: its start's probes
            for p in before.get("probes", []) + man.get("evaluation", {}).get("probes", []):
                out.append(row([name, f"{p['it']:,}"] + [f"{p['ratio'][k]:.3f}" for k in ("3", "6", "9", "15")]))
    return out


BASELINES = [("expert", "expert"), ("greedy-360", "greedy 360°"), ("greedy-180", "greedy 180°"),
             ("engineered-360", "engineered 360°")]


def baselines() -> list[str]:
    """python -m sim.demo: the expert and the baselines on the same games, and the expert's matching at t = 0."""
    d = load("docs/expert_captures")
    if not d:
        return []
    out = head(["n"] + [c for _, c in BASELINES] + ["expert matching at t = 0", "expert >= matching"],
               len(BASELINES) + 3)
    for r in d["results"]:
        games = r["games"]
        held = round(r["expert_at_least_initial_matching"] * games)
        out.append(row([r["n"]] + [f"{r['captures'][p]:.2f}" for p, _ in BASELINES]
                       + [f"{r['initial_matching']:.2f}", f"{held} of {games}"]))
    return out


# label, section of bench_sim.json, contender, its time over the first one's (the key, or None: no column)
SIM_SPEED = [("`sim.expert.assign`, one call on all {states:,} states", "assign_9v9", "assign", "time_over_assign"),
             ("plain per-state loop: closed-form values, `scipy.optimize.linear_sum_assignment`, no heading",
              "assign_9v9", "plain_loop", "time_over_assign"),
             ("`sim.expert.expert_actions` (matching and heading), one call", "expert_labels_9v9", "expert_actions",
              None),
             ("per-state loop with the heading (`solve`, `linear_sum_assignment`, `heading`, `chase`)",
              "expert_labels_9v9", "loop", None)]


def bench_sim() -> list[str]:
    """benchmarks/bench_sim.py: the matching and the expert's labels, wall and CPU time per state."""
    d = load("bench:bench_sim")
    if not d:
        return []
    out = head(["measurement", "wall µs/state", "CPU µs/state", "time / one `assign` call"], 3)
    for label, sec, who, over in SIM_SPEED:
        r = d[sec][who]
        out.append(row([label.format(states=d[sec]["states"]), r["us_per_state"], r["cpu_us_per_state"],
                        f"{r[over]:.2f}" if over else ""]))
    return out


def bench_record() -> list[str]:
    """benchmarks/bench_record.py: the same launch with and without --record, round by round."""
    d = load("bench:bench_record")
    if not d:
        return []
    out = head(["round", "order", "plain steps/s", "recorded steps/s", "ratio", "agents' CPU ms/step, plain / recorded",
                "writer CPU ms/step", "bag"], 0)
    for i, r in enumerate(d["rounds"], 1):
        p, rec = r["plain"], r["recorded"]
        bag = rec["bag"]
        out.append(row([i, " then ".join(r["order"]), f"{p['steps_per_s']:.1f}", f"{rec['steps_per_s']:.1f}",
                        f"{r['ratio']:.3f}",
                        f"{p['cpu_ms_per_step']['agents']:.2f} / {rec['cpu_ms_per_step']['agents']:.2f}",
                        f"{bag['writer_ms_per_step']:g}",
                        f"{bag['files']} files, {bag['messages']:,} messages, {bag['mb']:.2f} MB"]))
    return out


ABLATED = {"relay": "every message that arrived (as shipped)", "own only": "its own message only", "nothing": "nothing"}


def relay_ablation() -> list[str]:
    """scripts/relay_ablation.py: the relay with its psi cut off from what teammates said."""
    d = load("relay_ablation")
    if not d:
        return []
    cols = list(next(iter(d["ratio"].values())))
    out = head(["psi hears, the step before"] + [f"R = {c.split('/')[0]}, n = {c.split('/')[1]}" for c in cols],
               len(cols))
    for v, cells in d["ratio"].items():
        out.append(row([ABLATED.get(v, v)] + [cell(cells[c]) for c in cols]))
    return out


# ---- the declared tables -----------------------------------------------------------------------------------

SIZE_COLS = [("fov360-w1", "sizes_fov360-w1"), ("fov180-w2", "sizes_fov180-w2"),
             ("fov360-w1-deepsets", "sizes_fov360-w1-deepsets"), ("greedy 360°", "sizes_greedy360"),
             ("greedy 180°", "sizes_greedy180"), ("engineered 360°", "sizes_engineered")]
LARGE = [("fov360-w1", "fov360-w1"), ("fov180-w2", "fov180-w2"), ("fov360-w1-deepsets", "fov360-w1-deepsets"),
         ("greedy 360°", "greedy360"), ("greedy 180°", "greedy180"), ("engineered 360°", "engineered")]
N4 = (3, 6, 9, 15)
FOUR = [Point(str(n), f"n = {n}", (n,)) for n in N4]  # a by-file table: one column per size, one file per row


def _drops() -> list[Point]:
    ps = sorted({float(f.stem.rsplit("_", 1)[1]) for f in DOCS.glob("drop_*.json")})
    return [Point(f"{p:g}", f"{p:g}", (3, 6, 9)) for p in ps]


def _widths() -> list[Point]:
    ws = sorted({int(f.stem.rsplit("_w", 1)[1]) for f in DOCS.glob("width_*fov*_w*.json")})
    return [Point(str(w), f"w = {w}", (3, 6, 9)) for w in ws]


RANGES = ("2.0", "1.4", "1.0", "0.7", "0.5", "0.35")
RADIO = [("greedy (no messages)", "radio_greedy"), ("engineered, 1 hop", "radio_engineered_{p}"),
         ("engineered flood (relays every angle)", "radio_flood_{p}"),
         ("fov360-w1 (trained without radio)", "radio_fov360-w1_{p}"),
         ("fov360-w1-radio (radio-trained, 1 hop)", "radio_fov360-w1-radio_{p}"),
         ("fov360-w2-relay (relay, learned bytes)", "radio_fov360-w2-relay_{p}"),
         ("fov360-w3-relay (relay, relayed angles)", "radio_fov360-w3-relay_{p}")]


def radio(n: int) -> Sweep:
    """trainer eval --radio disc:R: captures / expert against the range R at one team size (greedy sends
    nothing: one file for every range)."""
    return Sweep(("policy",), [Line((label, ), pat) for label, pat in RADIO],
                 [Point(r, f"R = {r}", (n,)) for r in RANGES])


def by_latency(first: str, models: Sequence[tuple[str, str]], lats: Sequence[str]) -> Sweep:
    """Captures / expert against the latency, rows per (file prefix, name) and n = 9, 15: PREFIX_LAT. The ticks
    in the header are the latency over the file's tick_ms."""
    pre = models[0][0]

    def ticks(lat: str) -> str:
        d = load(f"{pre}_{lat}")
        t = round(d["link"]["latency_ms"] / d["tick_ms"])
        return f"{t} tick{'' if t == 1 else 's'}"

    return Sweep((first, "n"), [Line((name, str(n)), f"{p}_{{p}}", (n,)) for p, name in models for n in (9, 15)],
                 lambda: [Point(lat, f"{lat} ms ({ticks(lat)})") for lat in lats], right=len(lats) + 1)


LARGE_RECIPE = [("fov360-w1-n9", "trained on teams of up to 9 (the weights before the fine-tune)"),
                ("ft-twin", "+ 2,000 steps fine-tuned on teams of up to 9 (lr 3e-4; the stale twin)"),
                ("ft30-a", "+ 1,200 steps on teams of up to 30, --max-agents 576 (47 CPU min: over budget)")]
RELAY_RECIPE = [("fov360-w2-relay", "shipped: `--radio disc:0.3-2.0 --iters 4000` (teams of up to 9)",
                 "models/fov360-w2-relay"),
                ("relay-n12", "`--radio disc:0.5-2.0 --n-max 12 --max-agents 432 --iters 3500`", "run_relay-n12"),
                ("relay-n15", "`--radio disc:0.3-2.0 --n-max 15 --max-agents 432 --iters 2700`", "run_relay-n15"),
                ("relay-ft", "over the budget: the shipped relay, then `--init` it with `--radio disc:0.3-2.0 "
                 "--n-max 15 --max-agents 432 --dagger 1 --iters 2000 --lr 5e-4 --seed 3`", "run_relay-ft")]
TWINS = [("`fov360-w1-radio` (`--radio disc:0.3-2.0 --iters 4000`)", "radio_fov360-w1-radio"),
         ("the same command without `--radio`", "twin_w1"),
         ("`fov360-w2-relay` (`--relay --radio disc:0.3-2.0 --iters 4000`)", "radio_fov360-w2-relay"),
         ("the same command without `--radio`", "twin_relay")]
ABLATION = [("a-paper", "paper perception (absolute x, y), random states, one size per step"),
            ("b-body", "body-frame perception"),
            ("c-dagger", "+ 3 DAgger rounds on the policy's own games"),
            ("d-sizebias", "+ sizes biased to large teams"),
            ("e-mixed", "+ 4 team sizes mixed in every step (the shipped recipe)")]
STEPS = [("sizes_fov360-w1-deepsets", "deepsets + DAgger, {steps[models/fov360-w1-deepsets]} steps "
          "(`fov360-w1-deepsets`), clean links"),
         ("exp_scan5000_fov360-w1", "scan (2-layer bidirectional GRU) + bearing loss + 2 DAgger rounds, 5,000 "
          "steps (the same recipe stopped short), clean links"),
         ("sizes_fov360-w1-n9", "the same for {init_steps[models/fov360-w1]} steps, clean links"),
         ("sizes_fov360-w1", "+ {steps[models/fov360-w1]} steps on teams of up to {n_max[models/fov360-w1]} "
          "(`fov360-w1`), clean links"),
         ("dropcheck_fov360-w1_0.3", "the {init_steps[models/fov360-w1]}-step model at "
          "{drop_pct[dropcheck_fov360-w1_0.3]} message drop"),
         ("dropcheck_cd0.3_0.3", "+ comm-dropout {comm_dropout[dropcheck_cd0.3_0.3]} in training, at "
          "{drop_pct[dropcheck_cd0.3_0.3]} drop (earlier loss draws)"),
         ("dropcheck_fov360-w1-drop30_0.3", "comm-dropout {comm_dropout[models/fov360-w1-drop30]} in training "
          "instead (`fov360-w1-drop30`), at {drop_pct[dropcheck_fov360-w1-drop30_0.3]} drop")]
# file, options on top of `trainer train --fov 360 --width 1 --dagger 6` (arch deepsets), steps. The exp_ runs'
# manifests were not kept, so their steps are typed here: the one kind of figure no file holds.
VARIANTS = [("sizes_fov360-w1-deepsets", "`--seed 1 --iters 20000`, stopped at {steps[models/fov360-w1-deepsets]}: "
             "`fov360-w1-deepsets`", "{steps[models/fov360-w1-deepsets]}"),
            ("exp_l4", "`--seed 3 --layers 4`", "13,000"),
            ("exp_l5", "`--seed 3 --layers 5`", "10,000"),
            ("exp_b1024", "`--seed 3 --batch 1024 --lr 0.002`", "6,000"),
            ("exp_nmax12", "`--seed 3 --n-max 12`", "15,000"),
            ("exp_nmax12s1", "`--seed 1 --n-max 12`", "15,000"),
            ("exp_nmax15", "`--seed 3 --n-max 15`", "12,000"),
            ("exp_nmax15s5", "`--seed 5 --n-max 15`", "12,000"),
            ("exp_nmax15s7", "`--seed 7 --n-max 15`", "12,000"),
            ("exp_fov180-w2", "180°, w = 2: `--fov 180 --width 2 --seed 1 --iters 20000`, stopped at 15,001",
             "15,001"),
            ("exp_nmax15_fov180", "180°, w = 2: `--fov 180 --width 2 --seed 3 --n-max 15`", "12,000")]

TABLES = [
    Table("headline", "Mean captures per game against team size: expert, shipped models, baselines.",
          BySize("n", [Col("expert", ("sizes_expert",), "expert_captures", ".2f")]
                 + [Col(c, (f,), "policy_captures", ".2f") for c, f in SIZE_COLS])),
    Table("sizes", "Captures / expert against team size, with the expert's captures for scale.",
          BySize("n", [Col("expert captures", ("sizes_expert",), "expert_captures", ".2f")]
                 + [Col(c, (f,)) for c, f in SIZE_COLS], sizes="first")),
    Table("large", "Teams larger than any trained on: captures / expert, with the games and the expert's mean.",
          BySize("n", [Col("games", ("large20-30_fov360-w1", "large45-60_fov360-w1"), "games", "d"),
                       Col("expert captures", ("large20-30_fov360-w1", "large45-60_fov360-w1"), "expert_captures",
                           ".2f")]
                 + [Col(c, (f"large20-30_{m}", f"large45-60_{m}")) for c, m in LARGE], sizes=(20, 30, 45, 60),
                 n_left=True)),
    Table("fit", "scripts/fit_scan.sh: per-step agreement with the expert on held-out random placements.",
          Custom(fit)),
    Table("steps", "Closed loop, held-out paired games: the steps from the paper's network to the shipped ones.",
          Sweep(("step (360°, w = 1)",), [Line((what,), f) for f, what in STEPS], FOUR)),
    Table("dropcheck", "At 30 % message drop: the comm-dropout model against the same model trained without it.",
          BySize("n", [Col("fov360-w1", ("dropcheck_fov360-w1_0.3",)),
                       Col("fov360-w1-drop30", ("dropcheck_fov360-w1-drop30_0.3",))], sizes="first", mean_row=True)),
    Table("drop", "trainer eval --drop p: captures / expert at n = 3 / 6 / 9 against the message drop rate.",
          Sweep(("drop",), [Line((m,), f"drop_{m}_{{p}}") for m in ("fov360-w1", "fov360-w1-drop30")], _drops,
                fmt=".2f")),
    Table("runtime-drop", "agentnet launch scenarios/drop-sweep.toml: captures, measured drop and bytes per message.",
          Custom(runtime_drop)),
    Table("width", "sweeps/width-scan*.toml and width.toml: captures / expert at n = 3 / 6 / 9 by width.",
          Sweep(("network, fov",), [Line((f"{net}, {fov}°",), f"{pre}fov{fov}_w{{p}}")
                                    for net, pre in (("scan", "width_scan_"), ("Deep-Sets", "width_"))
                                    for fov in (360, 180)], _widths, fmt=".2f")),
    Table("ablation", "sweeps/ablation.toml: each variant adds one ingredient to the one before.",
          Sweep(("variant (360°, w = 1, 3,000 steps, cumulative)",),
                [Line((f"{name}: {what}",), f"ablation_{name}") for name, what in ABLATION], FOUR)),
    Table("variants", "Longer, deeper, bigger batches, larger training teams: captures / expert.",
          Sweep(("variant", "results file", "steps"), [Line((what, f"`{f}.json`", steps), f)
                                                       for f, what, steps in VARIANTS], FOUR, right=5)),
    Table("policy-cost", "benchmarks/bench_policy.py: one agent's psi + mu call at 15 vs 15, each backend.",
          Custom(policy_cost)),
    Table("bench-sim", "benchmarks/bench_sim.py: the expert's matching and labels, per state.", Custom(bench_sim)),
    Table("bench-record", "benchmarks/bench_record.py: what recording costs, round by round.", Custom(bench_record)),
    Table("cores", "The scan cores side by side: fit with exact teammate angles and the cost of a call.",
          Custom(cores)),
    Table("shipped", "The shipped models: architecture, training command, steps and time.", Custom(shipped)),
    Table("probes", "The closed-loop probes logged during training, from the manifests.", Custom(probes)),
    Table("baselines", "python -m sim.demo: the expert and the baselines on the same games.", Custom(baselines)),
    Table("radio-9", "trainer eval --radio disc:R at n = 9.", radio(9)),
    Table("radio-15", "trainer eval --radio disc:R at n = 15.", radio(15)),
    Table("radio-twins", "The radio models against their twins trained without a radio.",
          Sweep(("model",), [Line((what,), f"{pre}_{{p}}") for what, pre in TWINS],
                [Point("1.0", "R = 1.0, n = 9", (9,)), Point("1.0", "n = 15", (15,)),
                 Point("0.7", "R = 0.7, n = 9", (9,)), Point("0.7", "n = 15", (15,))])),
    Table("relay-ablation", "The relay with its psi cut off from what teammates said.", Custom(relay_ablation)),
    Table("latency", "trainer eval --latency-ms L --tick-ms 20 --max-age 10: captures / expert by latency.",
          by_latency("model", [(f"latency_{m}", m) for m in ("fov360-w1", "fov180-w2")],
                     ("0", "20", "40", "60", "100", "140", "200"))),
    Table("stale", "sweeps/stale.toml: the stale-trained fine-tune against its twin, by latency.",
          by_latency("fine-tune of fov360-w1", [("stale_twin", "twin: fresh messages"),
                                                ("stale_stale", "stale: 0-200 ms latency"),
                                                ("stale_stale-nobear", "stale, no bearing loss")],
                     ("0", "100", "200"))),
    Table("large-recipe", "sweeps/large-tune.toml: captures / expert at n = 30 and 60 on the tuning seed.",
          Sweep(("fov360-w1's first weights",), [Line((what,), f"tune_{name}_{{p}}") for name, what in LARGE_RECIPE],
                [Point(str(n), f"n = {n} ({{games[tune_fov360-w1-n9_{n}]}} games)", (n,)) for n in (30, 60)])),
    Table("relay-recipe", "Relay recipes: captures / expert at n = 9 / 15 under a disc radio, tuning seed.",
          Sweep(("relay recipe (`--fov 360 --width 2 --relay` plus)", "CPU min"),
                [Line((what, f"{{cpu[{man}]}}"), f"tune_{name}_{{p}}") for name, what, man in RELAY_RECIPE],
                [Point(r, f"R = {r}", (9, 15)) for r in ("2.0", "1.0", "0.7")], right=4)),
]
BY_NAME = {t.name: t for t in TABLES}


def render(name: str) -> list[str]:
    return BY_NAME[name].kind.render()


def pages(root: Path = ROOT) -> list[Path]:
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def check(write: bool = False, root: Path = ROOT) -> int:
    """Compare every marked table in the pages under `root` with what the files give; with write, rewrite
    those that differ. Returns the exit status: 1 when a table differs or a marker names no table."""
    bad = 0
    cache: dict[str, list[str]] = {}
    for page in pages(root):
        lines = page.read_text().splitlines()
        changed = False
        i = 0
        while i < len(lines):
            line = lines[i]
            i += 1
            if not line.startswith(MARK):
                continue
            name = line[len(MARK):].split()[0]
            at = f"{page.relative_to(root)}:{i}"
            if name not in BY_NAME:
                print(f"{at}: unknown table {name!r} (known: {', '.join(BY_NAME)})")
                bad += 1
                continue
            j = i
            while j < len(lines) and lines[j].startswith("|"):
                j += 1
            want = cache[name] if name in cache else cache.setdefault(name, render(name))
            if lines[i:j] != want:
                if write:
                    lines[i:j] = want
                    changed = True
                    print(f"{at}: table {name!r} rewritten")
                else:
                    print(f"{at}: table {name!r} is not what its files give; expected:\n" + "\n".join(want) + "\n")
                    bad += 1
        if changed:
            page.write_text("\n".join(lines) + "\n")
    print(f"FAIL: {bad} table(s) differ" if bad else "ok: every marked table matches its files")
    return 1 if bad else 0


def main(args: list[str]) -> int:
    if args in (["--check"], ["--write"]):
        return check(write=args == ["--write"])
    unknown = [a for a in args if a not in BY_NAME]
    if unknown:
        print(f"unknown table(s) {unknown}; known: {', '.join(BY_NAME)}, or --check / --write", file=sys.stderr)
        return 2
    for name in args or BY_NAME:
        print(f"{MARK}{name} -->")
        print("\n".join(render(name)))
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
