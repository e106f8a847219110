"""A fork server for a launch's agent processes: torch and the agent's modules are imported once, and each agent
process is a fork of that warm, single-threaded interpreter.

Why: an agent process spends about 2 s of CPU importing torch before it does anything. A launch of 15 processes on
2 cores spent most of its start-up (and a restart fault most of its wait) on that. A fork shares the imported
pages and starts in milliseconds.

Safety: the server never opens a Zenoh session, starts a thread, or runs a torch op, so the fork copies no lock
held by another thread and no runtime half-started (checked: one thread after these imports). Each child then
starts as `agentnet run` would: a new session (its own process group), stdin from /dev/null, stdout and stderr
to its log, default signal handlers, and `agentnet.cli`'s `run` with the arguments it was given.

Protocol, JSON lines on the server's stdin and stdout:
    -> {"argv": ["run", "--id", "0", ...], "log": "/path/agent-0.log"}
    <- {"pid": 1234}                        (or {"error": "..."})
    <- {"exit": 1234, "code": 0}            (whenever a child ends; -N for a signal N, as subprocess says)
The server exits when its stdin closes or its parent (--parent-pid) is gone; its children then see their own
parent gone (their --parent-pid is the server's) and exit by themselves.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

START_S = 60.0  # the server's imports (torch) take about 2 s of CPU; a loaded machine may take many times that


def _preload() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # as `agentnet run` sets it: before torch loads
    import torch  # noqa: F401

    import agentnet.cli  # noqa: F401
    import agentnet.container  # noqa: F401


def _child(argv: list[str], log: str, private: list[int]) -> None:
    """In the forked child: become `agentnet <argv>`, and never return."""
    code = 1
    try:
        os.setsid()
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)  # as a fresh interpreter has them (SIGPIPE stays ignored)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        for fd in private:
            os.close(fd)
        out = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(out, 1)
        os.dup2(out, 2)
        os.close(out)
        os.close(null)
        sys.argv = ["agentnet", *argv]
        name_thread(f"agent {argv[argv.index('--id') + 1]}" if "--id" in argv else f"agentnet {argv[0]}")
        from agentnet.cli import app

        app(args=argv, prog_name="agentnet")
        code = 0
    except SystemExit as e:  # typer's way out, and `run`'s errors
        if isinstance(e.code, int) or e.code is None:
            code = e.code or 0
        else:
            print(e.code, file=sys.stderr)
    except BaseException:
        import traceback

        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def name_thread(name: str) -> None:
    """The calling thread's name as `top -H` shows it (Linux; 15 bytes); called by the main thread, the process's
    name as top and `ps -o comm` show it. A forked agent's command line stays the fork server's, which names the
    launcher with --parent-pid."""
    try:
        import ctypes

        ctypes.CDLL(None).prctl(15, name.encode()[:15] + b"\0", 0, 0, 0)  # PR_SET_NAME
    except (OSError, AttributeError):
        pass


def serve(parent_pid: int) -> None:
    """The server's loop (`python -m agentnet.forkserver --parent-pid PID`)."""
    _preload()
    # The protocol gets private descriptors; 0 and 1 become /dev/null and the server's log (stderr), so nothing
    # printed by an import or a child can land in the protocol.
    req, rep = os.dup(0), os.dup(1)
    os.dup2(os.open(os.devnull, os.O_RDONLY), 0)
    os.dup2(2, 1)
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # wakes the select through the wakeup fd
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the launcher stops us: stdin closes
    private = [req, rep, wake_r, wake_w]

    def say(obj: dict) -> None:
        os.write(rep, (json.dumps(obj) + "\n").encode())

    say({"ready": os.getpid()})
    buf = b""
    while os.getppid() == parent_pid:
        ready, _, _ = select.select([req, wake_r], [], [], 0.5)
        if wake_r in ready:
            os.read(wake_r, 4096)
        while True:  # reap every child that ended
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if pid == 0:
                break
            say({"exit": pid, "code": -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)})
        if req in ready:
            chunk = os.read(req, 65536)
            if not chunk:
                return  # the launcher closed our stdin
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                try:
                    r = json.loads(line)
                    argv, log = [str(a) for a in r["argv"]], str(r["log"])
                except (ValueError, KeyError, TypeError) as e:
                    say({"error": f"bad request: {e}"})
                    continue
                sys.stdout.flush()
                sys.stderr.flush()
                pid = os.fork()
                if pid == 0:
                    _child(argv, log, private)
                say({"pid": pid})


class Forked:
    """A forked agent process as the launcher uses a subprocess.Popen: pid, poll(), wait(timeout), returncode."""

    def __init__(self, server: ForkServer, pid: int):
        self.server, self.pid, self.returncode = server, pid, None

    def poll(self) -> int | None:
        if self.returncode is None:
            self.returncode = self.server.codes.get(self.pid)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        end = None if timeout is None else time.monotonic() + timeout
        with self.server.changed:
            while self.poll() is None:
                left = None if end is None else end - time.monotonic()
                if left is not None and left <= 0:
                    raise subprocess.TimeoutExpired(f"agent process {self.pid}", timeout)
                if not self.server.changed.wait(left if left is not None else 1.0) and not self.server.alive():
                    # the server is gone: it can no longer tell us; a child it left is gone or orphaned
                    if not running(self.pid):
                        self.returncode = -signal.SIGKILL
        return self.returncode


def running(pid: int) -> bool:
    """Whether a process is alive (a zombie, ended but not yet reaped by its new parent, is not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except (OSError, IndexError):
        return False


class ForkServer:
    """The launcher's side: start the server, fork agent processes from it, learn when they end."""

    def __init__(self, log: Path, start_s: float = START_S):
        self.codes: dict[int, int] = {}
        self.changed = threading.Condition()
        self.replies: list[dict] = []
        with open(log, "ab") as out:
            self.proc = subprocess.Popen([sys.executable, "-m", "agentnet.forkserver", "--parent-pid",
                                          str(os.getpid())], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         stderr=out, start_new_session=True)
        self.reader = threading.Thread(target=self._read, name="forkserver-reader", daemon=True)
        self.reader.start()
        self.start_s = start_s
        self.ready = False

    def _read(self) -> None:
        for line in self.proc.stdout:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            with self.changed:
                if "exit" in msg:
                    self.codes[int(msg["exit"])] = int(msg["code"])
                else:
                    self.replies.append(msg)
                self.changed.notify_all()
        with self.changed:
            self.changed.notify_all()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def _reply(self, timeout: float) -> dict:
        end = time.monotonic() + timeout
        with self.changed:
            while not self.replies:
                left = end - time.monotonic()
                if left <= 0 or (not self.alive() and not self.reader.is_alive()):
                    raise RuntimeError(f"the agents' fork server {'did not answer' if self.alive() else 'exited'}"
                                       f" (code {self.proc.poll()})")
                self.changed.wait(min(left, 0.5))
            return self.replies.pop(0)

    def spawn(self, argv: list[str], log: Path) -> Forked:
        """Fork `agentnet <argv>` logging to `log` (appended)."""
        if not self.ready:  # the first spawn waits for the imports
            self._reply(self.start_s)
            self.ready = True
        self.proc.stdin.write((json.dumps({"argv": argv, "log": str(log)}) + "\n").encode())
        self.proc.stdin.flush()
        r = self._reply(10.0)
        if "pid" not in r:
            raise RuntimeError(f"the agents' fork server: {r.get('error', r)}")
        return Forked(self, int(r["pid"]))

    def close(self) -> None:
        """Stop the server (its stdin closes); children it forked are the launcher's to stop."""
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(5.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.reader.join(1.0)


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="agentnet's fork server for agent processes (started by `launch`)")
    ap.add_argument("--parent-pid", type=int, required=True, help="exit when this parent process is gone")
    serve(ap.parse_args().parent_pid)
