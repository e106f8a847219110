"""The team network Phi_d of the paper (section IV): every agent's psi and mu (docs/design.md section 5).

Per agent, four MLP modules (Leaky ReLU):
    rho   = [rho_d(own), sum_j rho_a(intr_j)]     perception, a masked sum over the intruders it sees
    msg   = quantize(tau(rho))                    w values in [0, 1] on 256 levels: the w-byte message
    psi   = tau . rho                             what the agent says
arch "deepsets", the paper's network:
    logit = nu([rho, sum_k sigma(msg_k)])         over the messages it received, its own included
arch "scan" (shipped): one sum cannot turn the set into a matching, so sigma decodes each message into
a bearing on the circle plus features, and
    seq   = sort by bearing relative to the agent: itself, its seen intruders, its heard teammates
    logit = nu([rho, biGRU(seq) at the agent's own place])
On the circle each intruder is beaten by the defenders in an arc around it, and maximum matching of
points to arcs is a sweep in angular order: a recurrence over that order can carry the sweep.
mu = nu . [rho, sigma ..] is what the agent does, with logits over the actions {-1, 0, +1}.
A relay network's psi also reads what the agent heard the step before, so news travels one radio hop per
step (Tolstaya et al.'s delayed aggregation):
    r     = max_k sigma_r([msg_k(t-1), own])          over the messages it heard at t-1, its own included
    msg_t = quantize(tau([rho, r]))
Training unrolls that on a static state (K exchange rounds, one hop each): the game moves little per step.
With angle_byte, byte 0 is not learned: it is the sender's angle on 256 levels (sim.baselines.quantize_angle,
what `engineered` sends), mu's scan places the teammate at that angle, and the bytes after it are free.
With relay_items (a relay, angle_byte, w = 3), psi is fixed too: bytes 1 and 2 are the angles of the teammates
it heard the step before farthest counter-clockwise and clockwise of it, and mu inserts those into the scan as
items of their own ("relayed"), one per angle not already heard directly.
With relay_fields (a relay, angle_byte, w = 4), psi sends two boundary fields of a distributed scan: byte 1, L,
is tau_l of what the agent perceives and of the L of its nearest heard counter-clockwise teammate (the step
before); byte 2, R, the mirror image; byte 3 the arc each field has travelled (in 16ths of a half circle), so a
field that would pass the antipode is dropped and its successor starts afresh. mu opens its forward sweep with the
R of the farthest heard clockwise teammate and its backward sweep with the L of the farthest counter-clockwise one
(two items outside the bearings of everything else), and reads every teammate's fields with its item.

TeamNet.forward runs the whole team at once (training); TeamNet.psi and TeamNet.mu run one agent per
row, and trainer/export.py scripts them into psi.pt and mu.pt.

Shapes: B states, N agent slots, M intruder slots, K agents (one per row), J messages, w message width,
F = feat, d = scan_dim.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import torch
import torch.nn as nn

from agentnet.manifest import LEVELS, MAX_WIDTH
from sim.observe import FOVS
from sim.settings import flag, option, problems

ARCHS = ("scan", "deepsets")

# What older manifests and checkpoints hold. Options removed from the code (last in commit a30951c) are read
# at the one value the code still has, and rejected at any other; options they predate count as what those
# runs were trained with.
REMOVED = {"scan_core": "bigru", "scan_context": 0, "scan_stride": 1, "msg_norm": False, "bearing": "learned",
           "msg_l1": 0.0, "msg_l2": 0.0}
PREDATES = {"arch": "deepsets", "scan_dim": 64, "scan_layers": 1, "bearing_loss": 0.0}


@dataclass
class Config:
    """The network's settings (trainer.train.TrainConfig adds the training recipe's). The defaults are the
    shipped network: arch scan with two bidirectional GRU layers."""

    arch: str = option("scan", "scan: the items in bearing order through a bidirectional GRU (the shipped "
                       "network); deepsets: the paper's network, one sum over the received messages.", choices=ARCHS)
    fov: int = option(360, "Field of view in degrees.", choices=FOVS)
    width: int = option(1, "Message width w, bytes per message (0: no communication).", min=0, max=MAX_WIDTH)
    comm_dropout: float = option(0.0, "Drop each received teammate message with this probability in training, "
                                 "as a lossy link would.", min=0.0, lt=1.0)
    hidden: int = option(128, "Hidden layer size of every module.", min=1)
    layers: int = option(3, "Layers per module.", min=1)
    feat: int = option(128, "Output size of rho_d, rho_a and sigma.", min=1)
    body_frame: bool = option(True, "rho_a sees each intruder in the agent's frame (--no-body-frame: absolute "
                              "(x, y) only, as in the paper).")
    scan_dim: int = option(64, "scan: GRU state size per direction.", min=1)
    scan_layers: int = option(2, "scan: stacked bidirectional GRU layers.", min=1)
    relay: bool = option(False, "psi also reads the messages the agent heard the step before (sigma_r, a max "
                         "over them), so news travels beyond one radio hop, one hop per step.")
    angle_byte: bool = option(False, "scan: byte 0 of each message is the sender's angle on 256 levels, as "
                              "engineered sends it, not learned: the scan places each teammate there, no bearing "
                              "loss is needed, and the bytes after it are free.")
    relay_items: bool = option(False, "With --relay --angle-byte --width 3: psi is fixed, not learned: bytes 1 and "
                               "2 are the angles of the teammates it heard the step before farthest counter-"
                               "clockwise and clockwise of it (its own when none), and mu inserts them into the "
                               "scan as items flagged relayed. Only mu learns.")
    relay_fields: bool = option(False, "With --relay --angle-byte --width 4: bytes 1-2 are the two boundary fields "
                                "of a distributed scan, each learned from the agent's perception and the field of "
                                "its nearest heard teammate on that side the step before; byte 3 their arcs. mu "
                                "opens each sweep with the field from beyond the farthest teammate heard.")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, saved: dict):
        """Settings as a manifest or checkpoint recorded them, older ones included (REMOVED, PREDATES)."""
        names = {f.name for f in fields(cls)}
        kw = {k: v for k, v in PREDATES.items() if k in names}
        for k, v in saved.items():
            if k in names:
                kw[k] = v
            elif k not in REMOVED:
                raise ValueError(f"unknown setting {k!r}")
            elif v != REMOVED[k]:
                raise ValueError(f"{k} = {v!r} was removed from the code (last in commit a30951c); "
                                 f"only {k} = {REMOVED[k]!r} is still read")
        return cls(**kw)

    def problems(self) -> list[str]:
        """Every setting outside its declared rule, named as its command-line option, then the settings that
        cannot go together."""
        out = problems(self, name=flag)
        if self.angle_byte and (self.arch != "scan" or self.width < 1):
            out.append("--angle-byte needs --arch scan and --width >= 1")
        if self.relay_items and not (self.relay and self.angle_byte and self.width == 3):
            out.append("--relay-items needs --relay --angle-byte --width 3")
        if self.relay_fields and not (self.relay and self.angle_byte and self.width == 4 and not self.relay_items):
            out.append("--relay-fields needs --relay --angle-byte --width 4 (and not --relay-items)")
        return out


def mlp(n_in: int, hidden: int, n_out: int, layers: int) -> nn.Sequential:
    dims = [n_in] + [hidden] * (layers - 1) + [n_out]
    mods: list[nn.Module] = []
    for i in range(layers):
        mods.append(nn.Linear(dims[i], dims[i + 1]))
        if i < layers - 1:
            mods.append(nn.LeakyReLU(0.01))
    return nn.Sequential(*mods)


def intruder_features(own: torch.Tensor, intr: torch.Tensor, body_frame: bool) -> torch.Tensor:
    """Per-intruder input of rho_a. own (..., 2), intr (..., M, 2) -> (..., M, 6), or (..., M, 2).

    Body frame: the intruder relative to the agent, rotated so the agent sits on +x, its polar
    offset (relative angle, radius), and its absolute position. The paper's form: (x, y) only.
    """
    if not body_frame:
        return intr
    c, s = own[..., 0:1], own[..., 1:2]  # (..., 1): the agent is at (cos phi, sin phi)
    rel = intr - own.unsqueeze(-2)
    rx = c * rel[..., 0] + s * rel[..., 1]
    ry = -s * rel[..., 0] + c * rel[..., 1]
    ix = c * intr[..., 0] + s * intr[..., 1]  # intruder in the rotated frame
    iy = -s * intr[..., 0] + c * intr[..., 1]
    ang = torch.atan2(iy, ix)  # angle of the intruder as seen from the agent's radius
    r = torch.sqrt(ix * ix + iy * iy)
    return torch.stack([rx, ry, ang, r, intr[..., 0], intr[..., 1]], -1)


def quantize(x: torch.Tensor) -> torch.Tensor:
    """Round to 256 levels; straight-through gradient."""
    return x + (torch.round(x * LEVELS) / LEVELS - x).detach()


def angle_code(own: torch.Tensor) -> torch.Tensor:
    """The fixed angle byte (sim.baselines.quantize_angle) of agents at own (..., 2) -> (..., 1), 0..255 as
    floats."""
    phi = torch.remainder(torch.atan2(own[..., 1], own[..., 0]), 2 * math.pi)
    return torch.remainder(torch.round(phi * (256 / (2 * math.pi))), 256.0).unsqueeze(-1)


def code_unit(code: torch.Tensor) -> torch.Tensor:
    """Angle bytes (...) as 0..255 floats -> the unit vectors (..., 2) they stand for."""
    phi = code * (2 * math.pi / 256)
    return torch.stack([torch.cos(phi), torch.sin(phi)], -1)


def circ(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Offset of angle bytes b from a, in levels, in [-128, 127] (broadcast)."""
    return torch.remainder(b - a + 128, 256.0) - 128


def farthest(own: torch.Tensor, vals: torch.Tensor, heard: torch.Tensor) -> torch.Tensor:
    """relay_items' psi: own (..., 2), the messages heard the step before vals (..., J, 3) (values, byte / 255),
    heard (..., J) -> the message (..., 3) as bytes 0..255 (floats): the agent's angle byte, then the angle
    bytes of the heard teammates farthest counter-clockwise and clockwise of it (its own when none)."""
    me = angle_code(own)  # (..., 1)
    off = circ(me, torch.round(vals[..., 0] * 255.0)) * heard.to(vals.dtype)  # (..., J); 0 where not heard
    pad = me * 0  # nothing heard: the agent itself on both sides
    ccw = torch.cat([off, pad], -1).amax(-1, keepdim=True)
    cw = torch.cat([off, pad], -1).amin(-1, keepdim=True)
    return torch.cat([me, torch.remainder(me + ccw, 256.0), torch.remainder(me + cw, 256.0)], -1)


# relay_fields' arcs: a field expires past half the circle, 128 angle levels, as the scan cuts at the antipode; on
# the wire an arc is a nibble of 8-level steps (11.25 deg). TorchScript reads no module constants: the figures are
# written out where used.


def nearest_side(off: torch.Tensor, heard: torch.Tensor, ccw: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """Offsets off (..., J) in levels of the heard (..., J) teammates -> the index (..., 1) of the nearest one on
    the counter-clockwise (off > 0) or clockwise (off < 0) side, and whether there is one (..., 1)."""
    side = heard & (off > 0) if ccw else heard & (off < 0)
    key = torch.where(side, off.abs(), torch.full_like(off, 1000.0))
    return torch.argmin(key, -1, keepdim=True), side.any(-1, keepdim=True)


def farthest_side(off: torch.Tensor, heard: torch.Tensor, ccw: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """As nearest_side, the farthest heard teammate on that side."""
    side = heard & (off > 0) if ccw else heard & (off < 0)
    key = torch.where(side, off.abs(), torch.full_like(off, -1.0))
    return torch.argmax(key, -1, keepdim=True), side.any(-1, keepdim=True)


def field_arcs(codes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """relay_fields' byte 3 (..., as 0..255 floats) -> the arcs of L and R in levels (...), (...)."""
    return torch.floor(codes / 16) * 8.0, torch.remainder(codes, 16) * 8.0


def field_input(off: torch.Tensor, heard: torch.Tensor, arc: torch.Tensor, field: torch.Tensor, rho: torch.Tensor,
                ccw: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """One field of relay_fields' psi: the heard teammates' offsets off (..., J) in levels, heard (..., J), their
    fields' arcs (..., J) and values field (..., J), the agent's rho (..., 2F) -> tau_l's or tau_r's input
    (..., 2F + 4) and the new field's arc on the wire (..., 1), 0..15. It continues the nearest heard teammate's
    field on that side unless that would pass the half circle."""
    j, has = nearest_side(off, heard, ccw)  # (..., 1)
    step = off.gather(-1, j).abs()
    travelled = arc.gather(-1, j) + step
    ok = (has & (travelled <= 128.0)).to(rho.dtype)  # half the circle
    prev = field.gather(-1, j) * ok  # its gradient kept: quantize passes it through
    x = torch.cat([rho, prev, ok, travelled * ok / 128.0, step * ok / 128.0], -1)
    return x, torch.clamp(torch.round(travelled * ok / 8.0), max=15.0)


def rotate_into(own: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """Points (..., J, 2) in the frame where the agent at `own` (..., 2) sits on +x."""
    c, s = own[..., 0:1], own[..., 1:2]
    x, y = pts.unbind(-1)
    return torch.stack([c * x + s * y, c * y - s * x], -1)


def bearing_order(me: torch.Tensor, x: torch.Tensor, b: torch.Tensor, ok: torch.Tensor):
    """The agent (K, d) and its items x (K, I, d) at bearings b (K, I), present where ok, as one sequence
    in bearing order, absent items (zeroed) in front -> seq (K, T = I + 1, d), present (K, T, 1) and the
    agent's place in it (K,)."""
    K = x.shape[0]
    seq = torch.cat([me.unsqueeze(1), x], 1)  # the agent is slot 0, at bearing 0
    key = torch.where(ok, b, torch.full_like(b, -10.0))
    order = torch.sort(torch.cat([key.new_zeros(K, 1), key], 1), 1)[1]  # (K, T)
    on = torch.gather(torch.cat([ok.new_ones(K, 1), ok], 1), 1, order).unsqueeze(-1).to(x.dtype)
    seq = torch.gather(seq, 1, order.unsqueeze(-1).expand(-1, -1, seq.shape[-1])) * on
    return seq, on, torch.argmax((order == 0).to(torch.int32), 1)


class BiGRU(nn.Module):
    """Stacked bidirectional GRUs over the whole bearing order, masked between layers, read out at the
    agent: every layer after the first sees each item in the context of both its sides. No bias, so from
    a zero state an absent (zero) item leaves the state at zero. trainer/export.py steps the same weights
    by hand for a few agents (FewGRU)."""

    def __init__(self, d: int, layers: int):
        super().__init__()
        self.grus = nn.ModuleList([nn.GRU(d if i == 0 else 2 * d, d, bias=False, batch_first=True,
                                          bidirectional=True) for i in range(layers)])

    def forward(self, me: torch.Tensor, x: torch.Tensor, b: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
        """me (K, d), items x (K, I, d) at bearings b (K, I), present where ok -> (K, 2d) at the agent."""
        h, on, at = bearing_order(me, x, b, ok)  # (K, T, d), (K, T, 1), (K,)
        # The absent items stand in front, where from a zero state they leave every state at zero: the GRUs
        # need only the longest run of present ones (under a radio most teammates' slots are empty).
        cut = h.shape[1] - int(on.sum(1).max())
        h, on, at = h[:, cut:], on[:, cut:], at - cut
        for gru in self.grus:
            h = gru(h)[0] * on  # (K, T, 2d); zero where absent, so the next layer ignores those slots
        return h[torch.arange(x.shape[0], device=x.device), at]


class Scan(nn.Module):
    """sigma and nu of arch "scan", one agent per row."""

    def __init__(self, cfg: Config):
        super().__init__()
        H, F, L, d = cfg.hidden, cfg.feat, cfg.layers, cfg.scan_dim
        self.width, self.angle_byte, self.relay_items = cfg.width, cfg.angle_byte, cfg.relay_items
        self.relay_fields = cfg.relay_fields
        if cfg.angle_byte:  # the bearing is byte 0; sigma reads it and what follows (bytes 1-2 of relay_items
            # as the angles they are), both in the receiver's frame
            self.sigma = mlp(2 + (4 if cfg.relay_items or cfg.relay_fields else cfg.width - 1), H, F, L)
        else:
            self.sigma = mlp(max(cfg.width, 1), H, F + 2, L)  # -> (features, bearing as a 2-vector)
        if cfg.relay_items:
            self.relay_in = nn.Linear(4, d)  # a relayed angle and the teammate that relayed it; its bias: the flag
        if cfg.relay_fields:  # a field from beyond, its arc and the teammate that sent it, one layer per sweep
            self.field_fwd = nn.Linear(4, d)
            self.field_bwd = nn.Linear(4, d)
        self.self_in = nn.Linear(2 * F, d)
        self.intr_in = nn.Linear(F + 2, d)
        self.mate_in = nn.Linear(F + 2, d)
        self.core = BiGRU(d, cfg.scan_layers)
        self.nu = mlp(2 * F + 2 * d, H, 3, L)

    def decode(self, vals: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """sigma: message values (..., w) -> features (..., F), bearing unit vector (..., 2)."""
        out = self.sigma(vals)
        return out[..., :-2], out[..., -2:] / (out[..., -2:].norm(2, -1, True) + 1e-6)

    def relayed_items(self, own: torch.Tensor, vals: torch.Tensor, heard: torch.Tensor
                      ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """relay_items: the angles that heard messages relay (bytes 1, 2), each kept once and only where no
        message heard directly (nor the agent itself) is within one level of it: own (K, 2), vals (K, J, 3),
        heard (K, J) -> items (K, 2J, d), bearings (K, 2J), present (K, 2J)."""
        codes = torch.round(vals * 255.0)  # (K, J, 3)
        me = angle_code(own)  # (K, 1)
        rel = torch.cat([codes[..., 1], codes[..., 2]], 1)  # (K, 2J)
        by = torch.cat([codes[..., 0], codes[..., 0]], 1)  # who relayed each
        ok = torch.cat([heard, heard], 1) & (rel != by)  # a sender with nobody on that side sends itself
        direct = torch.cat([me, codes[..., 0]], 1)  # (K, J + 1)
        direct_ok = torch.cat([heard.new_ones(heard.shape[0], 1), heard], 1)
        near = (circ(rel.unsqueeze(-1), direct.unsqueeze(1)).abs() <= 1) & direct_ok.unsqueeze(1)  # (K, 2J, J + 1)
        ok = ok & ~near.any(-1)
        T = rel.shape[1]
        dup = (circ(rel.unsqueeze(-1), rel.unsqueeze(1)).abs() <= 1) & ok.unsqueeze(1)  # (K, c, c'): c' near c
        earlier = torch.ones(T, T, dtype=torch.bool, device=own.device).tril(-1)  # c' < c
        ok = ok & ~(dup & earlier).any(-1)
        ru, rb = rotate_into(own, code_unit(rel)), rotate_into(own, code_unit(by))
        x = self.relay_in(torch.cat([ru, rb], -1))
        return x, torch.atan2(ru[..., 1], ru[..., 0]), ok

    def boundary_inputs(self, own: torch.Tensor, vals: torch.Tensor, heard: torch.Tensor
                        ) -> tuple[torch.Tensor, torch.Tensor]:
        """relay_fields: what lies beyond the teammates heard: the R of the farthest heard clockwise and the L of
        the farthest heard counter-clockwise, each with its arc and its sender in the receiver's frame: own (K, 2),
        vals (K, J, 4), heard (K, J) -> inputs (K, 2, 4), clockwise first, and present (K, 2)."""
        codes = torch.round(vals * 255.0)  # (K, J, 4)
        off = circ(angle_code(own), codes[..., 0])  # (K, J) levels; the agent's own message is at 0
        arc_l, arc_r = field_arcs(codes[..., 3])
        j_cw, has_cw = farthest_side(off, heard, False)  # (K, 1)
        j_ccw, has_ccw = farthest_side(off, heard, True)
        u_cw = rotate_into(own, code_unit(codes[..., 0].gather(1, j_cw)))  # (K, 1, 2): the sender in the frame
        u_ccw = rotate_into(own, code_unit(codes[..., 0].gather(1, j_ccw)))
        cw = torch.cat([vals[..., 2].gather(1, j_cw), arc_r.gather(1, j_cw) / 128.0, u_cw[:, 0]], -1)  # (K, 4)
        ccw = torch.cat([vals[..., 1].gather(1, j_ccw), arc_l.gather(1, j_ccw) / 128.0, u_ccw[:, 0]], -1)
        return torch.stack([cw, ccw], 1), torch.cat([has_cw, has_ccw], 1)

    def boundary_items(self, own: torch.Tensor, vals: torch.Tensor, heard: torch.Tensor
                       ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """relay_fields: the two boundary inputs as items that open the sweeps: the clockwise one at bearing -4,
        before every other item, the counter-clockwise one at +4, after every other -> items (K, 2, d),
        bearings (K, 2), present (K, 2)."""
        x, ok = self.boundary_inputs(own, vals, heard)
        b = torch.tensor([-4.0, 4.0], device=own.device).expand(own.shape[0], 2)
        return torch.stack([self.field_fwd(x[:, 0]), self.field_bwd(x[:, 1])], 1), b, ok

    def teammates(self, own: torch.Tensor, vals: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Heard messages vals (K, J, w) -> sigma's features (K, J, F) and the sender's bearing in the receiver's
        frame (K, J, 2)."""
        if self.angle_byte:
            codes = torch.round(vals * 255.0)
            ru = rotate_into(own, code_unit(codes[..., 0]))
            if self.relay_items:
                rest = torch.cat([rotate_into(own, code_unit(codes[..., 1])),
                                  rotate_into(own, code_unit(codes[..., 2]))], -1)
            elif self.relay_fields:
                arc_l, arc_r = field_arcs(codes[..., 3])
                rest = torch.cat([vals[..., 1:3], torch.stack([arc_l, arc_r], -1) / 128.0], -1)
            else:
                rest = vals[..., 1:]
            return self.sigma(torch.cat([ru, rest], -1)), ru
        f, u = self.decode(vals)  # (K, J, F), (K, J, 2)
        return f, rotate_into(own, u)

    def forward(self, own: torch.Tensor, rho: torch.Tensor, a: torch.Tensor, intr: torch.Tensor,
                intr_mask: torch.Tensor, vals: torch.Tensor, heard: torch.Tensor) -> torch.Tensor:
        """own (K, 2), rho (K, 2F), a = rho_a per intruder (K, M, F), intr (K, M, 2), intr_mask (K, M),
        vals (K, J, w) message values, heard (K, J) -> logits (K, 3)."""
        ri = rotate_into(own, intr)  # (K, M, 2) the agent on +x
        items = [self.intr_in(torch.cat([a, ri / ri.norm(2, -1, True).clamp_min(1e-6)], -1))]  # (K, M, d)
        bear = [torch.atan2(ri[..., 1], ri[..., 0])]  # (K, M) bearing relative to the agent, (-pi, pi]
        valid = [intr_mask]
        if self.width > 0:
            f, ru = self.teammates(own, vals)
            items.append(self.mate_in(torch.cat([f, ru], -1)))
            bear.append(torch.atan2(ru[..., 1], ru[..., 0]))
            valid.append(heard)
        if hasattr(self, "relay_in"):  # relay_items (resolved when TorchScript compiles)
            x, b, ok = self.relayed_items(own, vals, heard)
            items.append(x)
            bear.append(b)
            valid.append(ok)
        if hasattr(self, "field_fwd"):  # relay_fields (resolved when TorchScript compiles)
            x, b, ok = self.boundary_items(own, vals, heard)
            items.append(x)
            bear.append(b)
            valid.append(ok)
        x, b, ok = torch.cat(items, 1), torch.cat(bear, 1), torch.cat(valid, 1)  # (K, I, d), (K, I), (K, I)
        return self.nu(torch.cat([rho, self.core(self.self_in(rho), x, b, ok)], -1))


class TeamNet(nn.Module):
    def __init__(self, cfg: Config):
        super().__init__()
        if problems := cfg.problems():
            raise ValueError("; ".join(problems))
        self.cfg = cfg
        self.body_frame, self.width, self.feat = cfg.body_frame, cfg.width, cfg.feat  # for TorchScript
        self.angle_byte = cfg.angle_byte
        H, F, L = cfg.hidden, cfg.feat, cfg.layers
        w = max(cfg.width, 1)  # width 0 keeps a dummy output, so every width has one shape
        self.rho_d = mlp(2, H, F, L)
        self.rho_a = mlp(6 if cfg.body_frame else 2, H, F, L)
        if cfg.relay_fields:  # each field from what the agent perceives and its neighbour's field on that side
            self.tau_l = mlp(2 * F + 4, H, 1, L)
            self.tau_r = mlp(2 * F + 4, H, 1, L)
        elif not cfg.relay_items:  # relay_items' psi is fixed (farthest): nothing of psi learns
            self.tau = mlp((3 if cfg.relay else 2) * F, H, w, L)
        if cfg.relay and not (cfg.relay_items or cfg.relay_fields):
            self.sigma_r = mlp(w + 2, H, F, L)  # a heard message and the agent's own position -> relay features
        if cfg.arch == "scan":
            self.scan = Scan(cfg)  # holds sigma and nu
        else:
            self.sigma = mlp(w, H, F, L)
            self.nu = mlp(3 * F, H, 3, L)

    def perceive(self, own: torch.Tensor, intr: torch.Tensor, intr_mask: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        """rho: own (..., 2), intr (..., M, 2), intr_mask (..., M) -> (..., 2F), and rho_a per intruder
        (..., M, F), zero where not seen."""
        a = self.rho_a(intruder_features(own, intr, self.body_frame)) * intr_mask.unsqueeze(-1).float()
        return torch.cat([self.rho_d(own), a.sum(-2)], -1), a

    def message(self, rho: torch.Tensor, own: torch.Tensor | None = None) -> torch.Tensor:
        """tau: rho (..., 2F), or [rho, r] (..., 3F) for a relay, of agents at own (..., 2) (needed with
        angle_byte) -> the message's w values in [0, 1], not yet on the 256-level grid (with angle_byte, byte 0
        is on it already)."""
        if hasattr(self, "tau"):
            out = torch.sigmoid(self.tau(rho))
            if self.angle_byte:
                assert own is not None, "angle_byte: message() needs the agents' positions"
                return torch.cat([angle_code(own) / 255.0, out[..., : self.width - 1]], -1)  # LEVELS
            return out[..., : self.width]
        return rho.new_zeros(list(rho.shape[:-1]) + [self.width])  # relay_items says farthest()

    def fields(self, own: torch.Tensor, rho: torch.Tensor, vals: torch.Tensor, heard: torch.Tensor) -> torch.Tensor:
        """relay_fields' psi: agents at own (..., 2) perceiving rho (..., 2F), the messages they heard the step
        before vals (..., J, 4), heard (..., J) -> the message (..., 4) in [0, 1], on the 256-level grid: the angle
        byte, L, R and their arcs. L continues the L of the nearest heard counter-clockwise teammate, unless that
        field would pass the half circle; then, or with nobody heard on that side, L starts here (arc 0)."""
        # One absent slot more, so that an agent that heard nothing (J = 0 in the runtime) has a side to look at.
        vals = torch.cat([vals, vals.new_zeros(vals.shape[:-2] + (1, 4))], -2)  # (..., J + 1, 4)
        heard = torch.cat([heard, heard.new_zeros(heard.shape[:-1] + (1,))], -1)
        codes = torch.round(vals * 255.0)
        me = angle_code(own)  # (..., 1)
        off = circ(me, codes[..., 0])  # (..., J + 1) levels
        arc_l, arc_r = field_arcs(codes[..., 3])
        x_l, arc_l = field_input(off, heard, arc_l, vals[..., 1], rho, True)
        x_r, arc_r = field_input(off, heard, arc_r, vals[..., 2], rho, False)
        lr = torch.sigmoid(torch.cat([self.tau_l(x_l), self.tau_r(x_r)], -1))  # (..., 2)
        lr = lr + (torch.round(lr * 255.0) / 255.0 - lr).detach()  # quantize(), written out for TorchScript
        return torch.cat([me / 255.0, lr, (arc_l * 16 + arc_r) / 255.0], -1)

    def relayed(self, own: torch.Tensor, vals: torch.Tensor, heard: torch.Tensor) -> torch.Tensor:
        """sigma_r, then a max: own (..., 2), the values of the messages heard the step before vals (..., J, w),
        heard (..., J) -> r (..., F). A max, not a sum: exact in any order, so an agent that gets its messages
        in another order (the runtime) computes the same r."""
        own_j = own.unsqueeze(-2) * torch.ones_like(vals[..., :1])  # (..., J, 2)
        x = torch.relu(self.sigma_r(torch.cat([vals, own_j], -1))) * heard.unsqueeze(-1).to(vals.dtype)
        return torch.cat([x, x.new_zeros(x.shape[:-2] + (1, x.shape[-1]))], -2).amax(-2)  # 0 when none heard

    def psi(self, own: torch.Tensor, intr: torch.Tensor, intr_mask: torch.Tensor, vals: torch.Tensor,
            heard: torch.Tensor) -> torch.Tensor:
        """One agent per row: own (K, 2), intr (K, M, 2), intr_mask (K, M), and for a relay the values of the
        messages it heard the step before vals (K, J, w), heard (K, J) -> its message, uint8 (K, w)."""
        if hasattr(self, "tau_l"):  # relay_fields (resolved when TorchScript compiles)
            rho = self.perceive(own, intr, intr_mask)[0]
            return torch.round(self.fields(own, rho, vals, heard) * 255.0).to(torch.uint8)
        if not hasattr(self, "tau"):  # relay_items: fixed bytes (resolved when TorchScript compiles)
            return farthest(own, vals, heard).to(torch.uint8)
        rho = self.perceive(own, intr, intr_mask)[0]
        if hasattr(self, "sigma_r"):  # resolved when TorchScript compiles
            rho = torch.cat([rho, self.relayed(own, vals, heard)], -1)
        return torch.round(self.message(rho, own) * 255.0).to(torch.uint8)  # LEVELS: TorchScript reads no import

    def mu(self, own: torch.Tensor, intr: torch.Tensor, intr_mask: torch.Tensor, vals: torch.Tensor,
           heard: torch.Tensor) -> torch.Tensor:
        """One agent per row: own (K, 2), intr (K, M, 2), intr_mask (K, M), the values of the messages it
        received vals (K, J, w) (its own included), heard (K, J) -> logits (K, 3)."""
        rho, a = self.perceive(own, intr, intr_mask)  # (K, 2F), (K, M, F)
        if hasattr(self, "scan"):  # TorchScript resolves this when it compiles: one arch's code only
            return self.scan(own, rho, a, intr, intr_mask, vals, heard)
        if self.width == 0:
            s = torch.zeros(rho.shape[0], self.feat)
        else:
            s = (self.sigma(vals) * heard.unsqueeze(-1).float()).sum(-2)  # (K, F): sum_k sigma(msg_k)
        return self.nu(torch.cat([rho, s], -1))

    @torch.jit.ignore  # the team at once, for training; the export scripts psi and mu
    def forward(self, own, intr, intr_mask, agent_mask, heard=None, aux: bool = False, rounds=(), stale=None,
                relay_state: bool = False):
        """own (B, N, 2), intr (B, N, M, 2), intr_mask (B, N, M), agent_mask (B, N), and heard (B, N, N)
        bool [receiver, sender]: the messages the links delivered (the diagonal, the own message, True;
        None: every present teammate's) -> logits (B, N, 3). aux: also each sender's decoded-bearing
        error 1 - cos(decoded - true bearing), (B, N) (zero for deepsets and width 0). A relay exchanges
        messages len(rounds) times before mu reads them, round k through the delivered mask rounds[k]
        (None: every present teammate's), as one hop per step would on a state that stood still.
        stale = (own, intr, intr_mask) of the A + 1 latest states, now first ((B, A+1, N, 2), (B, A+1, N, M, 2),
        (B, A+1, N, M)), and age (B, N, N) long: each receiver reads each sender's message of `age` steps ago,
        -1 for none (latency; sim.link.Inbox). relay_state (with aux): also a relay's r, what its psi made of the
        last round's messages (B, N, F) (zeros for other networks; relay_fields: its boundary inputs (B, N, 2, 4)
        and whether each is present (B, N, 2)), for training-only heads."""
        B, N, M = intr_mask.shape
        rho, a = self.perceive(own, intr, intr_mask)  # (B, N, 2F), (B, N, M, F)
        r = rho.new_zeros(B, N, self.feat)
        if hasattr(self, "tau_l"):  # relay_fields: the fields travel one hop per round
            msg = self.fields(own, rho, own.new_zeros(B, N, 1, 4), agent_mask.new_zeros(B, N, 1))
            for mask in rounds:
                ok = agent_mask.unsqueeze(1).expand(B, N, N) if mask is None else agent_mask.unsqueeze(1) & mask
                msg = self.fields(own, rho, msg.unsqueeze(1).expand(B, N, N, 4), ok)
            rho_t = rho
        elif not hasattr(self, "tau"):  # relay_items: psi's fixed bytes, exchanged round by round
            msg = farthest(own, own.new_zeros(B, N, 1, 3), agent_mask.new_zeros(B, N, 1)) / 255.0
            for mask in rounds:
                ok = agent_mask.unsqueeze(1).expand(B, N, N) if mask is None else agent_mask.unsqueeze(1) & mask
                msg = farthest(own, msg.unsqueeze(1).expand(B, N, N, 3), ok) / 255.0
            rho_t = rho
        elif hasattr(self, "sigma_r"):
            r = rho.new_zeros(B, N, self.feat)  # the first step: nothing heard before
            for mask in rounds:
                prev = quantize(self.message(torch.cat([rho, r], -1), own))  # (B, N, w)
                ok = agent_mask.unsqueeze(1).expand(B, N, N) if mask is None else agent_mask.unsqueeze(1) & mask
                r = self.relayed(own, prev.unsqueeze(1).expand(B, N, N, prev.shape[-1]), ok)
            rho_t = torch.cat([rho, r], -1)
        else:
            rho_t = rho
        if hasattr(self, "tau"):
            msg = quantize(self.message(rho_t, own))  # (B, N, w)
        recv = agent_mask.unsqueeze(1).expand(B, N, N)  # (B, receiver, sender): present senders
        if heard is not None:
            recv = recv & heard  # ... whose message arrived
        if stale is None:
            team = msg.unsqueeze(1).expand(B, N, N, msg.shape[-1])  # (B, receiver, sender, w)
        else:
            team, arrived = self.stale_team(msg, *stale)
            recv = recv & arrived
        err = own.new_zeros(B, N)
        if hasattr(self, "scan"):
            K = B * N
            logits = self.scan(own.reshape(K, 2), rho.reshape(K, -1), a.reshape(K, M, -1), intr.reshape(K, M, 2),
                               intr_mask.reshape(K, M), team.reshape(K, N, -1), recv.reshape(K, N)).reshape(B, N, 3)
            if self.width and not self.angle_byte:  # with angle_byte the bearing is exact
                err = 1 - (self.scan.decode(msg)[1] * own).sum(-1)
        else:
            s = rho.new_zeros(B, N, self.feat)
            if self.width and stale is None:
                s = torch.einsum("brs,bsf->brf", recv.to(rho.dtype), self.sigma(msg))  # sum_k sigma(msg_k)
            elif self.width:  # each receiver over the messages it reads, of their own ages
                s = (self.sigma(team) * recv.unsqueeze(-1).to(rho.dtype)).sum(2)
            logits = self.nu(torch.cat([rho, s], -1))
        if aux and relay_state:
            if hasattr(self, "tau_l"):  # relay_fields: what each agent's two boundary items read, for a head
                x, ok = self.scan.boundary_inputs(own.reshape(B * N, 2), team.reshape(B * N, N, -1),
                                                  recv.reshape(B * N, N))
                return logits, err, (x.reshape(B, N, 2, 4), ok.reshape(B, N, 2))
            return logits, err, r
        return (logits, err) if aux else logits

    @torch.jit.ignore
    def stale_team(self, msg, own, intr, intr_mask, age):
        """What each receiver reads under latency: msg (B, N, w) said now, the A + 1 latest states (now first:
        own (B, A+1, N, 2), intr (B, A+1, N, M, 2), intr_mask (B, A+1, N, M)) and age (B, N, N) ->
        team (B, receiver, sender, w), each sender's message of `age` steps ago, and arrived (B, N, N), age >= 0.
        psi runs only on the (state, age) pairs some receiver reads, so the cost follows the ages in use."""
        B, A1, N = own.shape[:3]
        arrived = age >= 0
        row = torch.arange(B).view(B, 1, 1) * A1 + age.clamp_min(0)  # (B, N, N) into the (B * (A+1)) states
        used = torch.unique(row[arrived & (age > 0)])  # past states some receiver reads
        table = msg.new_zeros(B * A1, N, msg.shape[-1])
        table = table.index_copy(0, torch.arange(B) * A1, msg)  # age 0: what is said now
        if used.numel():
            flat = lambda x: x.reshape((B * A1,) + x.shape[2:])[used]  # noqa: E731
            rho = self.perceive(flat(own), flat(intr), flat(intr_mask))[0]  # (P, N, 2F)
            table = table.index_copy(0, used, quantize(self.message(rho, flat(own))))
        sender = torch.arange(N).view(1, 1, N).expand(B, N, N)
        return table[row, sender], arrived  # (B, N, N, w)


def param_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
