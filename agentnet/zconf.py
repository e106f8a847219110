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
    """A tcp/HOST:PORT endpoint on a port that is free right now."""
    with socket.socket() as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"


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
