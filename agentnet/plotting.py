"""`agentnet plot`: captures against a swept link setting, from launch reports (real runs)."""

from __future__ import annotations

from pathlib import Path


def _label(rep: dict) -> str:
    m = rep["runs"][0].get("model")
    return Path(m).name if isinstance(m, str) else str(m)


def sweep_figure(reports: list[dict], path: str | Path, title: str | None = None) -> Path:
    """Left: team captures (mean per game) against the swept value, one line per report, with the expert on
    the same games dashed. Right: the measured drop rate against the configured one."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    for r in reports:
        if "runs" not in r:
            raise ValueError("a report to plot must come from a sweep scenario (it has no 'runs')")
    fields = {r["sweep"]["field"] for r in reports}
    if len(fields) != 1:
        raise ValueError(f"the reports sweep different settings: {sorted(fields)}")
    field = fields.pop()
    fig = Figure(figsize=(11, 4.5))
    FigureCanvasAgg(fig)
    ax, bx = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    for k, rep in enumerate(reports):
        xs = [run["sweep_point"][field] for run in rep["runs"]]
        team = [run["results"][0]["policy_captures"] for run in rep["runs"]]
        expert = [run["results"][0]["expert_captures"] for run in rep["runs"]]
        ax.plot(xs, team, "o-", color=f"C{k}", label=f"team: {_label(rep)}")
        if k == 0 or expert != [run["results"][0]["expert_captures"] for run in reports[0]["runs"]]:
            ax.plot(xs, expert, "--", color="0.4" if k == 0 else f"C{k}", label="expert (same games)")
        conf = [run["link"]["configured_drop_rate"] or 0.0 for run in rep["runs"]]
        meas = [run["link"]["measured_drop_rate"] or 0.0 for run in rep["runs"]]
        bx.plot(conf, meas, "o", color=f"C{k}", label=_label(rep))
    r0 = reports[0]["runs"][0]
    ax.set_xlabel(field)
    ax.set_ylabel(f"captures per game ({r0['results'][0]['n']} vs {r0['results'][0]['n']}, "
                  f"{r0['results'][0]['games']} games)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    bx.plot([0, 1], [0, 1], ":", color="0.5")
    bx.set_xlabel("configured drop rate")
    bx.set_ylabel("measured drop rate")
    bx.set_xlim(-0.02, 1.02)
    bx.set_ylim(-0.02, 1.02)
    bx.grid(alpha=0.3)
    bx.legend(fontsize=8)
    fig.suptitle(title or f"captures vs {field} (agentnet launch, {r0.get('mode')})")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path
