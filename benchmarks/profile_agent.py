"""Where an agent's CPU goes, per step: one lockstep launch, the first agent process's CPU split by thread and
the model's part taken out. Prints JSON.

    python benchmarks/profile_agent.py [--model models/fov180-w2] [--grouping 15x1] [--games 3] [--backend torchscript]
    python benchmarks/profile_agent.py --grouping 3x5        # one container's step (agents 0-4)
    python benchmarks/profile_agent.py --spy                 # and the hottest Python lines (pip install py-spy)

n agents, clean link, seed 0. The first process (agents 0..K-1) is followed from its "up" line to its exit; its
threads' CPU times are read from /proc every 20 ms (a thread that ends keeps its last reading). Its parts, per
step of the team:

    model        psi and mu (the process's own count, MODEL_CPU in agentnet/agent.py)
    main loop    the main thread apart from them: timers, taking observations, batching inputs, publishing
    messages     the "msgs" thread: teammates' messages off Zenoh's channel, decoded, through the link
                 emulation into the inbox
    zenoh rx     Zenoh's receiving threads, and the callbacks they run (observations, ctl, liveliness)
    zenoh other  Zenoh's other threads (tx, app, net, ...)

"non_model" is the process's CPU less the model's, per step and per hosted agent.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

from bench_runtime import ROOT, groups

from agentnet.launcher import launch
from agentnet.scenario import parse
from sim.report import provenance

TICK = os.sysconf("SC_CLK_TCK")


def find(comm: str, timeout: float) -> int | None:
    """The pid of the process named `comm` (agentnet's fork server names each agent process 'agent IDS')."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for d in Path("/proc").iterdir():
            if d.name.isdigit():
                try:
                    if (d / "comm").read_text().strip() == comm:
                        return int(d.name)
                except OSError:
                    pass
        time.sleep(0.05)
    return None


def threads(pid: int) -> dict[int, tuple[str, float]]:
    """tid -> (name, CPU seconds) of every thread of `pid` now."""
    out = {}
    for t in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (t / "comm").read_text().strip()
            f = (t / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[int(t.name)] = (name, (int(f[11]) + int(f[12])) / TICK)
    return out


def part(name: str, main: str) -> str:
    if name == main:
        return "main"
    if name == "msgs":
        return "messages"
    if name.startswith("rx-"):
        return "zenoh rx"
    return "zenoh other"


def spy(pid: int, rate: int, out: list) -> subprocess.Popen:
    """py-spy on the process, for its hottest Python lines (wall-clock samples of threads not known idle)."""
    exe = shutil.which("py-spy") or str(Path(sys.executable).parent / "py-spy")
    raw = Path(tempfile.mkdtemp()) / "raw.txt"
    out.append(raw)
    return subprocess.Popen([exe, "record", "--pid", str(pid), "--rate", str(rate), "--format", "raw",
                             "--nonblocking", "--output", str(raw)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


def leaves(raw: Path, top: int) -> list[dict]:
    count, total = Counter(), 0
    for line in raw.read_text().splitlines() if raw.exists() else []:
        stack, _, c = line.rpartition(" ")
        count[stack.split(";")[-1]] += int(c)
        total += int(c)
    return [{"frame": f, "share": round(c / total, 3)} for f, c in count.most_common(top)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(ROOT / "models" / "fov180-w2"))
    ap.add_argument("--grouping", default="15x1", help="PxK: P agent processes hosting K agents each")
    ap.add_argument("--games", type=int, default=3)
    ap.add_argument("--backend", default=None, help="torchscript, compiled or auto (default: agentnet's)")
    ap.add_argument("--spy", action="store_true", help="also sample the process with py-spy")
    ap.add_argument("--rate", type=int, default=250, help="py-spy's samples per second")
    ap.add_argument("--top", type=int, default=15, help="py-spy's leaf lines to list")
    a = ap.parse_args()
    p, k = (int(x) for x in a.grouping.lower().split("x"))
    n = p * k
    sc = parse({"model": a.model, "n": n, "games": a.games, "seed": 0, "team": f"prof-{os.getpid()}",
                "processes": groups(a.grouping, n), "start_timeout_s": 180.0}, "profile")
    rep: dict = {}
    tmp = tempfile.TemporaryDirectory()
    logs = Path(tmp.name)
    th = threading.Thread(target=lambda: rep.update(launch(sc, logs=logs, backend=a.backend)), daemon=True)
    th.start()
    comm = ("agent " + ",".join(map(str, range(k))))[:15]  # the first process
    pid = find(comm, 180)
    if pid is None:
        raise SystemExit("the first agent process never started")
    log_file = logs / ("agent-0.log" if k == 1 else "process-0.log")
    while th.is_alive() and " up in " not in (log_file.read_text() if log_file.exists() else ""):
        time.sleep(0.02)  # from its first step on: not its imports, model load and warm-up
    start = threads(pid)
    last = dict(start)
    spied: list = []
    sampler = spy(pid, a.rate, spied) if a.spy else None
    while th.is_alive():
        try:
            last.update(threads(pid))
        except OSError:
            break
        time.sleep(0.02)
    th.join()
    if sampler is not None:
        sampler.wait(timeout=60)
    steps = rep["steps"]
    cpu = Counter()
    for tid, (name, s) in last.items():
        cpu[part(name, comm)] += s - start.get(tid, (name, 0.0))[1]
    model_s = float(rep["agents"]["0"]["model_cpu_s"])
    cpu["main"] -= model_s
    cpu["model"] = model_s
    total = sum(cpu.values())
    ms = {label: round(1000 * cpu[name] / steps, 3) for label, name in
          (("model", "model"), ("main loop", "main"), ("messages", "messages"), ("zenoh rx", "zenoh rx"),
           ("zenoh other", "zenoh other"))}
    print(json.dumps({
        "model": a.model, "backend": rep.get("backend"), "grouping": a.grouping, "games": a.games, "steps": steps,
        "steps_per_s": round(rep["steps_per_s"], 1), "p50_ms": round(rep["p50_ms"], 2),
        "first_process": {"agents": k, "cpu_ms_per_step": round(1000 * total / steps, 3), "parts": ms,
                          "share": {name: round(v / (1000 * total / steps), 3) for name, v in ms.items()},
                          "non_model_ms_per_step": round(1000 * (total - model_s) / steps, 3),
                          "non_model_ms_per_agent_step": round(1000 * (total - model_s) / steps / k, 3)},
        "team_cpu_ms_per_step": {key: round(v, 2) for key, v in rep["cpu_ms_per_step"].items()},
        **({"py_spy_leaves": leaves(spied[0], a.top)} if spied else {}),
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()), "loadavg_1m": round(os.getloadavg()[0], 2),
        "provenance": provenance()}, indent=1))
    tmp.cleanup()


if __name__ == "__main__":
    main()
