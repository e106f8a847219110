"""`agentnet secure init`: everything a team needs to run authenticated, encrypted and confined.

One folder holds a CA, a certificate and key per role, a user/password dictionary, and one Zenoh
config per role (router, simulator, agent-<i>, monitor). Every session is a client of the router,
so all traffic passes the router, and the router alone enforces the rules:

- links are TLS with mutual authentication (`tls/` endpoints only: `transport/link/protocols`), and
  each session also proves a user/password, so a stolen key alone or a password alone opens nothing;
- a subject is a certificate common name *and* a user name together (zenoh matches a subject only
  when every attribute it lists matches), so agent 3's key with agent 5's password is no one;
- the access control list, default deny, confines each role to the team's exact keys (agentnet/<team>/,
  agentnet.wire.Keys): agent i puts only msg/i and act/i and holds only the token alive/i, and
  subscribes to obs/i, msg/*, ctl and alive/*; the simulator alone puts obs/* and ctl; the monitor
  only subscribes.

Zenoh ACL rules match a message only when the rule's key expression includes the message's, so the
rules name the keys as the runtime uses them (a subscription on msg/* needs a rule on msg/* or wider;
a put on msg/3 is matched by msg/3 but not by a rule on msg/5).
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import secrets
from pathlib import Path

from agentnet import wire

DEFAULT_ROUTER = "tls/127.0.0.1:7447"
MANIFEST = "team.json"
VALID_DAYS = 365


def agent_role(i: int) -> str:
    return f"agent-{i}"


def roles(n: int) -> list[str]:
    return ["router", "simulator", "monitor", *(agent_role(i) for i in range(n))]


# Certificates -------------------------------------------------------------------------------------------

def _key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _write_key(path: Path, key) -> None:
    from cryptography.hazmat.primitives import serialization

    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                            serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)  # a private key is never world-readable
    with os.fdopen(fd, "wb") as f:
        f.write(pem)


def _cert(subject_cn: str, key, issuer_cn: str, issuer_key, ca: bool, sans: list, server: bool):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.UTC)
    b = (x509.CertificateBuilder()
         .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject_cn)]))
         .issuer_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, issuer_cn)]))
         .public_key(key.public_key()).serial_number(x509.random_serial_number())
         .not_valid_before(now - datetime.timedelta(minutes=5))
         .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
         .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True))
    if ca:
        b = b.add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                          content_commitment=False, key_encipherment=False, data_encipherment=False,
                                          key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
    else:
        usage = [ExtendedKeyUsageOID.CLIENT_AUTH] + ([ExtendedKeyUsageOID.SERVER_AUTH] if server else [])
        b = b.add_extension(x509.ExtendedKeyUsage(usage), critical=False)
        b = b.add_extension(x509.SubjectAlternativeName(sans), critical=False)
    return b.sign(issuer_key, hashes.SHA256())


def _san(host: str):
    from cryptography import x509

    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _pem(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


# ACL ---------------------------------------------------------------------------------------------------

def _rule(rid: str, flow: str, messages: list[str], keys: list[str]) -> dict:
    return {"id": rid, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": keys}


def access_control(team: str, n: int) -> dict:
    """The router's ACL for a team of n agents (default deny). Ingress: what a role may send into the
    router; egress: what the router may hand it."""
    k = wire.Keys(team)
    alive_all = k.alive("*")
    rules, subjects, policies = [], [], []

    def role(name: str, rs: list[dict]) -> None:
        for r in rs:
            r["id"] = f"{name}:{r['id']}"
        rules.extend(rs)
        subjects.append({"id": name, "cert_common_names": [name], "usernames": [name]})
        policies.append({"id": name, "rules": [r["id"] for r in rs], "subjects": [name]})

    # What every role may learn: where the team's subscribers are (a client sends a put only where one is)
    # and which tokens exist. Declarations carry no data.
    def common() -> list[dict]:
        return [_rule("learn-subs", "egress", ["declare_subscriber"], [k.all]),
                _rule("learn-tokens", "egress", ["liveliness_token"], [alive_all]),
                _rule("watch-alive", "ingress", ["declare_liveliness_subscriber", "liveliness_query"], [alive_all])]

    role("simulator", [
        _rule("put", "ingress", ["put"], [k.obs("*"), k.ctl]),
        _rule("sub", "ingress", ["declare_subscriber"], [k.act("*")]),
        _rule("hear", "egress", ["put"], [k.act("*")]),
        *common()])
    role("monitor", [
        _rule("sub", "ingress", ["declare_subscriber"], [k.all, k.obs("*"), k.msg("*"), k.act("*"), k.ctl]),
        _rule("hear", "egress", ["put"], [k.all]),
        *common()])
    for i in range(n):
        role(agent_role(i), [
            _rule("put", "ingress", ["put"], [k.msg(i), k.act(i)]),
            _rule("token", "ingress", ["liveliness_token"], [k.alive(i)]),
            _rule("sub", "ingress", ["declare_subscriber"], [k.obs(i), k.msg("*"), k.ctl]),
            _rule("hear", "egress", ["put"], [k.obs(i), k.msg("*"), k.ctl]),
            *common()])
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


# Configs -----------------------------------------------------------------------------------------------

def _tls(d: Path, name: str, router: bool) -> dict:
    tls = {"root_ca_certificate": str(d / "ca.pem"), "enable_mtls": True}
    side = "listen" if router else "connect"
    tls[f"{side}_private_key"] = str(d / f"{name}.key")
    tls[f"{side}_certificate"] = str(d / f"{name}.pem")
    return tls


def role_config(d: Path, name: str, password: str, router_ep: str, team: str, n: int) -> dict:
    common = {"scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}
    if name == "router":
        port = router_ep.rsplit(":", 1)[1]
        return {"mode": "router", "listen": {"endpoints": [f"tls/0.0.0.0:{port}"]}, **common,
                "transport": {"link": {"protocols": ["tls"], "tls": _tls(d, name, True)},
                              "auth": {"usrpwd": {"user": name, "password": password,
                                                  "dictionary_file": str(d / "users.txt")}}},
                "access_control": access_control(team, n)}
    return {"mode": "client", "connect": {"endpoints": [router_ep]}, **common,
            "transport": {"link": {"protocols": ["tls"], "tls": _tls(d, name, False)},
                          "auth": {"usrpwd": {"user": name, "password": password}}}}


def init(d: Path, team: str, n: int, router_ep: str = DEFAULT_ROUTER, hosts: list[str] | None = None) -> dict:
    """Write the CA, the certificates and keys, users.txt and one config per role into d. Returns the
    manifest (also d/team.json). `hosts`: names or addresses the router is reached by (its certificate's
    subject alternative names; localhost and 127.0.0.1 always)."""
    wire.check_team(team)
    if not 1 <= n <= wire.MAX_AGENTS:
        raise ValueError(f"--agents must be in 1..{wire.MAX_AGENTS}, got {n}")
    if not router_ep.startswith("tls/") or ":" not in router_ep:
        raise ValueError(f"the router endpoint must look like tls/HOST:PORT, got {router_ep!r}")
    d = d.resolve()
    d.mkdir(parents=True, exist_ok=True)
    if (d / MANIFEST).exists():
        raise ValueError(f"{d} already holds a team ({MANIFEST}); use a new folder")
    ca_key = _key()
    ca = _cert(f"agentnet {team} CA", ca_key, f"agentnet {team} CA", ca_key, True, [], False)
    (d / "ca.pem").write_bytes(_pem(ca))
    _write_key(d / "ca.key", ca_key)
    router_host = router_ep[4:].rsplit(":", 1)[0].strip("[]")
    names = sorted({"localhost", "127.0.0.1", router_host, *(hosts or [])})
    users = {}
    for name in roles(n):
        key = _key()
        sans = [_san(h) for h in names] if name == "router" else [_san(name)]
        (d / f"{name}.pem").write_bytes(_pem(_cert(name, key, f"agentnet {team} CA", ca_key, False, sans,
                                                   name == "router")))
        _write_key(d / f"{name}.key", key)
        users[name] = secrets.token_urlsafe(18)
    fd = os.open(d / "users.txt", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write("".join(f"{u}:{p}\n" for u, p in users.items()))
    for name, pw in users.items():
        path = d / f"{name}.json5"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)  # holds the role's password
        with os.fdopen(fd, "w") as f:
            json.dump(role_config(d, name, pw, router_ep, team, n), f, indent=1)
    manifest = {"team": team, "agents": n, "router": router_ep, "router_names": names, "roles": roles(n)}
    (d / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def load(d: Path) -> dict:
    """The manifest of a folder made by init, checked; ValueError with the reason otherwise."""
    try:
        m = json.loads((Path(d) / MANIFEST).read_text())
        wire.check_team(m["team"])
        n = int(m["agents"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{d} is not a folder made by `agentnet secure init` ({e})") from e
    for name in roles(n):
        if not (Path(d) / f"{name}.json5").is_file():
            raise ValueError(f"{d}: {name}.json5 is missing")
    return m


def config_path(d: Path, role: str) -> str:
    return str((Path(d) / f"{role}.json5").resolve())
