"""What travels on the wire (docs/design.md, section 6): key expressions and message formats.

msgpack only, no heavy imports, so a monitor or a test can read the traffic with nothing else.
All keys live under agentnet/<team>/:

    obs/<id>    sim -> agent   [tick, game, alive, roster, ctl_seq, own, intr, team]
    msg/<id>    agent -> team  [tick, message]                  message: the w bytes of psi, unpadded
    act/<id>    agent -> sim   [tick, action, peers] or [tick, None, peers, info]   (status / report)
                               ... + [rec] when the run is recorded: what this agent's links decided
    ctl         sim -> all     {"type": ..., "seq": ...}         state, start, out, end, shutdown
    alive/<id>  liveliness token of agent <id>

`tick` counts simulator steps over the whole run (it does not restart with each game), so a step
from the past is recognizable in any game. `roster` and `peers` are bit masks of agent ids (bit i =
agent i): the defenders still in play, and the teammates an agent hears alive. They travel as msgpack
bin, little-endian, with no trailing zero bytes: ceil(n / 8) bytes for ids below n, up to 32 for ids
0..255. (Wire version 1, before ids passed 63, sent them as 64-bit integers: such a payload is dropped
and counted as `old_wire`, and the receiver says what runs at the other end.) `own` is the agent's
(x, y) and `intr` the (x, y) of each intruder it observes, as little-endian float32 bytes (8 per
point). `team` is every defender's true angle (float32 LE, 4 bytes per id 0..n-1): the emulated radio
reads distances from it, the policy never sees it (an older simulator sends no `team`: no radio).
Inbound data is untrusted: every unpack_* raises WireError with a short reason that the
receiver counts.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from typing import NamedTuple

import msgpack

WIRE_VERSION = 2  # 2: roster and peers as bytes, ids up to 255; 1: as 64-bit integers, ids up to 63
MAX_AGENTS = 256
MAX_WIDTH = 7  # bytes per message: the export format's limit too (agentnet.manifest)
MAX_INTRUDERS = 256
MAX_MASK_BYTES = MAX_AGENTS // 8
MAX_MSG_BYTES = 32  # a msg/<id> payload: w + a few bytes of framing
MAX_OBS_BYTES = 64 + MAX_MASK_BYTES + 8 * (MAX_INTRUDERS + 1) + 4 * MAX_AGENTS
MAX_ACT_BYTES = 8192  # reports carry a small stats map; a recorded run's actions carry their link decisions
MAX_CTL_BYTES = 65536
ACTIONS = (-1, 0, 1)  # mu's output, as the manifest names it (agentnet.manifest)

_TEAM = re.compile(r"[A-Za-z0-9_.\-]{1,64}")


class WireError(ValueError):
    """An inbound payload that is dropped. `reason` is the counter it lands in."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


class VersionError(RuntimeError):
    """The other end speaks another wire version: nothing it sends can be read."""


def check_team(team: str) -> str:
    if not isinstance(team, str) or not _TEAM.fullmatch(team):
        raise ValueError(f"team name must be 1-64 characters of letters, digits, '_', '-', '.'; got {team!r}")
    return team


@dataclass(frozen=True)
class Keys:
    """Key expressions of one team."""

    team: str

    def __post_init__(self):
        check_team(self.team)

    @property
    def root(self) -> str:
        return f"agentnet/{self.team}"

    def obs(self, i: int | str) -> str:
        return f"{self.root}/obs/{i}"

    def msg(self, i: int | str) -> str:
        return f"{self.root}/msg/{i}"

    def act(self, i: int | str) -> str:
        return f"{self.root}/act/{i}"

    def alive(self, i: int | str) -> str:
        return f"{self.root}/alive/{i}"

    @property
    def ctl(self) -> str:
        return f"{self.root}/ctl"

    @property
    def all(self) -> str:
        return f"{self.root}/**"


def parse_id(key: str) -> int:
    """The agent id at the end of a key such as agentnet/T/msg/3; WireError('unknown_id') otherwise."""
    tail = key.rsplit("/", 1)[-1]
    if not tail.isdigit() or len(tail) > 3 or (len(tail) > 1 and tail[0] == "0"):
        raise WireError("unknown_id", f"key {key!r}")
    i = int(tail)
    if i >= MAX_AGENTS:
        raise WireError("unknown_id", f"key {key!r}")
    return i


_IDS = re.compile(r"(\d{1,3})(?:-(\d{1,3}))?")


def parse_ids(spec: str) -> list[int]:
    """An id list as `agentnet run --id` takes it: '3', a range '0-4', a list '0,2,5', or a mix '0-2,7'.
    Returns the distinct ids, sorted; ValueError with the reason otherwise."""
    out: list[int] = []
    for part in str(spec).split(","):
        m = _IDS.fullmatch(part.strip())
        if m is None:
            raise ValueError(f"{spec!r} is not an id, a range A-B or a list I,J,... (e.g. 3, 0-4, 0,2,5)")
        a = int(m[1])
        b = int(m[2]) if m[2] is not None else a
        if a > b:
            raise ValueError(f"{spec!r}: the range {part.strip()} runs backwards")
        if b >= MAX_AGENTS:
            raise ValueError(f"{spec!r}: agent ids must be in 0..{MAX_AGENTS - 1}")
        out += range(a, b + 1)
    if len(set(out)) != len(out):
        raise ValueError(f"{spec!r} names an id twice")
    return sorted(out)


def _unpack(payload: bytes, limit: int, max_array: int = 256):
    if len(payload) > limit:
        raise WireError("oversized", f"{len(payload)} bytes > {limit}")
    try:
        return msgpack.unpackb(payload, raw=False, strict_map_key=True, max_bin_len=limit, max_str_len=limit,
                               max_array_len=max_array, max_map_len=256, max_ext_len=0)
    except Exception as e:  # msgpack raises several types on garbage
        raise WireError("malformed", type(e).__name__) from None


def _is_int(x) -> bool:
    return type(x) is int


def mask(ids) -> int:
    """Bit mask of agent ids."""
    m = 0
    for i in ids:
        m |= 1 << int(i)
    return m


def ids(m: int) -> list[int]:
    """Agent ids in a bit mask."""
    return [i for i in range(m.bit_length()) if m >> i & 1]


def mask_bytes(m: int) -> bytes:
    """A bit mask as it travels: little-endian, no trailing zero bytes (b'' for none)."""
    return m.to_bytes((m.bit_length() + 7) // 8, "little")


OLD_WIRE = ("the sender runs an agentnet of wire version 1 (ids up to 63, masks as integers); this one speaks "
            f"version {WIRE_VERSION}: run the same agentnet release on every machine of the team")


def _mask(x, what: str) -> int:
    """A received bit mask -> int; WireError('old_wire') for a version-1 integer, 'malformed' otherwise."""
    if _is_int(x) and 0 <= x < 1 << 64:
        raise WireError("old_wire", f"{what} is an integer: {OLD_WIRE}")
    if type(x) is not bytes or len(x) > MAX_MASK_BYTES or (x and x[-1] == 0):
        raise WireError("malformed", f"{what} is not a bit mask of ids 0..{MAX_AGENTS - 1}")
    return int.from_bytes(x, "little")


# msg/<id> -------------------------------------------------------------------------------------------

def pack_msg(tick: int, message: bytes) -> bytes:
    return msgpack.packb([tick, message])


def unpack_msg(payload: bytes, width: int) -> tuple[int, bytes]:
    m = _unpack(payload, MAX_MSG_BYTES)
    if type(m) is not list or len(m) != 2 or not _is_int(m[0]) or m[0] < 0 or type(m[1]) is not bytes:
        raise WireError("malformed", "msg is not [tick, bytes]")
    if len(m[1]) != width:
        raise WireError("width", f"{len(m[1])} bytes, expected {width}")
    return m[0], m[1]


# obs/<id> -------------------------------------------------------------------------------------------

class Obs(NamedTuple):
    tick: int
    game: int
    alive: bool
    roster: int  # bit mask of the agents in play
    ctl_seq: int  # the ctl state snapshot this observation needs
    own: bytes  # 8 bytes: x, y as float32 LE
    intr: bytes  # 8 bytes per observed intruder
    team: bytes | None = None  # 4 bytes per defender id: its true angle (for the emulated radio only)


def pack_obs(tick: int, game: int, alive: bool, roster: int, ctl_seq: int, own: bytes, intr: bytes,
             team: bytes | None = None) -> bytes:
    m = [tick, game, alive, mask_bytes(roster), ctl_seq, own, intr]
    return msgpack.packb(m if team is None else m + [team])


def unpack_obs(payload: bytes) -> Obs:
    m = _unpack(payload, MAX_OBS_BYTES)
    if type(m) is not list or len(m) not in (7, 8):
        raise WireError("malformed", "obs is not a 7- or 8-element array")
    tick, game, alive, roster, ctl_seq, own, intr = m[:7]
    team = m[7] if len(m) == 8 else None
    roster = _mask(roster, "obs roster")
    if not (_is_int(tick) and tick >= 0 and _is_int(game) and game >= 0 and type(alive) is bool
            and _is_int(ctl_seq) and ctl_seq >= 0
            and type(own) is bytes and len(own) == 8 and type(intr) is bytes and len(intr) % 8 == 0
            and len(intr) <= 8 * MAX_INTRUDERS
            and (team is None or (type(team) is bytes and len(team) % 4 == 0 and len(team) <= 4 * MAX_AGENTS))):
        raise WireError("malformed", "obs fields")
    return Obs(tick, game, alive, roster, ctl_seq, own, intr, team)


def points(b: bytes) -> list[tuple[float, float]]:
    """float32 LE bytes -> [(x, y), ...] (for monitors; the agent uses numpy)."""
    v = struct.unpack(f"<{len(b) // 4}f", b)
    return list(zip(v[0::2], v[1::2], strict=True))


# act/<id> -------------------------------------------------------------------------------------------

class Act(NamedTuple):
    tick: int  # -1 for a status before the first observation
    action: int | None  # None: a status or a report, not an action
    peers: int  # bit mask of the teammates this agent hears alive
    info: dict | None  # status: model facts; report: counters
    rec: Rec | None = None  # a recorded run: the link decisions since the last one


class Rec(NamedTuple):
    """What one agent's links decided since its last record (agentnet/record.py writes it to the bag).

    `inbox` has one code per sender id (INBOX codes) for the tick just acted on; empty in a report.
    `decisions` is flat, five ints per message the emulated links decided on, in order:
    sender, the message's tick, copies (0 = dropped, 2 = duplicated), delay of each copy in µs (-1: none).
    """

    process: str  # host:pid, so a restarted agent's records are told from its earlier life's
    seq: int  # counts this process's records of the run; a report names the last one it covers
    message: bytes  # the w bytes psi said this tick (empty in a report)
    inbox: bytes  # int8 per sender id
    decisions: list[int]


# Rec.inbox: what became of each sender's message of the tick an agent acted on (agentnet.agent sets them).
NOT_AWAITED, READ, READ_OLDER, DROPPED, LATE, RADIO, MISSED = range(-1, 6)
INBOX = {NOT_AWAITED: "not awaited", READ: "read", READ_OLDER: "read, older tick", DROPPED: "dropped by the link",
         LATE: "late", RADIO: "out of radio range", MISSED: "missed: nothing by the deadline"}
DECISION_FIELDS = ("sender", "tick", "copies", "delay_us", "delay2_us")
MAX_DECISIONS = 200  # per record; more wait for the next one


def pack_act(tick: int, action: int | None, peers: int, info: dict | None = None, rec: Rec | None = None) -> bytes:
    peers = mask_bytes(peers)
    m = [tick, action, peers] if info is None and rec is None else [tick, action, peers, info]
    if rec is not None:
        m.append(list(rec))
    return msgpack.packb(m)


def _rec(r) -> Rec:
    if not (type(r) is list and len(r) == 5 and type(r[0]) is str and len(r[0]) <= 256 and _is_int(r[1])
            and r[1] >= 0 and type(r[2]) is bytes and len(r[2]) <= MAX_WIDTH and type(r[3]) is bytes
            and len(r[3]) <= MAX_AGENTS and type(r[4]) is list and len(r[4]) % 5 == 0
            and len(r[4]) <= 5 * MAX_DECISIONS
            and all(type(x) is int for x in r[4]) and (not r[4] or (min(r[4]) >= -1 and max(r[4]) < 1 << 62))):
        raise WireError("malformed", "act record fields")
    if any(c not in INBOX for c in memoryview(r[3]).cast("b")):
        raise WireError("malformed", "act record inbox code")
    return Rec(*r)


def unpack_act(payload: bytes, rec: bool = True) -> Act:
    """rec=False: a record, if any, is left unread (Act.rec None), for a reader that only passes it on."""
    m = _unpack(payload, MAX_ACT_BYTES, 5 * MAX_DECISIONS)
    if type(m) is not list or len(m) not in (3, 4, 5):
        raise WireError("malformed", "act is not [tick, action, peers(, info(, rec))]")
    tick, action, peers = m[0], m[1], m[2]
    info = m[3] if len(m) >= 4 else None
    peers = _mask(peers, "act peers")
    if not (_is_int(tick) and tick >= -1 and (action is None or (_is_int(action) and action in ACTIONS))
            and (info is None or type(info) is dict)):
        raise WireError("malformed", "act fields")
    return Act(tick, action, peers, info, _rec(m[4]) if len(m) == 5 and rec else None)


# ctl ------------------------------------------------------------------------------------------------

CTL_TYPES = ("state", "start", "out", "end", "shutdown")


def pack_ctl(kind: str, seq: int, **fields) -> bytes:
    return msgpack.packb({"type": kind, "seq": seq, **fields})


def unpack_ctl(payload: bytes) -> dict:
    m = _unpack(payload, MAX_CTL_BYTES)
    if type(m) is not dict or m.get("type") not in CTL_TYPES or not _is_int(m.get("seq")):
        raise WireError("malformed", "ctl is not a {type, seq, ...} map")
    return m
