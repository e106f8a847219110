"""The relays' calibration table (docs/radio.md, "Relays: calibration rows"): captures / expert per (n, R) from
`trainer eval` results on the same held-out games, each with its standard error over games, and the paired
difference to a reference row (the same games, so the expert's captures cancel).

    python scripts/calibration_table.py --ref relay results/docs/radio_fov360-w2-relay_{R}.json \\
        flood=results/docs/radio_flood_{R}.json b=results/experiments/heldout_b-items_{R}.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np

RANGES = ("2.0", "1.4", "1.0", "0.7")


def games(path: str, n: int) -> tuple[np.ndarray, np.ndarray] | None:
    try:
        res = json.load(open(path))["results"]
    except FileNotFoundError:
        return None
    for r in res:
        if r["n"] == n:
            g = sorted(r["per_game"], key=lambda x: x["index"])
            return np.array([x["policy"] for x in g], float), np.array([x["expert"] for x in g], float)
    return None


def ratio_se(pol: np.ndarray, exp: np.ndarray) -> tuple[float, float]:
    r = pol.sum() / exp.sum()
    G = len(pol)
    return r, float(np.sqrt(G / (G - 1) * ((pol - r * exp) ** 2).sum()) / exp.sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rows", nargs="+", help="name=path pattern with {R}")
    ap.add_argument("--ref", default=None, help="the row the paired differences are taken to")
    ap.add_argument("--sizes", default="9,15")
    a = ap.parse_args()
    rows = dict(x.split("=", 1) for x in a.rows)
    for n in (int(s) for s in a.sizes.split(",")):
        print(f"\nn = {n}\n\n| row | " + " | ".join(f"R = {R}" for R in RANGES) + " |")
        print("|---|" + "---:|" * len(RANGES))
        for name, pat in rows.items():
            cells = []
            for R in RANGES:
                got = games(pat.format(R=R), n)
                if got is None:
                    cells.append("-")
                    continue
                r, se = ratio_se(*got)
                cell = f"{r:.3f} ± {se:.3f}"
                ref = games(rows[a.ref].format(R=R), n) if a.ref and name != a.ref else None
                if ref is not None and len(ref[0]) == len(got[0]) and np.array_equal(ref[1], got[1]):
                    d = got[0] - ref[0]
                    G = len(d)
                    cell += f" ({d.sum() / got[1].sum():+.3f} ± {np.sqrt(G) * d.std(ddof=1) / got[1].sum():.3f})"
                cells.append(cell)
            print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
