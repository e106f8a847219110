"""Test hosts as Linux network namespaces: several namespaces joined by veth pairs to a bridge.

A `Net` makes one hub namespace holding a bridge, and one namespace per host with an `eth0` whose
other end is a port of that bridge. Every interface lives inside these namespaces (none in the root
namespace), and the addresses (10.77.0.0/24) exist only there, so nothing leaves the machine and two
runs side by side never see each other. Taking a host's bridge port down is a cable cut: the host
keeps its address and routes, its packets just go nowhere.

Names carry a per-run prefix `anet<pid>-`. `Net.close()` kills every process started in the
namespaces and deletes them; `sweep()` removes what a run that died (SIGKILL, power loss) left, from
prefixes whose pid is gone. Needs root and iproute2; `unavailable()` says why not otherwise.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

SUBNET = "10.77.0"
_NAME = re.compile(r"anet(\d+)-")


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=20)


def _namespaces() -> list[str]:
    out = _ip("netns", "list", check=False).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _kill_inside(ns: str) -> None:
    """SIGKILL whatever still runs in namespace `ns` (only processes a run of these tests started there)."""
    for p in _ip("netns", "pids", ns, check=False).stdout.split():
        try:
            os.kill(int(p), signal.SIGKILL)
        except (ProcessLookupError, ValueError):
            pass


def _delete(ns: str) -> None:
    _kill_inside(ns)
    _ip("netns", "delete", ns, check=False)  # deleting a namespace deletes its veth ends and bridge


def sweep() -> list[str]:
    """Delete namespaces left by earlier runs whose process is gone. Returns their names."""
    gone = []
    for ns in _namespaces():
        m = _NAME.match(ns)
        if m and not _pid_alive(int(m[1])):
            _delete(ns)
            gone.append(ns)
    return gone


def unavailable() -> str | None:
    """Why namespaces cannot be made here, or None."""
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add)"
    if shutil.which("ip") is None:
        return "iproute2's `ip` is not installed"
    probe = f"anet{os.getpid()}-probe"
    r = _ip("netns", "add", probe, check=False)
    if r.returncode != 0:
        return f"cannot create a network namespace: {r.stderr.strip()}"
    _ip("netns", "delete", probe, check=False)
    return None


class Host:
    """One namespace on the bridge: its name, address and bridge port."""

    def __init__(self, net: Net, name: str, addr: str, port: str):
        self.net, self.name, self.addr, self.port = net, name, addr, port

    @property
    def ns(self) -> str:
        return f"{self.net.prefix}{self.name}"

    def run(self, cmd: list[str], log: Path, env: dict | None = None) -> subprocess.Popen:
        """Start `cmd` inside this host (its own process group), output to `log`."""
        with open(log, "ab") as out:
            p = subprocess.Popen(["ip", "netns", "exec", self.ns, *cmd], stdin=subprocess.DEVNULL, stdout=out,
                                 stderr=subprocess.STDOUT, start_new_session=True, env=env)
        self.net.procs.append(p)
        return p

    def cut(self) -> None:
        """Pull the cable: the bridge port goes down, the host's own interface stays configured."""
        _ip("-n", self.net.hub, "link", "set", self.port, "down")

    def mend(self) -> None:
        _ip("-n", self.net.hub, "link", "set", self.port, "up")


class Net:
    """A bridge and hosts on it. Use as a context manager (or call close()): everything goes away."""

    def __init__(self) -> None:
        self.prefix = f"anet{os.getpid()}-"
        self.hub = f"{self.prefix}hub"
        self.hosts: dict[str, Host] = {}
        self.procs: list[subprocess.Popen] = []
        self._made: list[str] = []
        sweep()
        for ns in _namespaces():  # left by an earlier Net of this same process
            if ns.startswith(self.prefix):
                _delete(ns)
        self._add_ns(self.hub)
        _ip("-n", self.hub, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.hub, "link", "set", "br0", "up")

    def _add_ns(self, ns: str) -> None:
        _ip("netns", "add", ns)
        self._made.append(ns)
        _ip("-n", ns, "link", "set", "lo", "up")

    def host(self, name: str) -> Host:
        """A new host on the bridge, address 10.77.0.<k> (k = 1, 2, ... in order of creation)."""
        if not re.fullmatch(r"[a-z0-9]{1,6}", name) or name in self.hosts or name == "hub":
            raise ValueError(f"bad or duplicate host name {name!r}")
        k = len(self.hosts) + 1
        h = Host(self, name, f"{SUBNET}.{k}", f"p{k}")
        self._add_ns(h.ns)
        _ip("link", "add", "eth0", "netns", h.ns, "type", "veth", "peer", "name", h.port, "netns", self.hub)
        _ip("-n", self.hub, "link", "set", h.port, "master", "br0", "up")
        _ip("-n", h.ns, "addr", "add", f"{h.addr}/24", "dev", "eth0")
        _ip("-n", h.ns, "link", "set", "eth0", "up")
        self.hosts[name] = h
        return h

    def close(self) -> None:
        """Stop every process started in the hosts (SIGTERM, then SIGKILL), then delete the namespaces."""
        for p in self.procs:
            if p.poll() is None:
                _killpg(p, signal.SIGTERM)
        end = time.monotonic() + 5
        for p in self.procs:
            try:
                p.wait(max(end - time.monotonic(), 0.01))
            except subprocess.TimeoutExpired:
                pass
            _killpg(p, signal.SIGKILL)
            p.wait()
        for ns in reversed(self._made):
            _delete(ns)
        self._made.clear()

    def __enter__(self) -> Net:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _killpg(p: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(p.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass
