"""Evaluation on a Ray cluster: `trainer eval --ray [ADDRESS]` (docs/cluster.md).

Games go out as Ray tasks in chunks, as `--jobs` deals them to processes: chunk j of k plays games j, j + k, ...
of one size. A game's draws depend on its index alone, so the per-game results are those of `--jobs 1`. The
model folder travels once: its files go into Ray's object store, and each worker process loads them once
(keyed by their hash), so a worker on another machine needs no copy of the folder.

Ray is an optional extra (`pip install 'agentnet[cluster]'`), imported only here.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import socket
import tempfile
from pathlib import Path

import numpy as np


def ray_module():
    """Ray, or a clear error naming the extra."""
    try:
        import ray
    except ImportError:
        raise ValueError("--ray needs Ray: pip install 'agentnet[cluster]'") from None
    return ray


def connect(address: str | None, num_cpus: int | None = None):
    """Join the cluster at `address` ("auto", "host:port", "ray://host:10001"), or with None or "local" start one
    for this run (`num_cpus`: default all cores), its session folder in a temp folder of its own.
    Returns (ray, stop): call stop() when done (it leaves a joined cluster running, and removes a local one
    with its folder)."""
    ray = ray_module()
    if ray.is_initialized():
        return ray, lambda: None
    quiet = dict(log_to_driver=False, configure_logging=False)
    if address in (None, "local"):
        tmp = tempfile.mkdtemp(prefix="ray-")
        # address="local": never attach to a stale cluster recorded in Ray's temp folder (a plain init() can)
        ray.init(address="local", num_cpus=num_cpus or os.cpu_count(), object_store_memory=200 * 2**20,
                 include_dashboard=False, _temp_dir=tmp, **quiet)

        def stop() -> None:
            ray.shutdown()
            shutil.rmtree(tmp, ignore_errors=True)

        return ray, stop
    reachable(address)
    ray.init(address=address, **quiet)
    return ray, ray.shutdown


def reachable(address: str, timeout_s: float = 5.0) -> None:
    """For a HOST:PORT address, ConnectionError unless something listens there: Ray itself waits minutes for
    a head that is not there."""
    if address == "auto" or "://" in address:
        return
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError("expected local, auto, HOST:PORT or ray://HOST:PORT")
    try:
        socket.create_connection((host, int(port)), timeout_s).close()
    except OSError as e:
        raise ConnectionError(f"no Ray head answers at {address} ({e.strerror or e})") from None


def model_blob(folder: str) -> dict:
    """A model folder's files (name -> bytes) and their hash: what a worker needs to load it."""
    files = {p.name: p.read_bytes() for p in sorted(Path(folder).iterdir()) if p.is_file()}
    h = hashlib.sha256()
    for name, data in files.items():
        h.update(name.encode() + b"\0" + data)
    return {"hash": h.hexdigest(), "files": files}


def unpacked(blob: dict) -> str:
    """A model blob as a folder in this worker's temp folder (written once per hash): its path."""
    key = blob["hash"]
    folder = Path(tempfile.gettempdir()) / f"agentnet-model-{key[:16]}"
    if not (folder / "manifest.json").exists():
        part = Path(tempfile.mkdtemp(prefix=folder.name + "-"))
        for name, data in blob["files"].items():
            (part / name).write_bytes(data)
        try:
            part.rename(folder)  # whole or not at all: another worker may have written it meanwhile
        except OSError:
            shutil.rmtree(part, ignore_errors=True)
    return str(folder)


def play_chunk(policy, n: int, seed: int, idx: np.ndarray, fov: int, link, radio, tick_ms, max_age: int,
               backend: str | None = None) -> tuple:
    """One task: the policy's and the expert's captures on games idx of size n (trainer.evaluate's worker share,
    the policy a baseline name or a model blob), and the node that played them."""
    import ray

    from trainer.evaluate import _play_part

    name = policy if isinstance(policy, str) else unpacked(policy)
    mine, expert = _play_part(name, n, seed, idx, fov, link, radio, tick_ms, max_age, backend)
    return mine, expert, ray.get_runtime_context().get_node_id()


class RayPool:
    """The `pool` that trainer.evaluate.evaluate deals chunks to: submit() sends one Ray task. It counts the games
    each node played (`nodes`)."""

    def __init__(self, ray, policy: str, chunks: int | None = None):
        from trainer.evaluate import BASELINES

        self.ray = ray
        # the model's files go into the object store once; every task gets a reference to them
        self.policy = policy if policy in BASELINES else ray.put(model_blob(policy))
        self.chunks = chunks or max(int(ray.cluster_resources().get("CPU", 1)), 1)
        self.task = ray.remote(num_cpus=1)(play_chunk)
        self.nodes: dict[str, int] = {}

    def submit(self, fn, name, n, seed, idx, fov, link, radio, tick_ms, max_age, backend=None):
        ref = self.task.remote(self.policy, n, seed, idx, fov, link, radio, tick_ms, max_age, backend)
        pool = self

        class Result:
            def result(self):
                mine, expert, node = pool.ray.get(ref)
                pool.nodes[node] = pool.nodes.get(node, 0) + len(idx)
                return mine, expert

        return Result()

    def shutdown(self) -> None:
        pass
