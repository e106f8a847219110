"""The launcher's fork server (agentnet/forkserver.py): a forked `agentnet` command logs where it is told, its
exit code (or the signal that ended it) comes back as subprocess reports it, and the server ends with its
launcher."""

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from agentnet.forkserver import ForkServer, running


@pytest.fixture
def server(tmp_path):
    s = ForkServer(tmp_path / "forkserver.log")
    yield s
    s.close()


def test_a_forked_command_logs_and_its_exit_code_comes_back(server, tmp_path):
    ok = server.spawn(["run", "--help"], tmp_path / "help.log")
    bad = server.spawn(["run", "--id", "0", "--model", str(tmp_path / "none")], tmp_path / "bad.log")
    assert ok.wait(30) == 0 and ok.poll() == 0
    assert "One defender's daemon" in (tmp_path / "help.log").read_text()
    assert bad.wait(30) == 2  # `run`'s clear error for a missing model folder
    assert "none" in (tmp_path / "bad.log").read_text()
    assert ok.pid != bad.pid != server.proc.pid


def test_a_forked_process_is_named_by_its_command(server, tmp_path):
    """Its command line is the server's; top and `ps -o comm` show what it runs (an agent: "agent <ids>")."""
    q = server.spawn(["router", "--listen", "tcp/127.0.0.1:0", "--parent-pid", str(server.proc.pid)],
                     tmp_path / "q.log")
    deadline = time.monotonic() + 10
    while Path(f"/proc/{q.pid}/comm").read_text().strip() != "agentnet router" and time.monotonic() < deadline:
        time.sleep(0.05)
    assert Path(f"/proc/{q.pid}/comm").read_text().strip() == "agentnet router"
    os.killpg(q.pid, signal.SIGKILL)
    q.wait(10)


def test_a_killed_process_group_reads_as_the_signal(server, tmp_path):
    """Each forked process leads its own group (the launcher's faults kill a group); a SIGKILL reads as -9."""
    p = server.spawn(["router", "--listen", "tcp/127.0.0.1:0", "--parent-pid", str(server.proc.pid)],
                     tmp_path / "router.log")
    with pytest.raises(subprocess.TimeoutExpired):
        p.wait(0.5)
    assert os.getpgid(p.pid) == p.pid != os.getpgid(server.proc.pid)
    os.killpg(p.pid, signal.SIGKILL)
    assert p.wait(10) == -signal.SIGKILL


def test_the_server_and_its_children_end_with_their_launcher(server, tmp_path):
    """Closing the server's stdin (the launcher gone) ends it; a child that names it with --parent-pid follows."""
    p = server.spawn(["router", "--listen", "tcp/127.0.0.1:0", "--parent-pid", str(server.proc.pid)],
                     tmp_path / "router.log")
    server.close()
    assert server.proc.returncode == 0
    deadline = time.monotonic() + 10
    while running(p.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    if not running(p.pid):
        return
    os.killpg(p.pid, signal.SIGKILL)
    pytest.fail("the child outlived its fork server")


def test_a_bad_request_is_answered_and_the_server_serves_on(server, tmp_path):
    server.spawn(["run", "--help"], tmp_path / "a.log").wait(30)  # the server is up
    server.proc.stdin.write(b"{not json\n")
    server.proc.stdin.flush()
    assert "bad request" in server._reply(10)["error"]
    assert server.spawn(["run", "--help"], tmp_path / "b.log").wait(30) == 0
