"""A secured team (`agentnet secure init` + `agentnet launch --secure`): real processes, real TLS sessions,
the router's access control. One launch of 6 agents is attacked while it plays; every attack is counted
by an authorised observer (the monitor role, which hears everything the router lets through) and by the
agents' and the simulator's own drop counters. Each expected count is zero, and the games stay trainer
eval's.

AGENTNET_TEST_WEAKEN=acl (router ACL disabled) or =mtls (router accepts clients without a certificate,
subjects by user name alone) weakens the generated configs: the attack tests must then fail (checked by
hand)."""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import msgpack
import pytest
import zenoh

from agentnet import secure, wire
from agentnet.launcher import launch
from agentnet.model import load_model
from agentnet.scenario import parse
from agentnet.zconf import ZenohOptions, open_session
from sim.rollout import rollout
from trainer.evaluate import team_policy

N, GAMES, SEED = 6, 3, 11
# One worker runs this file, so that the module's secured launch (every attack test reads it) is played once.
pytestmark = pytest.mark.xdist_group("secure")
WEAKEN = os.environ.get("AGENTNET_TEST_WEAKEN", "")


def weaken(d: Path) -> None:
    conf = json.loads((d / "router.json5").read_text())
    if "acl" in WEAKEN:
        conf["access_control"]["enabled"] = False
    if "mtls" in WEAKEN:  # no client certificates: subjects by user name alone
        conf["transport"]["link"]["tls"]["enable_mtls"] = False
        for subject in conf["access_control"]["subjects"]:
            subject.pop("cert_common_names")
    (d / "router.json5").write_text(json.dumps(conf))


def client_conf(d: Path, ep: str, cert: str | None, user: str | None, password: str | None) -> zenoh.Config:
    """A client config built by hand: the CA (so the router's certificate checks out), optionally a
    certificate and a user/password."""
    tls = {"root_ca_certificate": str(d / "ca.pem")}
    if cert:
        tls.update(enable_mtls=True, connect_private_key=str(d / f"{cert}.key"),
                   connect_certificate=str(d / f"{cert}.pem"))
    conf = {"mode": "client", "connect": {"endpoints": [ep]}, "scouting": {"multicast": {"enabled": False}},
            "transport": {"link": {"tls": tls}}}
    if user:
        conf["transport"]["auth"] = {"usrpwd": {"user": user, "password": password}}
    return zenoh.Config.from_json5(json.dumps(conf))


def password(d: Path, role: str) -> str:
    return dict(line.split(":", 1) for line in (d / "users.txt").read_text().split())[role]


def try_open(conf: zenoh.Config) -> zenoh.Session | None:
    try:
        return zenoh.open(conf)
    except zenoh.ZError:
        return None


class Attacks(threading.Thread):
    """Waits for the team to play, then runs every attack; an observer counts what the router lets through."""

    def __init__(self, d: Path, team: str, ep: str):  # ep: the router's monitor endpoint, once it listens there
        super().__init__(daemon=True)
        self.d, self.k, self.ep = d, wire.Keys(team), ep
        self.seen: dict[str, int] = {}
        self.marked: dict[str, int] = {}  # attack -> samples carrying its mark that reached the observer
        self.result: dict[str, dict] = {}
        self.stop = threading.Event()
        self.error: BaseException | None = None

    def role(self, name: str) -> zenoh.Session:
        return open_session(ZenohOptions(connect=[self.ep], config_file=secure.config_path(self.d, name)))

    def observe(self, s: zenoh.Sample) -> None:
        kind = str(s.key_expr).split("/")[2]
        self.seen[kind] = self.seen.get(kind, 0) + 1
        payload = s.payload.to_bytes()
        for name in ATTACK_NAMES:
            if name.encode() in payload:
                self.marked[name] = self.marked.get(name, 0) + 1

    def run(self) -> None:
        try:
            with self.role("monitor") as obs:
                sub = obs.declare_subscriber(self.k.all, self.observe, allowed_origin=zenoh.Locality.REMOTE)
                end = time.monotonic() + 90
                while self.seen.get("obs", 0) < 30 and time.monotonic() < end and not self.stop.is_set():
                    time.sleep(0.02)
                self.attack()
                before = self.seen.get("obs", 0)
                end = time.monotonic() + 60  # the games go on: wait for the next observation, not a guessed time
                while self.seen.get("obs", 0) == before and time.monotonic() < end and not self.stop.is_set():
                    time.sleep(0.02)
                self.result["during_play"] = {"obs_after": self.seen.get("obs", 0) - before}
                self.stop.wait(60)
                sub.undeclare()
        except BaseException as e:  # reported by the test
            self.error = e

    def spam(self, z: zenoh.Session, name: str, keys: list[str]) -> None:
        for _ in range(5):
            for key in keys:
                z.put(key, marked(name))
            time.sleep(0.01)

    def attack(self) -> None:
        d, k, ep = self.d, self.k, self.ep
        everything = [k.obs(0), k.msg(0), k.act(0), k.ctl]
        # 1. no certificate: nothing at all, a stolen password, and plain tcp to the tls port
        tcp = "tcp/" + ep[4:]
        for name, conf in (("nocert", client_conf(d, ep, None, None, None)),
                           ("nocert_password", client_conf(d, ep, None, "monitor", password(d, "monitor"))),
                           ("plain_tcp", client_conf(d, tcp, None, "agent-0", password(d, "agent-0")))):
            z = try_open(conf)
            self.result[name] = {"opened": z is not None}
            if z is not None:
                self.spam(z, name, everything)
                z.close()
        # 2. a valid certificate with a wrong password, and agent 3's certificate with agent 5's password
        for name, conf in (("wrong_password", client_conf(d, ep, "agent-3", "agent-3", "not-the-password")),
                           ("mixed_identity", client_conf(d, ep, "agent-3", "agent-5", password(d, "agent-5")))):
            z = try_open(conf)
            self.result[name] = {"opened": z is not None}
            if z is not None:
                self.spam(z, name, [k.msg(5), k.act(5), *everything])
                z.close()
        # 3. agent 3, authenticated, speaks for agent 5: marked payloads, and a well-formed message of the
        # right width for the current tick (which would change agent 5's teammates' actions)
        with self.role("agent-3") as z:
            self.spam(z, "spoof", [k.msg(5), k.act(5), k.obs(5), k.ctl])
            tok = z.liveliness().declare_token(k.alive(5))
            for t in range(0, 400):
                z.put(k.msg(5), wire.pack_msg(t, b"\x00\x00"))
            time.sleep(0.2)
            tok.undeclare()
        # 4. the monitor: it hears the team (counted by the observer) but its puts go nowhere, a shutdown included
        with self.role("monitor") as z:
            self.spam(z, "monitor", [*(k.obs(i) for i in range(N)), k.ctl])
            z.put(k.ctl, wire.pack_ctl("shutdown", 10**6))
        time.sleep(0.3)


ATTACK_NAMES = ("nocert", "nocert_password", "plain_tcp", "wrong_password", "mixed_identity", "spoof", "monitor")


def marked(name: str) -> bytes:
    return msgpack.packb(["attack", name])  # not a valid obs/msg/act/ctl: counted as malformed where it lands


@pytest.fixture(scope="module")
def secured(tiny_model, tmp_path_factory):
    d = tmp_path_factory.mktemp("secure")
    team = f"sec{os.getpid()}"
    secure.init(d, team, N)
    weaken(d)
    sc = parse({"model": str(tiny_model), "n": N, "games": GAMES, "seed": SEED}, "secure.toml")
    atts = []

    def attack(eps):  # the router listens on the monitor endpoint (eps[1]) now, on the port it got itself
        atts.append(Attacks(d, team, eps[1]))
        atts[0].start()

    try:
        rep = launch(sc, monitor=["tls/127.0.0.1:0"], secure=d, on_listen=attack)
    finally:
        for att in atts:
            att.stop.set()
            att.join(30)
    (att,) = atts
    if att.error is not None:
        raise att.error
    print("attacks:", json.dumps(att.result), "delivered:", json.dumps(att.marked), "drops:", rep["drops"])
    return rep, att, d


def test_no_certificate_no_session(secured):
    rep, att, _ = secured
    for name in ("nocert", "nocert_password", "plain_tcp"):
        assert att.result[name] == {"opened": False}, name
        assert att.marked.get(name, 0) == 0


def test_wrong_password_refused(secured):
    rep, att, _ = secured
    assert att.result["wrong_password"] == {"opened": False}
    # agent 3's key with agent 5's password is no subject the rules know: default deny
    assert att.marked.get("mixed_identity", 0) == 0


def test_agent_cannot_speak_for_another(secured):
    rep, att, _ = secured
    assert att.marked.get("spoof", 0) == 0
    a5 = rep["agents"]["5"]
    assert a5["drops"] == {} and a5["sent"] > 0  # agent 5's own traffic went on, untouched
    # the token alive/5 that agent 3 tried to hold never showed: agent 5 joined once and never left
    assert [e["event"] for e in rep["events"] if e.get("agent") == 5] == ["join"]
    assert rep["agent_exit_codes"] == {str(i): 0 for i in range(N)}


def test_monitor_hears_but_cannot_speak(secured):
    rep, att, _ = secured
    assert min(att.seen.get(kind, 0) for kind in ("obs", "msg", "act", "ctl")) > 0
    assert att.marked.get("monitor", 0) == 0
    assert att.result["during_play"]["obs_after"] > 0  # the games were still being played after every attack


def test_secured_run_plays_trainer_eval_games(secured, tiny_model):
    rep, att, _ = secured
    assert rep["secure"] is True
    m = load_model(tiny_model)
    ref = rollout(N, SEED, indices=range(GAMES), policy=team_policy(m.psi, m.mu), fov=m.fov)
    per_game = rep["results"][0]["per_game"]
    assert [g["policy"] for g in per_game] == ref.captures.tolist()
    assert [g["steps"] for g in per_game] == ref.steps.tolist()
    # nothing of any attack reached an agent or the simulator (each would be a malformed, width or stale drop)
    assert rep["drops"] == {} and rep["malformed"] == 0 and rep["missing_acts"] == {}


def test_secure_init_and_launch_checks(tmp_path, tiny_model):
    d = tmp_path / "s"
    m = secure.init(d, "teamx", 3, "tls/10.0.0.5:7447", ["robots.example"])
    assert m["roles"] == ["router", "simulator", "monitor", "agent-0", "agent-1", "agent-2"]
    assert {"10.0.0.5", "robots.example", "localhost"} <= set(m["router_names"])
    assert oct((d / "agent-0.key").stat().st_mode & 0o777) == "0o600"
    a1 = json.loads((d / "agent-1.json5").read_text())
    assert a1["connect"]["endpoints"] == ["tls/10.0.0.5:7447"] and a1["transport"]["link"]["protocols"] == ["tls"]
    acl = json.loads((d / "router.json5").read_text())["access_control"]
    put1 = next(r for r in acl["rules"] if r["id"] == "agent-1:put")
    assert put1["key_exprs"] == ["agentnet/teamx/msg/1", "agentnet/teamx/act/1"] and put1["flows"] == ["ingress"]
    with pytest.raises(ValueError, match="already holds a team"):
        secure.init(d, "teamx", 3)
    with pytest.raises(ValueError, match="tls/HOST:PORT"):
        secure.init(tmp_path / "t", "teamx", 3, "tcp/1.2.3.4:7447")
    for data, msg in (({"n": 4}, "secures agents 0..2"), ({"n": 3, "team": "other"}, "not the secured team"),
                      ({"n": 3, "agents_per_process": 3}, "one agent per process")):
        sc = parse({"model": str(tiny_model), **data}, "x.toml")
        with pytest.raises(ValueError, match=msg):
            launch(sc, secure=d)
    from typer.testing import CliRunner

    from agentnet.cli import app

    r = CliRunner().invoke(app, ["secure", "init", str(tmp_path / "cli"), "--team", "t-1", "--agents", "2"])
    assert r.exit_code == 0 and "5 roles" in r.output, r.output
    assert secure.load(tmp_path / "cli")["team"] == "t-1"
    r = CliRunner().invoke(app, ["secure", "init", str(tmp_path / "cli2"), "--team", "bad team", "--agents", "2"])
    assert r.exit_code == 2 and "team name" in r.output
