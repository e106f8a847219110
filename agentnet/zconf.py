"""The one place where every Zenoh session of agentnet is configured.

Agents, the simulator, the launcher, the monitor and the tests all open their session through
`open_session(ZenohOptions)`, so endpoints, routers and, through `--zenoh-config FILE`, TLS,
user/password authentication and access control are set once for the whole team.

Order: the config file (if any), then the flags on top of it. Without a file, agentnet starts from
zenoh's defaults (peer mode, multicast scouting) with `scouting/delay` set to 0, because that delay
is otherwise waited at every open.
"""

from __future__ import annotations

import json
import os
import socket
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

MODES = ("peer", "client", "router")

_log_ready = False


@dataclass
class ZenohOptions:
    connect: list[str] = field(default_factory=list)  # endpoints to connect to, e.g. tcp/10.0.0.5:7447
    listen: list[str] = field(default_factory=list)  # endpoints to listen on
    config_file: str | None = None  # a zenoh JSON5 config file, passed through
    mode: str | None = None  # peer (default), client or router
    multicast: bool | None = None  # multicast scouting; None = the config's (zenoh default: on)

    def validate(self) -> None:
        if self.mode is not None and self.mode not in MODES:
            raise ValueError(f"zenoh mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        for e in self.connect + self.listen:
            if "/" not in e:
                raise ValueError(f"zenoh endpoint {e!r} must look like tcp/HOST:PORT")
        if self.config_file is not None and not Path(self.config_file).is_file():
            raise ValueError(f"zenoh config file {self.config_file} does not exist")

    def to_args(self) -> list[str]:
        """The same options as command-line flags, for a child process."""
        args: list[str] = []
        for e in self.connect:
            args += ["--connect", e]
        for e in self.listen:
            args += ["--listen", e]
        if self.config_file:
            args += ["--zenoh-config", str(self.config_file)]
        if self.mode:
            args += ["--zenoh-mode", self.mode]
        if self.multicast is not None:
            args += ["--multicast" if self.multicast else "--no-multicast"]
        return args


def make_config(opts: ZenohOptions) -> zenoh.Config:
    opts.validate()
    conf = zenoh.Config.from_file(opts.config_file) if opts.config_file else zenoh.Config()
    if conf.get_json("scouting/delay") == "null":
        conf.insert_json5("scouting/delay", "0")
    if opts.mode:
        conf.insert_json5("mode", json.dumps(opts.mode))
    if opts.connect:
        conf.insert_json5("connect/endpoints", json.dumps(opts.connect))
    if opts.listen:
        conf.insert_json5("listen/endpoints", json.dumps(opts.listen))
    if opts.multicast is not None:
        conf.insert_json5("scouting/multicast/enabled", json.dumps(opts.multicast))
    return conf


def effective_mode(opts: ZenohOptions) -> str:
    """peer, client or router, as the session will open."""
    mode = json.loads(make_config(opts).get_json("mode"))
    return mode or "peer"


def open_session(opts: ZenohOptions | None = None) -> zenoh.Session:
    """Open a Zenoh session as configured. Close it explicitly (or use `with`)."""
    global _log_ready
    if not _log_ready:
        zenoh.init_log_from_env_or("error")
        _log_ready = True
    return zenoh.open(make_config(opts or ZenohOptions()))


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A tcp/HOST:PORT endpoint on a port that was free a moment ago. Racy: the port is freed before it is
    handed out, so another socket may take it in between. Only for a quick benchmark; a launch, or a test, lets
    the listener bind port 0 and reads back the port it got (`bound_endpoints`)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"


def _hex_addr(text: str) -> tuple[str, int]:
    """An address of /proc/net/tcp{,6} ("0100007F:1F90": 127.0.0.1:8080, in the kernel's byte order)."""
    import ipaddress

    addr, port = text.split(":")
    raw = bytes.fromhex(addr)
    raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))  # each 32-bit word is little-endian
    ip = ipaddress.ip_address(raw)
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return str(ip), int(port, 16)


def listening_sockets(pid: int) -> dict[str, tuple[str, int]]:
    """The TCP sockets that process `pid` itself listens on, by inode: their (host, port) (Linux /proc: the
    listening sockets among its open files). A port read here is held by that process, not merely accepting
    connections."""
    mine = set()
    try:
        for fd in Path(f"/proc/{pid}/fd").iterdir():
            try:
                t = os.readlink(fd)
            except OSError:
                continue
            if t.startswith("socket:["):
                mine.add(t[8:-1])
    except OSError:  # gone
        return {}
    out = {}
    for table in ("tcp", "tcp6"):
        try:
            rows = Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            cols = row.split()
            if cols[3] == "0A" and cols[9] in mine:  # LISTEN
                out[cols[9]] = _hex_addr(cols[1])
    return out


def listeners(pid: int) -> list[tuple[str, int]]:
    """The TCP addresses (host, port) that process `pid` itself listens on (listening_sockets)."""
    return list(listening_sockets(pid).values())


def _hosts(host: str) -> set[str]:
    """The addresses a listener on `host` binds: an IP as itself, a name as what it resolves to."""
    import ipaddress

    host = host.strip("[]")
    try:
        return {str(ipaddress.ip_address(host))}
    except ValueError:
        return {a[4][0] for a in socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)}


def bound_endpoints(requested: list[str], pid: int, timeout: float = 10.0, alive=None) -> list[str] | None:
    """The endpoints process `pid`, told to listen on `requested` (PROTO/HOST:PORT; port 0: any free port),
    really listens on, in the same order, each port 0 replaced by the port the process got. The ports are read
    from the process's own sockets, never probed and freed first, so no other process can take one in between,
    and a port that another process holds does not count. Waits until every one is bound; None after `timeout`
    s, or as soon as `alive()` (if given) says False."""
    import time

    want = []
    for e in requested:
        proto, addr = e.split("/", 1)
        host, port = addr.rsplit(":", 1)
        want.append((proto, host, int(port)))
    anyport = {}
    for proto, host, port in want:  # two listeners on one host's port 0: which is which must not matter
        if port == 0 and anyport.setdefault(host, proto) != proto:
            raise ValueError(f"{host}:0 is asked for with two protocols ({anyport[host]}, {proto}): give one a port")
    end = time.monotonic() + timeout
    while True:
        have = listeners(pid)
        ports = [p for _, p in have]
        got, free = [], [h for h in have if h[1] not in {w[2] for w in want}]
        for proto, host, port in want:
            if port:
                got.append(f"{proto}/{host}:{port}" if port in ports else None)
                continue
            hosts = _hosts(host)
            hit = next((h for h in free if h[0] in hosts), None)
            if hit is not None:
                free.remove(hit)
            got.append(None if hit is None else f"{proto}/{host}:{hit[1]}")
        if None not in got:
            return got
        if time.monotonic() > end or (alive is not None and not alive()):
            return None
        time.sleep(0.02)


def wait_listening(endpoint: str, timeout: float = 10.0, alive=None) -> bool:
    """Wait until a tcp/HOST:PORT endpoint accepts connections; give up at `timeout` s, or as soon as
    `alive()` (if given: is the process that should listen still running?) says False."""
    import time

    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=0.2):
                return True
        except OSError:
            if alive is not None and not alive():
                return False
            time.sleep(0.02)
    return False
