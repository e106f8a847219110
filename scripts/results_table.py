"""Markdown tables from the evaluation files in results/ (`trainer eval --json`, `agentnet launch --json`)
and docs/expert_captures.json (`python -m sim.demo`). The tables in README.md and docs/*.md are these.

    python scripts/results_table.py                  # every table
    python scripts/results_table.py headline drop    # the named ones
    python scripts/results_table.py --check          # README.md and docs/*.md hold exactly these tables
    python scripts/results_table.py --write          # rewrite the marked tables that differ

In a page, a generated table starts on the line after `<!-- results_table.py NAME -->`. --check
regenerates every such table from the files and exits 1, printing the table it expected, when a page
differs (after new results, paste the printed table in). It also fails on an unknown NAME.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
folder = ROOT / "results" / "docs"
bench = ROOT / "results" / "benchmarks"
MARK = "<!-- results_table.py "


def load(name: str) -> dict | None:
    f = folder / f"{name}.json"
    return json.loads(f.read_text()) if f.exists() else None


def by_n(d: dict | None, key: str = "ratio") -> dict[int, float]:
    return {r["n"]: r[key] for r in d["results"]} if d else {}


def row(cells) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def head(cells, right: int) -> list[str]:
    """Header and rule: the first len(cells) - right columns left-aligned, the rest right-aligned."""
    return [row(cells), "|" + "---|" * (len(cells) - right) + "---:|" * right]


# name in the tables, results file, which mean it holds (expert or policy)
SIZES = [("expert", "sizes_expert", "expert"),
         ("fov360-w1", "sizes_fov360-w1", "policy"), ("fov180-w2", "sizes_fov180-w2", "policy"),
         ("fov360-w1-deepsets", "sizes_fov360-w1-deepsets", "policy"),
         ("greedy 360°", "sizes_greedy360", "policy"), ("greedy 180°", "sizes_greedy180", "policy"),
         ("engineered 360°", "sizes_engineered", "policy")]
LARGE = (("fov360-w1", "fov360-w1"), ("fov180-w2", "fov180-w2"), ("fov360-w1-deepsets", "fov360-w1-deepsets"),
         ("greedy 360°", "greedy360"), ("greedy 180°", "greedy180"), ("engineered 360°", "engineered"))


def headline() -> list[str]:
    """Mean captures per game against team size: expert, shipped models, baselines."""
    cols = [(c, load(f), k) for c, f, k in SIZES]
    cols = [(c, d, k) for c, d, k in cols if d]
    means = [by_n(d, f"{k}_captures") for _, d, k in cols]
    out = head(["n"] + [c for c, _, _ in cols], len(cols) + 1)
    for n in sorted(set().union(*means)):
        out.append(row([n] + [f"{m[n]:.2f}" if n in m else "" for m in means]))
    return out


def sizes() -> list[str]:
    """Captures / expert captures against team size, with the expert's captures for scale."""
    expert = by_n(load("sizes_expert"), "expert_captures")
    cols = [(c, by_n(load(f))) for c, f, k in SIZES if k == "policy" and load(f)]
    out = head(["n", "expert captures"] + [c for c, _ in cols], len(cols) + 2)
    for n in sorted(expert):
        out.append(row([n, f"{expert[n]:.2f}"] + [f"{r[n]:.3f}" if n in r else "" for _, r in cols]))
    return out


def large() -> list[str]:
    """Teams larger than any trained on: captures / expert at n = 20, 30, 45 and 60, with the expert's mean."""
    runs = {m: {r["n"]: r for f in ("large20-30", "large45-60") if (d := load(f"{f}_{m}")) for r in d["results"]}
            for _, m in LARGE}
    out = head(["n", "games", "expert captures"] + [c for c, _ in LARGE], len(LARGE) + 2)
    for n in (20, 30, 45, 60):
        got = [runs[m][n] for _, m in LARGE if n in runs[m]]
        if got:
            out.append(row([n, got[0]["games"], f"{got[0]['expert_captures']:.2f}"]
                           + [f"{runs[m][n]['ratio']:.3f}" if n in runs[m] else "" for _, m in LARGE]))
    return out


# fit_ceiling variant, what it is
FIT = [("learned", "deepsets, learned 1-byte message (the paper's network)"),
       ("scan-exact", "scan, teammate bearings exact (message byte 0 = the sender's angle)"),
       ("scan-unshaped", "scan, learned 1-byte message, nothing shapes it"),
       ("scan", "scan, learned 1-byte message + training-only bearing loss (the shipped recipe)")]
# The FIT scan rows use the shipped core (scripts/fit_scan.sh); the other cores are in results/fit_cores.json.


def fit() -> list[str]:
    """scripts/fit_scan.sh: per-step agreement with the expert on held-out random placements."""
    curves = {v: load(f"fit_{v}") for v, _ in FIT}
    steps = sorted({c["step"] for d in curves.values() if d for c in d["curve"]})
    out = head(["variant (360°, random states, no DAgger)"] + [f"{s:,} steps: n = 3 / 6 / 9" for s in steps],
               len(steps))
    for v, what in FIT:
        d = curves[v]
        if not d:
            continue
        at = {c["step"]: c["agreement"] for c in d["curve"]}
        out.append(row([f"{v}: {what}"] + [" / ".join(f"{at[s][k]:.3f}" for k in ("3", "6", "9")) if s in at else ""
                                           for s in steps]))
    return out


# results file, what the step is
STEPS = [("sizes_fov360-w1-deepsets", "deepsets + DAgger, 15,001 steps (`fov360-w1-deepsets`), clean links"),
         ("exp_scan5000_fov360-w1", "scan (2-layer bidirectional GRU) + bearing loss + 2 DAgger rounds, 5,000 "
                                    "steps (the same recipe stopped short), clean links"),
         ("sizes_fov360-w1-n9", "the same for 6,800 steps, clean links"),
         ("sizes_fov360-w1", "+ 900 steps on teams of up to 30 (`fov360-w1`), clean links"),
         ("dropcheck_fov360-w1_0.3", "the 6,800-step model at 30 % message drop"),
         ("dropcheck_cd0.3_0.3", "+ comm-dropout 0.3 in training, at 30 % drop (earlier loss draws)"),
         ("dropcheck_fov360-w1-drop30_0.3", "comm-dropout 0.5 in training instead (`fov360-w1-drop30`), at 30 % drop")]


def steps() -> list[str]:
    """Closed loop, 200 held-out paired games per size: the steps from the paper's network to the shipped ones."""
    out = head(["step (360°, w = 1)", "n = 3", "n = 6", "n = 9", "n = 15"], 4)
    for f, what in STEPS:
        d = load(f)
        if d:
            out.append(row([what] + _four(by_n(d))))
    return out


def dropcheck() -> list[str]:
    """At 30 % message drop: the comm-dropout model against the same model trained without it."""
    plain, d30 = by_n(load("dropcheck_fov360-w1_0.3")), by_n(load("dropcheck_fov360-w1-drop30_0.3"))
    out = head(["n", "fov360-w1", "fov360-w1-drop30"], 3)
    for n in sorted(plain):
        out.append(row([n, f"{plain[n]:.3f}", f"{d30[n]:.3f}" if n in d30 else ""]))
    if plain and d30:
        out.append(row(["mean", f"{sum(plain.values()) / len(plain):.3f}", f"{sum(d30.values()) / len(d30):.3f}"]))
    return out


def _three(r: dict[int, float], ns=(3, 6, 9)) -> str:
    return " / ".join(f"{r[n]:.2f}" for n in ns)


def drop() -> list[str]:
    """trainer eval --drop p: ratio to the expert at n = 3 / 6 / 9 against the message drop rate."""
    drops = sorted({float(f.stem.rsplit("_", 1)[1]) for f in folder.glob("drop_*.json")})
    out = head(["drop"] + [f"{p:g}" for p in drops], len(drops))
    for m in ("fov360-w1", "fov360-w1-drop30"):
        cells = []
        for p in drops:
            d = load(f"drop_{m}_{p:g}")
            cells.append(_three(by_n(d)) if d else "")
        out.append(row([m] + cells))
    return out


def runtime_drop() -> list[str]:
    """agentnet launch scenarios/drop-sweep.toml: mean captures per game against the drop rate, and
    the drop rate the links measured."""
    reps = {m: json.loads((folder / "runtime" / f"drop-{f}.json").read_text())
            for m, f in (("fov360-w1", "plain"), ("fov360-w1-drop30", "drop30"))
            if (folder / "runtime" / f"drop-{f}.json").exists()}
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


def width() -> list[str]:
    """scripts/width_sweep_scan.sh (scan) and scripts/width_sweep.sh (Deep-Sets): ratio to the expert at
    n = 3 / 6 / 9 against the message width."""
    nets = (("scan", "width_scan_"), ("Deep-Sets", "width_"))
    widths = {(net, fov, w): load(f"{pre}fov{fov}_w{w}") for net, pre in nets for fov in (360, 180) for w in range(8)}
    ws = sorted({w for (_, _, w), d in widths.items() if d})
    out = head(["network, fov"] + [f"w = {w}" for w in ws], len(ws))
    for net, _ in nets:
        for fov in (360, 180):
            cells = [_three(by_n(widths[(net, fov, w)])) if widths[(net, fov, w)] else "" for w in ws]
            if any(cells):
                out.append(row([f"{net}, {fov}°"] + cells))
    return out


ABLATION = [("a-paper", "paper perception (absolute x, y), random states, one size per step"),
            ("b-body", "body-frame perception"),
            ("c-dagger", "+ 3 DAgger rounds on the policy's own games"),
            ("d-sizebias", "+ sizes biased to large teams"),
            ("e-mixed", "+ 4 team sizes mixed in every step (the shipped recipe)")]


def _four(r: dict[int, float], ns=(3, 6, 9, 15)) -> list[str]:
    return [f"{r[n]:.3f}" if n in r else "" for n in ns]


def ablation() -> list[str]:
    """scripts/ablation.sh: each variant adds one ingredient to the one before."""
    out = head(["variant (360°, w = 1, 3,000 steps, cumulative)", "n = 3", "n = 6", "n = 9", "n = 15"], 4)
    for name, what in ABLATION:
        out.append(row([f"{name}: {what}"] + _four(by_n(load(f"ablation_{name}")))))
    return out


# results file, options on top of `trainer train --fov 360 --width 1 --dagger 6` (arch deepsets), steps
VARIANTS = [("sizes_fov360-w1-deepsets", "`--seed 1 --iters 20000`, stopped at 15,001: `fov360-w1-deepsets`", "15,001"),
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


def variants() -> list[str]:
    """Longer, deeper, bigger batches, larger training teams: ratio to the expert, 200 games per size."""
    out = head(["variant", "results file", "steps", "n = 3", "n = 6", "n = 9", "n = 15"], 5)
    for f, what, steps in VARIANTS:
        d = load(f)
        if d:
            out.append(row([what, f"`{f}.json`", steps] + _four(by_n(d))))
    return out


def policy_cost() -> list[str]:
    """benchmarks/bench_policy.py: one agent's psi + mu call at 15 vs 15, median of rounds."""
    f = bench / "bench_policy.json"
    if not f.exists():
        return []
    d = json.loads(f.read_text())
    out = head(["model", "arch", "µs per call (median)", "min - max of rounds", "ratio to the first"], 3)
    for r in d["results"]:
        out.append(row([f"`{r['model']}`", r.get("core", r["arch"]), f"{r['psi_mu_us_median']:.0f}",
                        f"{r['min']:.0f} - {r['max']:.0f}", f"{r['ratio_to_first']:.2f}"]))
    return out


def cores() -> list[str]:
    """The scan cores side by side: per-step fit with exact teammate angles (results/fit_cores.json, and the
    shipped core's results/fit_scan-exact.json) and the cost of one psi + mu call (results/bench_cores.json)."""
    fits: dict[str, dict] = {}
    for r in (load("fit_cores") or {}).get("runs", []):
        fits[f"{r['core']}-{r['scan_layers']}" + (f"-context{r['scan_context']}" if r["scan_context"] else "")] = r
    shipped = load("fit_scan-exact")
    if shipped:
        fits["bigru-2"] = shipped
    cost = {r["model"]: r for r in (json.loads((bench / "bench_cores.json").read_text()) if (bench / "bench_cores.json").exists() else {}).get("results", [])}
    names = [("halves-1", "halves", "halves: two GRU sweeps that end at the agent, 1 layer"),
             ("halves-1-context2", "halves-context2", "halves + 2 neighbour layers (+-1, +-2) before it"),
             ("halves-1-context3", "halves-context3", "halves + 3 neighbour layers (+-1, +-2, +-4) before it"),
             ("mingru-2", "mingru-2", "mingru: 2 bidirectional minGRU layers, no step loop"),
             ("mingru-3", "mingru-3", "mingru, 3 layers"),
             ("bigru-2", "bigru-2", "bigru: 2 bidirectional GRU layers (the shipped core)"),
             ("bigru-2-stride2", "bigru-2-stride2", "bigru, stride 2: neighbours in pairs, half the steps"),
             ("conv-5", "conv-5", "conv: 5 neighbour layers (+-1 .. +-16), no step loop")]
    out = head(["core (d = 64)", "fit, 500 steps: n = 3 / 6 / 9", "1,000 steps", "psi + mu, µs", "x Deep-Sets"], 4)
    base = cost.get("deepsets")
    if base:
        out.append(row(["deepsets (the paper's network)", "", "", f"{base['psi_mu_us_median']:.0f}", "1.00"]))
    for key, bname, what in names:
        f, c = fits.get(key), cost.get(bname)
        if not f and not c:
            continue
        at = {x["step"]: x["agreement"] for x in f["curve"]} if f else {}
        cells = [" / ".join(f"{at[s][k]:.3f}" for k in "369") if s in at else "" for s in (500, 1000)]
        out.append(row([what] + cells + ([f"{c['psi_mu_us_median']:.0f}", f"{c['ratio_to_first']:.2f}"] if c
                                         else ["", ""])))
    return out


SHIPPED = ("fov360-w1", "fov180-w2", "fov360-w1-drop30", "fov360-w1-deepsets", "fov360-w1-radio", "fov360-w2-relay")


def shipped() -> list[str]:
    """The shipped models: architecture, training command, steps and time, from each manifest."""
    out = head(["model", "arch", "command (also in its `manifest.json`)", "steps", "CPU min", "wall min"], 3)
    for m in SHIPPED:
        f = ROOT / "models" / m / "manifest.json"
        if not f.exists():
            continue
        man = json.loads(f.read_text())
        t = man["training"]
        stages = [t]  # a fine-tuned model (--init): the run it started from, then its own
        while "init" in stages[0]:
            stages.insert(0, stages[0]["init"]["training"])
        cpu = f"{t.get('cpu_s_with_init', t.get('cpu_s', 0)) / 60:.0f}" if "cpu_s" in t else ""
        commands = ", then ".join(f"`{x['command']}`" for x in stages)
        out.append(row([f"`models/{m}`", man.get("arch", "deepsets"), commands,
                        " + ".join(f"{x['iters']:,} of {x['iters_planned']:,}" for x in stages), cpu,
                        f"{sum(x['wall_s'] for x in stages) / 60:.0f}"]))
    return out


# Runs kept for the ablation (their manifests, copied into results/): name, what differs from the shipped recipe
RUNS = [("run_halves-360_nodagger", "360°, w = 1, one-layer `halves` core, no DAgger, 2,500 steps"),
        ("run_bigru2-360_nodagger", "360°, w = 1, shipped core (2-layer `bigru`), no DAgger, 2,500 steps"),
        ("run_conv5-360_nodagger", "360°, w = 1, `conv` core (5 neighbour layers), no DAgger, 2,500 steps"),
        ("run_bigru2s2-fov360-w1",
         "`fov360-w1`'s recipe with `--scan-stride 2`, since removed (38 CPU minutes, not 54)"),
        ("run_bigru2s2-fov180-w2",
         "`fov180-w2`'s recipe with `--scan-stride 2`, since removed (30 CPU minutes, not 42)")]


def probes() -> list[str]:
    """The closed-loop probes logged during training (60 paired games per size, seed 777), from the manifests."""
    out = head(["model", "step", "n = 3", "n = 6", "n = 9", "n = 15"], 5)
    mans = [(f"`{m}`", ROOT / "models" / m / "manifest.json") for m in SHIPPED]
    mans += [(what, folder / f"{f}.json") for f, what in RUNS]
    for name, f in mans:
        if f.exists():
            man = json.loads(f.read_text())
            before = (man["training"].get("init") or {}).get("evaluation") or {}  # a fine-tune: its start's probes
            for p in before.get("probes", []) + man.get("evaluation", {}).get("probes", []):
                out.append(row([name, f"{p['it']:,}"] + [f"{p['ratio'][k]:.3f}" for k in ("3", "6", "9", "15")]))
    return out


def baselines() -> list[str]:
    """python -m sim.demo --games 200 --seed 7: the expert and the baselines on the same games, and the
    size of the expert's matching at the start (docs/expert_captures.json)."""
    f = ROOT / "docs" / "expert_captures.json"
    if not f.exists():
        return []
    d = json.loads(f.read_text())
    pols = [("expert", "expert"), ("greedy-360", "greedy 360°"), ("greedy-180", "greedy 180°"),
            ("engineered-360", "engineered 360°")]
    out = head(["n"] + [c for _, c in pols] + ["expert matching at t = 0", "expert >= matching"], len(pols) + 3)
    for r in d["results"]:
        games = r["games"]
        held = round(r["expert_at_least_initial_matching"] * games)
        out.append(row([r["n"]] + [f"{r['captures'][p]:.2f}" for p, _ in pols]
                       + [f"{r['initial_matching']:.2f}", f"{held} of {games}"]))
    return out


RANGES = ("2.0", "1.4", "1.0", "0.7", "0.5", "0.35")
RADIO_ROWS = [("greedy (no messages)", "greedy"), ("engineered, 1 hop", "engineered"),
              ("engineered flood (relays every angle)", "flood"),
              ("fov360-w1 (trained without radio)", "fov360-w1"),
              ("fov360-w1-radio (radio-trained, 1 hop)", "fov360-w1-radio"),
              ("fov360-w2-relay (relay)", "fov360-w2-relay")]


def radio(n: int = 9) -> list[str]:
    """trainer eval --radio disc:R: captures / expert against the range R, at one team size."""
    out = head(["policy"] + [f"R = {r}" for r in RANGES], len(RANGES))
    for label, name in RADIO_ROWS:
        if name == "greedy":
            d = load("radio_greedy")
            cells = [f"{by_n(d)[n]:.3f}" if d and n in by_n(d) else ""] * len(RANGES)
        else:
            cells = []
            for r in RANGES:
                d = load(f"radio_{name}_{r}")
                cells.append(f"{by_n(d)[n]:.3f}" if d and n in by_n(d) else "")
        if any(cells):
            out.append(row([label] + cells))
    return out


LATENCIES = ("0", "20", "40", "60", "100", "140", "200")


def by_latency(first: str, models: tuple[tuple[str, str], ...], lats: tuple[str, ...]) -> list[str]:
    """Captures / expert against the latency (20 ms ticks), per (results file prefix, row name) and n = 9, 15:
    results/PREFIX_LAT.json."""
    cols = [f"{lat} ms ({int(lat) // 20} tick{'' if lat == '20' else 's'})" for lat in lats]
    out = head([first, "n"] + cols, len(lats) + 1)
    for prefix, name in models:
        for n in (9, 15):
            got = [by_n(load(f"{prefix}_{lat}")) for lat in lats]
            cells = [f"{r[n]:.3f}" if n in r else "" for r in got]
            if any(cells):
                out.append(row([name, n] + cells))
    return out


def latency() -> list[str]:
    """trainer eval --latency-ms L --tick-ms 20 --max-age 10: captures / expert against the latency."""
    return by_latency("model", tuple((f"latency_{m}", m) for m in ("fov360-w1", "fov180-w2")), LATENCIES)


def stale() -> list[str]:
    """scripts/stale_training.sh: the stale-trained fine-tune against its twin, captures / expert by latency."""
    return by_latency("fine-tune of fov360-w1", (("stale_twin", "twin: fresh messages"),
                                                 ("stale_stale", "stale: 0-200 ms latency"),
                                                 ("stale_stale-nobear", "stale, no bearing loss")), ("0", "100", "200"))


# scripts/large_training.sh: results/tune_NAME_30.json and _60.json (tuning seed 555), what NAME is
LARGE_RECIPE = (("fov360-w1-n9", "trained on teams of up to 9 (the weights before the fine-tune)"),
                ("ft-twin", "+ 2,000 steps fine-tuned on teams of up to 9 (lr 3e-4; the stale twin)"),
                ("ft30-a", "+ 1,200 steps on teams of up to 30, --max-agents 576 (47 CPU min: over budget)"))


def large_recipe() -> list[str]:
    """scripts/large_training.sh: captures / expert at n = 30 and 60 on the tuning seed 555."""
    out = head(["fov360-w1's first weights", "n = 30 (30 games)", "n = 60 (10 games)"], 2)
    for name, what in LARGE_RECIPE:
        got = [by_n(load(f"tune_{name}_{n}")).get(n) for n in (30, 60)]
        if any(g is not None for g in got):
            out.append(row([what] + ["" if g is None else f"{g:.3f}" for g in got]))
    return out


# Relay recipes on the tuning seed: results file suffix, what differs from the shipped relay's command, its manifest
RELAY_RECIPE = [("fov360-w2-relay", "shipped: `--radio disc:0.3-2.0 --iters 4000` (teams of up to 9)",
                 ROOT / "models" / "fov360-w2-relay" / "manifest.json"),
                ("relay-n12", "`--radio disc:0.5-2.0 --n-max 12 --max-agents 432 --iters 3500`",
                 folder / "run_relay-n12.json"),
                ("relay-n15", "`--radio disc:0.3-2.0 --n-max 15 --max-agents 432 --iters 2700`",
                 folder / "run_relay-n15.json"),
                ("relay-ft", "over the budget: the shipped relay, then `--init` it with `--radio disc:0.3-2.0 "
                 "--n-max 15 --max-agents 432 --dagger 1 --iters 2000 --lr 5e-4 --seed 3`",
                 folder / "run_relay-ft.json")]


TUNE_RANGES = ("2.0", "1.0", "0.7")


def relay_recipe() -> list[str]:
    """Relay recipes: captures / expert at n = 9 / 15 under a disc radio, tuning seed 555, 100 games per point."""
    out = head(["relay recipe (`--fov 360 --width 2 --relay` plus)", "CPU min"]
               + [f"R = {r}" for r in TUNE_RANGES], 4)
    for name, what, man in RELAY_RECIPE:
        cells = []
        for r in TUNE_RANGES:
            got = by_n(load(f"tune_{name}_{r}"))
            cells.append(" / ".join(f"{got[n]:.3f}" for n in (9, 15)) if 9 in got and 15 in got else "")
        t = json.loads(man.read_text())["training"] if man.exists() else {}
        cpu = f"{t.get('cpu_s_with_init', t['cpu_s']) / 60:.0f}" if t else ""  # a fine-tune counts its start
        if any(cells):
            out.append(row([what, cpu] + cells))
    return out


def relay_ablation() -> list[str]:
    """The relay with its psi cut off from what teammates said (scripts/relay_ablation.py), tuning seed 555."""
    d = load("relay_ablation")
    if not d:
        return []
    cols = list(next(iter(d["ratio"].values())))
    out = head(["psi hears, the step before"] + [f"R = {c.split('/')[0]}, n = {c.split('/')[1]}" for c in cols],
               len(cols))
    what = {"relay": "every message that arrived (as shipped)", "own only": "its own message only",
            "nothing": "nothing"}
    for v, cells in d["ratio"].items():
        out.append(row([what.get(v, v)] + [f"{cells[c]:.3f}" for c in cols]))
    return out


TWINS = [("`fov360-w1-radio` (`--radio disc:0.3-2.0 --iters 4000`)", "radio_fov360-w1-radio"),
         ("the same command without `--radio`", "twin_w1"),
         ("`fov360-w2-relay` (`--relay --radio disc:0.3-2.0 --iters 4000`)", "radio_fov360-w2-relay"),
         ("the same command without `--radio`", "twin_relay")]


def radio_twins() -> list[str]:
    """The radio models against their twins trained without a radio: held out, 200 games, disc R = 1.0, 0.7."""
    out = head(["model", "R = 1.0, n = 9", "n = 15", "R = 0.7, n = 9", "n = 15"], 4)
    for what, prefix in TWINS:
        cells = [f"{by_n(d)[n]:.3f}" if (d := load(f"{prefix}_{r}")) and n in by_n(d) else ""
                 for r in ("1.0", "0.7") for n in (9, 15)]
        if any(cells):
            out.append(row([what] + cells))
    return out


TABLES = {"large-recipe": large_recipe, "relay-recipe": relay_recipe, "radio-twins": radio_twins,
          "relay-ablation": relay_ablation,
          "headline": headline, "sizes": sizes, "dropcheck": dropcheck, "drop": drop,
          "runtime-drop": runtime_drop, "width": width, "ablation": ablation, "large": large, "fit": fit,
          "steps": steps, "shipped": shipped,
          "policy-cost": policy_cost, "cores": cores, "probes": probes,
          "variants": variants, "baselines": baselines,
          "radio-9": lambda: radio(9), "radio-15": lambda: radio(15), "latency": latency,
          "stale": stale}


def pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def check(write: bool = False) -> int:
    """Compare every marked table with what results/ gives; with write, rewrite those that differ."""
    bad = 0
    for page in pages():
        lines = page.read_text().splitlines()
        changed = False
        i = 0
        while i < len(lines):
            line = lines[i]
            i += 1
            if not line.startswith(MARK):
                continue
            name = line[len(MARK):].split()[0]
            where = f"{page.relative_to(ROOT)}:{i}"
            if name not in TABLES:
                print(f"{where}: unknown table {name!r} (known: {', '.join(TABLES)})")
                bad += 1
                continue
            j = i
            while j < len(lines) and lines[j].startswith("|"):
                j += 1
            want = TABLES[name]()
            if lines[i:j] != want:
                if write:
                    lines[i:j] = want
                    changed = True
                    print(f"{where}: table {name!r} rewritten")
                else:
                    print(f"{where}: table {name!r} is not what results/ gives; expected:\n" + "\n".join(want) + "\n")
                    bad += 1
        if changed:
            page.write_text("\n".join(lines) + "\n")
    print(f"FAIL: {bad} table(s) differ" if bad else "ok: every marked table matches results/")
    return 1 if bad else 0


if __name__ == "__main__":
    args = sys.argv[1:]
    if args in (["--check"], ["--write"]):
        sys.exit(check(write=args == ["--write"]))
    unknown = [a for a in args if a not in TABLES]
    if unknown:
        sys.exit(f"unknown table(s) {unknown}; known: {', '.join(TABLES)}, or --check")
    for name in args or TABLES:
        print(f"{MARK}{name} -->")
        print("\n".join(TABLES[name]()))
        print()
