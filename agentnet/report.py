"""Plain-text summaries of results dicts (docs/design.md, section 7)."""

from __future__ import annotations


def _f(x, fmt: str = ".2f") -> str:
    return "-" if x is None else format(x, fmt)


def link_line(res: dict) -> str:
    ln = res.get("link", {})
    conf, meas = ln.get("configured_drop_rate"), ln.get("measured_drop_rate")
    return (f"link: configured drop {_f(conf, '.3f')}, measured {_f(meas, '.3f')} over {ln.get('offered', 0)} "
            f"messages; sent {res.get('msgs_sent', 0)}, delivered {res.get('msgs_delivered', 0)}, "
            f"{_f(res.get('bytes_per_msg'), '.1f')} B/msg for width {res.get('width')}")


def summary(res: dict) -> str:
    """Captures per game (expert vs team), speed and link statistics of one run."""
    r = res["results"][0]
    lines = [f"team {res.get('team')}: n={r['n']}, {r['games']} games, seed {res['seed']}, {res.get('mode')}, "
             f"model {res.get('model')}" + (f" ({res['backend']})" if res.get("backend") else ""),
             f"{'game':>6} {'expert':>7} {'team':>6}"]
    for g in r["per_game"]:
        lines.append(f"{g['index']:>6} {g['expert']:>7} {g['policy']:>6}")
    lines.append(f"{'mean':>6} {r['expert_captures']:>7.2f} {r['policy_captures']:>6.2f}   ratio {_f(r['ratio'])}")
    lines.append(f"speed: {_f(res.get('steps_per_s'), '.0f')} steps/s, step latency p50 {_f(res.get('p50_ms'))} ms, "
                 f"p99 {_f(res.get('p99_ms'))} ms, {res.get('steps')} steps")
    lines.append(link_line(res))
    for w in res.get("warnings", []):
        lines.append(f"WARNING: {w}")
    if res.get("drops"):
        lines.append("drops: " + ", ".join(f"{k} {v}" for k, v in res["drops"].items()))
    for f in res.get("faults", []):
        alone = "agent" in f and f.get("agents") == [f["agent"]]  # a process of its own: the agent says it all
        what = ", ".join(f"{k} {v}" for k, v in f.items() if k not in ("kind", "game", "step") and
                         not k.startswith("applied") and not (alone and k in ("process", "agents")))
        lines.append(f"fault: {f['kind']} at game {f['game']} step {f['step']}" + (f" ({what})" if what else ""))
    seen = [e for e in res.get("events", []) if e.get("event") in ("join", "leave") and e.get("game", -1) >= 0]
    if seen:
        lines.append("liveliness: " + "; ".join(f"agent {e['agent']} {e['event']} at game {e['game']} step {e['step']}"
                                               for e in seen))
    return "\n".join(lines)


def table(rows: list[tuple[str, dict]]) -> str:
    """One line per labelled run: captures (expert vs team) and link figures side by side."""
    head = (f"{'run':<14} {'games':>5} {'expert':>7} {'team':>6} {'ratio':>6} {'drop conf':>9} {'drop meas':>9} "
            f"{'steps/s':>8} {'p99 ms':>7} {'B/msg':>6}")
    out = [head, "-" * len(head)]
    for label, res in rows:
        r, ln = res["results"][0], res.get("link", {})
        out.append(f"{label:<14} {r['games']:>5} {r['expert_captures']:>7.2f} {r['policy_captures']:>6.2f} "
                   f"{_f(r['ratio']):>6} {_f(ln.get('configured_drop_rate'), '.3f'):>9} "
                   f"{_f(ln.get('measured_drop_rate'), '.3f'):>9} {_f(res.get('steps_per_s'), '.0f'):>8} "
                   f"{_f(res.get('p99_ms'), '.1f'):>7} {_f(res.get('bytes_per_msg'), '.1f'):>6}")
    out += [f"WARNING ({label}): {w}" for label, res in rows for w in res.get("warnings", [])]
    return "\n".join(out)
