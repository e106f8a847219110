"""Markdown tables from results/*.json (trainer eval --json): captures vs team size, the
issue's ratio checks, and the drop sweep.

    python scripts/results_table.py [results]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

folder = Path(sys.argv[1] if len(sys.argv) > 1 else "results")


def load(name: str) -> dict | None:
    f = folder / f"{name}.json"
    return json.loads(f.read_text()) if f.exists() else None


cols = [("expert", "sizes_expert", "expert"), ("learned 360 w1", "sizes_fov360-w1", "policy"),
        ("learned 360 w1-n15", "sizes_fov360-w1-n15", "policy"), ("learned 180 w2", "sizes_fov180-w2", "policy"),
        ("learned 180 w2-n15", "sizes_fov180-w2-n15", "policy"),
        ("greedy 360", "sizes_greedy360", "policy"),
        ("greedy 180", "sizes_greedy180", "policy"), ("engineered 360", "sizes_engineered", "policy")]
data = {c: load(f) for c, f, _ in cols}
have = [(c, k) for c, _, k in cols if data[c]]
learned = [c for c, _ in have if c.startswith("learned")]
ratio_heads = [f"ratio {c.removeprefix('learned ')}" for c in learned]
print("| n | " + " | ".join(c for c, _ in have) + " | " + " | ".join(ratio_heads) + " |")
print("|---:|" + "---:|" * (len(have) + len(learned)))
for i in range(15):
    row, n = [], None
    for c, k in have:
        r = data[c]["results"][i] if i < len(data[c]["results"]) else None
        if r:
            n = r["n"]
            row.append(f"{r['expert_captures' if k == 'expert' else 'policy_captures']:.2f}")
        else:
            row.append("")
    ratios = [f"{data[c]['results'][i]['ratio']:.3f}" if data[c] and i < len(data[c]["results"]) else ""
              for c in learned]
    if n is not None:
        print(f"| {n} | " + " | ".join(row) + " | " + " | ".join(ratios) + " |")


def by_n(d: dict) -> dict[int, float]:
    return {r["n"]: r["ratio"] for r in d["results"]}


def ratios(name: str) -> dict[int, float]:
    d = load(name)
    return by_n(d) if d else {}


print()
a, b = ratios("sizes_fov360-w1"), ratios("sizes_fov180-w2")
d30, d0 = ratios("dropcheck_fov360-w1-drop30_0.3"), ratios("dropcheck_fov360-w1_0.3")
checks = [
    ("fov360-w1", "n <= 3", ">= 0.95", [a.get(n) for n in (1, 2, 3)], 0.95),
    ("fov360-w1", "every n <= 9", ">= 0.90", [a.get(n) for n in range(1, 10)], 0.90),
    ("fov360-w1", "n = 15", ">= 0.80", [a.get(15)], 0.80),
    ("fov180-w2", "every n <= 9", ">= 0.85", [b.get(n) for n in range(1, 10)], 0.85),
    ("fov180-w2", "n = 15", ">= 0.75", [b.get(15)], 0.75),
    ("fov360-w1-drop30", "drop 0.3, every n <= 9", ">= 0.85", [d30.get(n) for n in range(1, 10)], 0.85),
]
print("| model | condition | target | measured (worst n) | met |")
print("|---|---|---|---|---|")
for m, cond, tgt, vals, thr in checks:
    vals = [v for v in vals if v is not None]
    if not vals:
        print(f"| {m} | {cond} | {tgt} | not measured | |")
        continue
    print(f"| {m} | {cond} | {tgt} | {min(vals):.3f} | {'yes' if min(vals) >= thr else 'no'} |")
if d30 and d0:
    worse = [n for n in range(1, 10) if d30.get(n, 0) <= d0.get(n, 0)]
    print(f"\nAt drop 0.3 (n <= 9), comm-dropout model vs plain fov360-w1: mean ratio "
          f"{sum(d30.values()) / len(d30):.3f} vs {sum(d0.values()) / len(d0):.3f}; "
          f"not above it at n = {worse or 'none'}")


abl = [("a-paper", "paper perception (absolute x, y), random states, one size per step"),
       ("b-body", "body-frame perception"),
       ("c-dagger", "+ 3 DAgger rounds on the policy's own games"),
       ("d-sizebias", "+ sizes biased to large teams"),
       ("e-mixed", "+ 4 team sizes mixed in every step (the shipped recipe)")]
rows = [(name, what, load(f"ablation_{name}")) for name, what in abl]
if any(d for _, _, d in rows):
    print("\n| variant (360 deg, w = 1, 3,000 steps, cumulative) | n = 3 | n = 6 | n = 9 | n = 15 |")
    print("|---|---:|---:|---:|---:|")
    for name, what, d in rows:
        r = by_n(d) if d else {}
        print(f"| {name}: {what} | " + " | ".join(f"{r[n]:.3f}" if n in r else "" for n in (3, 6, 9, 15)) + " |")

widths = {(fov, w): load(f"width_fov{fov}_w{w}") for fov in (360, 180) for w in range(8)}
if any(widths.values()):
    ws = sorted({w for (_, w), d in widths.items() if d})
    print("\n| fov | " + " | ".join(f"w = {w}" for w in ws) + " |")
    print("|---|" + "---:|" * len(ws))
    for fov in (360, 180):
        cells = []
        for w in ws:
            d = widths[(fov, w)]
            cells.append(" / ".join(f"{by_n(d)[n]:.2f}" for n in (3, 6, 9)) if d else "")
        print(f"| {fov} | " + " | ".join(cells) + " |")
    print("(ratio to the expert at n = 3 / 6 / 9)")

drops = sorted({float(f.stem.rsplit("_", 1)[1]) for f in folder.glob("drop_*.json")})
if drops:
    print("\n| drop | " + " | ".join(f"{p:g}" for p in drops) + " |")
    print("|---|" + "---:|" * len(drops))
    for m in ("fov360-w1", "fov360-w1-drop30"):
        cells = []
        for p in drops:
            d = load(f"drop_{m}_{p:g}")
            cells.append(" / ".join(f"{by_n(d)[n]:.2f}" for n in (3, 6, 9)) if d else "")
        print(f"| {m} | " + " | ".join(cells) + " |")
    print("(ratio to the expert at n = 3 / 6 / 9, 100 paired games per size)")
