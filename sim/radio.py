"""Radio range: whether a message reaches a teammate, from the distance between the two (docs/radio.md).

The radio is the other half of what a link does to a message (sim/link.py holds the first: loss, bursts,
delays). It acts per (sender -> receiver) pair and step, from the chord distance between the two
defenders' true positions on the unit circle that step, d = 2 sin(|phi_s - phi_r| / 2) in [0, 2]. Its
random draws use the links' hash (sim.link.uniform on the link's key), with their own draw numbers, so
the same (seed, game, step, sender, receiver, distance) always gives the same fate, in training, in
`trainer eval` and in the runtime.

Models:
    disc      delivered within range R (d <= R), never beyond. R = 2 reaches everyone.
    pathloss  log-distance path loss with log-normal shadowing, then the packet error rate of a QPSK
              frame, as Gazebo's RFComms / the SubT communication model compute it:
                  rx power (dBm) = tx_power - (l0 + 10 exponent log10(d_m)) + N(0, shadow_db)
                  BER = erfc(sqrt(P_rx / P_noise))            (QPSK, powers in mW)
                  PER = 1 - (1 - BER) ** bits                 bits = 8 (width + overhead_bytes)
              with d_m = d * unit_m metres (one game unit, the perimeter's radius, is unit_m metres).

A disc may also give each game its own range, uniform in [range, range_hi] (hashed from the seed and the
game index): a model trained across a spread of ranges draws them so.
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass, fields

import numpy as np

from sim.link import _M64, _mix, link_key, uniform

MODELS = ("disc", "pathloss")
BIN, BINS = 0.25, 8  # distance bins (game units) that reports count deliveries in: [0, 0.25), ..., [1.75, 2]
SHADOW_A, SHADOW_B, DELIVER = 8, 9, 10  # draw numbers, beside sim.link's 0..6
RANGE_DRAW = 0x52414E4745  # "RANGE": the key of a game's drawn disc range


@dataclass(frozen=True)
class RadioSpec:
    model: str = "disc"
    range: float | None = None  # disc: R in game units (chord distance; 2.0 reaches everyone)
    range_hi: float | None = None  # disc: each game draws R uniformly in [range, range_hi]
    tx_power_dbm: float = 27.0  # pathloss: Gazebo RFComms' defaults but shadow_db (10 there), unit_m, overhead_bytes
    noise_floor_dbm: float = -90.0
    l0_db: float = 40.0  # path loss at 1 m
    exponent: float = 2.5
    shadow_db: float = 6.0  # standard deviation of the log-normal shadowing, per message
    unit_m: float = 500.0  # metres per game unit
    overhead_bytes: int = 16  # frame bytes besides the message's w

    def validate(self, where: str = "radio") -> RadioSpec:
        """Raise ValueError naming the setting (`where`.name) for a bad or missing value."""
        if self.model not in MODELS:
            raise ValueError(f"{where}.model must be one of {', '.join(MODELS)}, got {self.model!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "model" or v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{where}.{f.name} must be a finite number, got {v!r}")
        if self.model == "disc":
            if self.range is None:
                raise ValueError(f"{where}.range is missing: a disc radio needs its range R (e.g. disc:0.7)")
            if self.range < 0:
                raise ValueError(f"{where}.range must be >= 0, got {self.range!r}")
            if self.range_hi is not None and self.range_hi < self.range:
                raise ValueError(f"{where}.range_hi must be >= range ({self.range}), got {self.range_hi!r}")
        else:
            if self.range is not None or self.range_hi is not None:
                raise ValueError(f"{where}.range is a disc setting; pathloss has none")
            for name in ("unit_m", "exponent"):
                if getattr(self, name) <= 0:
                    raise ValueError(f"{where}.{name} must be > 0, got {getattr(self, name)!r}")
            if self.shadow_db < 0:
                raise ValueError(f"{where}.shadow_db must be >= 0, got {self.shadow_db!r}")
            if self.overhead_bytes < 0 or int(self.overhead_bytes) != self.overhead_bytes:
                raise ValueError(f"{where}.overhead_bytes must be a whole number >= 0, got {self.overhead_bytes!r}")
        return self

    def to_dict(self) -> dict:
        """The settings that apply to this model (a manifest, a report, a scenario's [radio] table)."""
        d = asdict(self)
        if self.model == "disc":
            return {k: d[k] for k in ("model", "range", "range_hi") if d[k] is not None}
        return {k: v for k, v in d.items() if k not in ("range", "range_hi")}

    @classmethod
    def from_dict(cls, d: dict, where: str = "radio") -> RadioSpec:
        if not isinstance(d, dict):
            raise ValueError(f"{where} must be a table, got {d!r}")
        names = {f.name for f in fields(cls)}
        for k in d:
            if k not in names:
                raise ValueError(f"{where}.{k} is not a radio setting (known: {', '.join(sorted(names))})")
        if "model" not in d:
            raise ValueError(f"{where}.model is missing (one of {', '.join(MODELS)})")
        return cls(**d).validate(where)

    def label(self) -> str:
        """The command-line spelling (parse() reads it back)."""
        if self.model == "disc":
            return f"disc:{self.range:g}" + (f"-{self.range_hi:g}" if self.range_hi is not None else "")
        default = RadioSpec("pathloss")
        extra = [f"{k}={v:g}" for k, v in self.to_dict().items() if k != "model" and v != getattr(default, k)]
        return "pathloss" + (":" + ",".join(extra) if extra else "")


def parse(text: str, where: str = "--radio") -> RadioSpec:
    """The command-line spelling: disc:R, disc:LO-HI (a range per game), pathloss, pathloss:k=v,k=v."""
    model, _, rest = text.strip().partition(":")
    try:
        if model == "disc":
            m = re.fullmatch(r"\s*(-?[0-9.eE+]+)\s*(?:-\s*(-?[0-9.eE+]+)\s*)?", rest)
            if m is None:
                raise ValueError(f"{where} must be disc:R or disc:LO-HI with numbers, got {text!r}")
            return RadioSpec("disc", float(m[1]), float(m[2]) if m[2] else None).validate(where)
        if model == "pathloss":
            kw = {}
            for item in filter(None, rest.split(",")):
                k, eq, v = item.partition("=")
                if not eq:
                    raise ValueError(f"{where}: pathloss settings are name=value, got {item!r}")
                kw[k.strip()] = float(v)
            if "overhead_bytes" in kw:
                kw["overhead_bytes"] = int(kw["overhead_bytes"])
            return RadioSpec.from_dict({"model": "pathloss", **kw}, where)
    except ValueError as e:
        if str(e).startswith(where):
            raise
        raise ValueError(f"{where} {text!r}: {e}") from None
    raise ValueError(f"{where} must be disc:R (e.g. disc:0.7), disc:LO-HI or pathloss[:name=value,...]; got {text!r}")


# The formulas -------------------------------------------------------------------------------------------

def chord(phi_recv: np.ndarray, phi_send: np.ndarray) -> np.ndarray:
    """Chord distance between defenders at angles phi_recv and phi_send (broadcast): in [0, 2]."""
    return 2.0 * np.abs(np.sin((phi_send - phi_recv) / 2.0))


def rx_power_dbm(spec: RadioSpec, d, shadow=0.0):
    """Received power at chord distance d (game units), shadowing `shadow` dB."""
    d_m = np.maximum(np.asarray(d, float) * spec.unit_m, 1.0)  # the loss law holds from 1 m (l0) on
    return spec.tx_power_dbm - (spec.l0_db + 10.0 * spec.exponent * np.log10(d_m)) + shadow


def packet_error(spec: RadioSpec, d, width: int, shadow=0.0):
    """PER of a frame of w + overhead bytes at chord distance d: 1 - (1 - BER)^bits, BER = erfc(sqrt(SNR))."""
    from scipy.special import erfc  # here: a scenario check imports this module, and needs no scipy

    snr = 10.0 ** ((rx_power_dbm(spec, d, shadow) - spec.noise_floor_dbm) / 10.0)  # P_rx / P_noise
    ber = np.minimum(erfc(np.sqrt(snr)), 1.0)
    bits = 8 * (width + spec.overhead_bytes)
    return -np.expm1(bits * np.log1p(-np.minimum(ber, 1 - 1e-16)))  # 1 - (1 - ber)^bits, exact for small ber


def game_range(spec: RadioSpec, seed: int, games) -> np.ndarray:
    """disc: each game's range R, (B,): `range`, or uniform in [range, range_hi] hashed from (seed, game)."""
    games = np.asarray(games, dtype=np.uint64)
    if spec.range_hi is None:
        return np.full(games.shape, float(spec.range))
    with np.errstate(over="ignore"):
        u = uniform(_mix(np.uint64(seed & _M64) ^ np.uint64(RANGE_DRAW)) ^ games, np.uint64(0), np.uint64(0))
    return spec.range + (spec.range_hi - spec.range) * u


def delivers(spec: RadioSpec, key, step, d, width: int, r_disc=None):
    """Whether the radio delivers the message of `step` over the link hashed `key` (sim.link.link_key) at
    chord distance d: arrays broadcast, Python or numpy uint64 keys. r_disc: the disc's range (game_range)."""
    if spec.model == "disc":
        return np.asarray(d) <= (spec.range if r_disc is None else r_disc)
    with np.errstate(over="ignore"):
        u1 = uniform(key, step, SHADOW_A)
        u2 = uniform(key, step, SHADOW_B)
        u = uniform(key, step, DELIVER)
    shadow = spec.shadow_db * np.sqrt(-2.0 * np.log1p(-u1)) * np.cos(2.0 * np.pi * u2)  # Box-Muller
    return u >= packet_error(spec, d, width, shadow)


class TeamRadio:
    """The radio over every (sender -> receiver) pair of a team of n in B games (games: their indices).

    heard(step, phi, rows) -> (B', N_recv, N_send) bool: the messages of `step` the radio delivers, from the
    defenders' angles phi (B', N) that step; the diagonal (an agent's own message) always.
    """

    def __init__(self, spec: RadioSpec, seed: int, games, n: int, width: int):
        self.spec = spec.validate()
        self.width = width
        g = np.asarray(games, dtype=np.uint64).reshape(-1, 1, 1)
        r = np.arange(n, dtype=np.uint64).reshape(1, n, 1)
        s = np.arange(n, dtype=np.uint64).reshape(1, 1, n)
        with np.errstate(over="ignore"):
            self.key = link_key(np.uint64(seed & _M64), g, s, r)  # (B, N, N), the links' keys
        self.r = game_range(spec, seed, games).reshape(-1, 1, 1) if spec.model == "disc" else None
        self.eye = np.eye(n, dtype=bool)[None]

    def heard(self, step: int, phi: np.ndarray, rows=slice(None)) -> np.ndarray:
        d = chord(phi[:, :, None], phi[:, None, :])  # (B', N_recv, N_send)
        r = None if self.r is None else self.r[rows]
        return self.eye | delivers(self.spec, self.key[rows], np.uint64(step), d, self.width, r)


def into(spec: RadioSpec, seed: int, game: int, step: int, receiver: int, phi: np.ndarray, width: int
         ) -> tuple[np.ndarray, np.ndarray]:
    """One receiver's view, as TeamRadio draws it (the runtime's): from the team's angles phi (N,) that step,
    the chord distance to every sender (N,) and whether the radio delivers each one's message (N,) bool,
    its own included."""
    d = chord(phi[receiver], phi)
    with np.errstate(over="ignore"):
        keys = link_key(np.uint64(seed & _M64), np.uint64(game), np.arange(len(phi), dtype=np.uint64),
                        np.uint64(receiver))
    r = game_range(spec, seed, [game])[0] if spec.model == "disc" else None
    ok = delivers(spec, keys, np.uint64(step), d, width, r)
    ok[receiver] = True
    return d, ok
