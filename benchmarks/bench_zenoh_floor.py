"""The issue's plain prototype, rebuilt as a same-run baseline for bench_runtime. Prints JSON.

    python benchmarks/bench_zenoh_floor.py             # 15 agents, 2000 steps, peer mesh
    python benchmarks/bench_zenoh_floor.py --router    # the same through one zenoh router, as agentnet runs
    python benchmarks/bench_zenoh_floor.py --router --model models/fov180-w2   # real psi/mu, not busy-waits

15 agent processes and a simulator, default discovery (peer mode, multicast scouting), one callback
subscriber per key, and 0.2 ms of emulated compute per agent per step (0.1 ms busy-wait for psi,
0.1 ms for mu). Lockstep: the simulator puts obs/<i> to every agent; each agent computes, puts its
message on msg/<i>, waits for its 14 teammates' messages, computes, puts act/<i>; the step ends when
the simulator has every action. No game, no model, no link emulation: it is the floor of the design,
so the ratio bench_runtime / this, measured back to back, says what agentnet adds on today's machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import zenoh

from agentnet.launcher import cpu_seconds
from agentnet.zconf import ZenohOptions, make_config
from sim.report import provenance

PREFIX = "floor"


def busy(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def config(router: str | None) -> zenoh.Config:
    """zenoh's untouched defaults (peer, multicast scouting) as in the prototype, or a client of `router`
    configured as agentnet configures its own."""
    if router is None:
        return zenoh.Config()
    return make_config(ZenohOptions(connect=[router], mode="client", multicast=False))


def model_compute(model: str, n: int):
    """psi and mu of a real model on a fixed 8-intruder observation with n messages, in place of the busy-waits."""
    import torch

    from agentnet.model import load_model

    torch.set_num_threads(1)
    m = load_model(model)
    own, intr, seen = torch.tensor([[1.0, 0.0]]), torch.randn(1, 8, 2) * 2, torch.ones(1, 8, dtype=torch.bool)
    msgs, mm = torch.zeros(1, n, m.width, dtype=torch.uint8), torch.ones(1, n, dtype=torch.bool)

    def psi() -> None:
        with torch.inference_mode():
            m.psi(own, intr, seen)

    def mu() -> None:
        with torch.inference_mode():
            m.mu(own, intr, seen, msgs, mm)

    return psi, mu


def agent(i: int, n: int, prefix: str, router: str | None = None, model: str | None = None) -> None:
    """One agent: obs -> 0.1 ms (or psi) -> msg; all n-1 msgs -> 0.1 ms (or mu) -> act."""
    psi, mu = model_compute(model, n) if model else (lambda: busy(1e-4), lambda: busy(1e-4))
    lock = threading.Lock()
    heard: dict[int, int] = {}  # tick -> teammates' messages so far (they may beat our own obs)
    seen: set[int] = set()  # ticks whose obs we have had
    done = threading.Event()
    with zenoh.open(config(router)) as z:
        msg_pub = z.declare_publisher(f"{prefix}/msg/{i}")
        act_pub = z.declare_publisher(f"{prefix}/act/{i}")

        def act(tick: int) -> None:
            mu()
            act_pub.put(tick.to_bytes(4, "little"))
            with lock:
                seen.discard(tick)
                heard.pop(tick, None)

        def on_obs(s: zenoh.Sample) -> None:
            tick = int.from_bytes(s.payload.to_bytes(), "little", signed=True)
            if tick < 0:
                done.set()
                return
            psi()
            msg_pub.put(tick.to_bytes(4, "little"))
            with lock:
                seen.add(tick)
                ready = heard.get(tick, 0) == n - 1
            if ready:
                act(tick)

        def on_msg(s: zenoh.Sample) -> None:
            if str(s.key_expr).endswith(f"/{i}"):
                return
            tick = int.from_bytes(s.payload.to_bytes(), "little")
            with lock:
                heard[tick] = heard.get(tick, 0) + 1
                ready = heard[tick] == n - 1 and tick in seen
            if ready:
                act(tick)

        subs = [z.declare_subscriber(f"{prefix}/obs/{i}", on_obs), z.declare_subscriber(f"{prefix}/msg/*", on_msg)]
        token = z.liveliness().declare_token(f"{prefix}/alive/{i}")  # kept: dropping it undeclares it
        done.wait()
        token.undeclare()
        for s in subs:
            s.undeclare()


def simulator(n: int, steps: int, prefix: str, router: bool = False, model: str | None = None) -> dict:
    procs, ep, rproc = [], None, None
    if router:
        from agentnet.zconf import free_tcp_endpoint, wait_listening

        ep = free_tcp_endpoint()
        rproc = subprocess.Popen([sys.executable, "-m", "agentnet.cli", "router", "--listen", ep, "--no-multicast"])
        if not wait_listening(ep):
            raise SystemExit(f"router did not listen on {ep}")
    procs = [subprocess.Popen([sys.executable, __file__, "--agent", str(i), "--n", str(n), "--prefix", prefix,
                               *(["--endpoint", ep] if ep else []), *(["--model", model] if model else [])],
                              env={**os.environ, "OMP_NUM_THREADS": "1"})  # psi/mu run on callback threads
             for i in range(n)]
    got = threading.Semaphore(0)
    tick_now = [0]

    def on_act(s: zenoh.Sample) -> None:
        if int.from_bytes(s.payload.to_bytes(), "little") == tick_now[0]:
            got.release()

    try:
        with zenoh.open(config(ep)) as z:
            acts = z.declare_subscriber(f"{prefix}/act/*", on_act)  # noqa: F841 (kept alive)
            pubs = [z.declare_publisher(f"{prefix}/obs/{i}") for i in range(n)]
            alive = set()
            end = time.monotonic() + 60
            while len(alive) < n and time.monotonic() < end:
                alive = {str(r.ok.key_expr) for r in z.liveliness().get(f"{prefix}/alive/*", timeout=1.0)
                         if r.ok is not None}
                time.sleep(0.2)
            if len(alive) < n:
                raise SystemExit(f"only {len(alive)} of {n} agents came up")
            time.sleep(1.0)  # let the mesh settle: every msg/* subscription known to every publisher
            lat = []
            agents0 = sum(cpu_seconds(p.pid) or 0.0 for p in procs)
            cpu0 = time.process_time()
            t0 = time.monotonic()
            for tick in range(steps):
                tick_now[0] = tick
                s0 = time.perf_counter()
                for p in pubs:
                    p.put(tick.to_bytes(4, "little"))
                for _ in range(n):
                    if not got.acquire(timeout=5.0):
                        raise SystemExit(f"step {tick}: an action did not come within 5 s")
                lat.append(time.perf_counter() - s0)
            wall = time.monotonic() - t0
            sim_cpu = time.process_time() - cpu0
            agents_cpu = sum(cpu_seconds(p.pid) or 0.0 for p in procs) - agents0
            for p in pubs:
                p.put((-1).to_bytes(4, "little", signed=True))
    finally:
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        if rproc is not None:
            rproc.terminate()
            rproc.wait(10)
    lat_ms = np.array(lat) * 1e3
    return {"bench": "zenoh_floor", "topology": "router" if router else "peer mesh", "n": n, "steps": steps,
            "compute": f"psi/mu of {model}" if model else "0.2 ms busy-wait",
            "steps_per_s": round(steps / wall, 1),
            "p50_ms": round(float(np.percentile(lat_ms, 50)), 2), "p99_ms": round(float(np.percentile(lat_ms, 99)), 2),
            "cpu_ms_per_step": {"simulator": round(sim_cpu / steps * 1e3, 2),
                                "agents": round(agents_cpu / steps * 1e3, 2)}, "cpus": os.cpu_count(),
            "loadavg": os.getloadavg()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=15, help="agents")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--router", action="store_true", help="every session a client of one zenoh router")
    ap.add_argument("--model", default=None,
                    help="run this model's real psi/mu (fixed 8-intruder input) instead of the 0.2 ms busy-wait")
    ap.add_argument("--agent", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--prefix", default=f"{PREFIX}-{os.getpid()}", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.n < 1 or args.steps < 1:
        ap.error("--n and --steps must be >= 1")
    zenoh.init_log_from_env_or("error")
    if args.agent is not None:
        agent(args.agent, args.n, args.prefix, args.endpoint, args.model)
        return
    print(json.dumps({**simulator(args.n, args.steps, args.prefix, args.router, args.model),
                      "provenance": provenance()}, indent=1))


if __name__ == "__main__":
    main()
