"""The team network Phi_d of the paper (section IV), with per-agent psi and mu.

Per agent, four MLP modules (Leaky ReLU):
    rho   = [rho_d(own), sum_j rho_a(intr_j)]      perception, masked sum over seen intruders
    msg   = quantize(tau(rho))                     w values in [0, 1] on 256 levels (w bytes)
    s     = sum_k sigma(msg_k)                     decoder, over received messages (own included)
    logit = nu([rho, s])                           over actions {-1, 0, +1}
psi = tau . rho and mu = nu . [rho, sum sigma]. This is arch "deepsets", the paper's network.

arch "scan" keeps rho, tau and the message, but one sum cannot turn the set into a matching:
    (bearing_k, f_k) = sigma(msg_k)                  each message decodes to a point on the circle
    seq   = sort by bearing relative to the agent:   itself, its seen intruders, its heard teammates
    logit = nu([rho, biGRU(seq) at the agent's own place])
On the circle each intruder is beaten by the defenders in an arc around it, and maximum matching of
points to arcs is a sweep in angular order; a recurrence over that order can carry the sweep.
The scan is one of three cores: BiGRU (shipped; stride 2 takes neighbours in pairs, for half the steps),
Halves (one layer, cheaper) and MinGRU (no step loop), optionally after Context layers that mix
neighbours in bearing order.

The team network runs psi/mu for every agent at once; comm-dropout drops each received message
(not the agent's own) with probability p.

Shapes: B states, N agent slots, M intruder slots, w message width.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn as nn
from torch.nn.functional import softplus

ACTIONS = (-1, 0, 1)  # logit index -> action: clockwise, hold, counter-clockwise
LEVELS = 255  # 8 bits: message value v in [0, 1] travels as round(v * 255)


ARCHS = ("deepsets", "scan")
BEARINGS = ("learned", "exact")
SCAN_CORES = ("halves", "bigru", "mingru", "conv")


@dataclass
class Config:
    arch: str = "deepsets"
    width: int = 1  # message values per agent (0 = no communication)
    fov: int = 360
    hidden: int = 128  # hidden layer size of every module
    layers: int = 3  # layers per MLP
    feat: int = 128  # size of rho_d's and rho_a's outputs, and of sigma's
    body_frame: bool = True  # rho_a sees the intruder in the agent's frame (DESIGN.md section 5)
    msg_norm: bool = False  # batch-norm on the message pre-activation
    comm_dropout: float = 0.0
    scan_dim: int = 64  # scan: GRU state size per direction
    scan_layers: int = 1  # scan: stacked GRU layers
    scan_core: str = "halves"  # scan: "halves", "bigru", "mingru" or "conv" (see those classes)
    scan_context: int = 0  # scan: neighbour layers over the bearing order before the core (see Context)
    scan_stride: int = 1  # scan, bigru: items per recurrent step (2: neighbours in bearing order as one token)
    bearing: str = "learned"  # scan: "exact" fixes message byte 0 to the sender's angle (an oracle protocol)

    def to_dict(self) -> dict:
        return asdict(self)


def mlp(n_in: int, hidden: int, n_out: int, layers: int) -> nn.Sequential:
    dims = [n_in] + [hidden] * (layers - 1) + [n_out]
    mods: list[nn.Module] = []
    for i in range(layers):
        mods.append(nn.Linear(dims[i], dims[i + 1]))
        if i < layers - 1:
            mods.append(nn.LeakyReLU(0.01))
    return nn.Sequential(*mods)


def intruder_features(own: torch.Tensor, intr: torch.Tensor, body_frame: bool) -> torch.Tensor:
    """Per-intruder input of rho_a. own (..., 2), intr (..., M, 2) -> (..., M, F).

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


def rotate_into(own: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """Points (..., J, 2) in the frame where the agent at `own` (..., 2) sits on +x."""
    c, s = own[..., 0:1], own[..., 1:2]
    x, y = pts.unbind(-1)
    return torch.stack([c * x + s * y, c * y - s * x], -1)


def min_gru(k: torch.Tensor, v: torch.Tensor, on: torch.Tensor, heads: int) -> torch.Tensor:
    """Bidirectional minGRU (Feng et al. 2024, "Were RNNs all we needed?") over T, all steps at once.
    Forward h_t = (1 - z_t) h_(t-1) + z_t v_t with z_t = sigmoid(k_t), h_0 = 0, and the same backward.
    The gate depends on the input only, so h_t = sum_(s<=t) exp(A_t - A_s) z_s v_s with A the cumulative
    log(1 - z): one masked (T, T) matrix product per head. A gate is shared by the d / heads channels
    of a head (Mamba-2's scalar decay), which keeps that matrix small.
    k (K, T, 2 heads) gates, v (K, T, 2, d) inputs, on (K, T) present -> (K, T, 2d): forward, backward.
    An absent step keeps h exactly (z = 0)."""
    K, T = on.shape
    lk = -softplus(k) * on.unsqueeze(-1)  # log(1 - z), (K, T, 2H); 0 where absent
    zin = torch.sigmoid(k) * on.unsqueeze(-1)  # z, 0 where absent
    fw, bw = lk.chunk(2, -1)
    a = torch.cat([torch.cumsum(fw, 1), torch.cumsum(bw.flip(1), 1).flip(1)], -1).transpose(1, 2)  # (K, 2H, T)
    gap = a.unsqueeze(-1) - a.unsqueeze(-2)  # (K, 2H, t, s): log of the decay from s to t
    tri = torch.ones(T, T, dtype=torch.bool, device=k.device).tril()
    look = torch.cat([tri.expand(heads, T, T), tri.t().expand(heads, T, T)])  # forward sees s <= t
    w = torch.exp(gap.clamp(max=0.0)) * look  # (K, 2H, T, T); gap <= 0 where looked at
    x = zin.reshape(K, T, 2 * heads, 1) * v.reshape(K, T, 2 * heads, -1)
    x = x.transpose(1, 2).contiguous()  # (K, 2H, T, d/H)
    return torch.matmul(w, x).transpose(1, 2).reshape(K, T, -1)


def bearing_order(me: torch.Tensor, x: torch.Tensor, b: torch.Tensor, ok: torch.Tensor):
    """The agent (K, d) and its items x (K, I, d) at bearings b (K, I), present where ok, as one sequence in
    bearing order (absent items in front) -> seq (K, I + 1, d), present (K, I + 1, 1), order (K, I + 1) and
    the agent's place in it (K,)."""
    K = x.shape[0]
    seq = torch.cat([me.unsqueeze(1), x], 1)  # the agent is slot 0, at bearing 0
    key = torch.where(ok, b, torch.full_like(b, -10.0))
    order = torch.sort(torch.cat([key.new_zeros(K, 1), key], 1), 1)[1]  # (K, I + 1)
    on = torch.gather(torch.cat([ok.new_ones(K, 1), ok], 1), 1, order).unsqueeze(-1).to(x.dtype)
    seq = torch.gather(seq, 1, order.unsqueeze(-1).expand(-1, -1, seq.shape[-1])) * on
    return seq, on, order, torch.argmax((order == 0).to(torch.int32), 1)


class Halves(nn.Module):
    """The agent's place in the bearing order splits the circle into two halves, and a bidirectional
    recurrence read out at the agent is two sweeps that end there: one from the far side clockwise
    round to the agent, one counter-clockwise. Each half is scanned as its own sequence ending at the
    agent, so a call costs about L/2 recurrent steps instead of 2L, and both halves go through one GRU
    call, told apart by a learned offset. Absent items and those of the other half are zero and sorted
    to the front, and the GRU has no bias: from a zero state a zero input stays exactly zero."""

    def __init__(self, d: int, layers: int):
        super().__init__()
        self.sweep = nn.Parameter(0.1 * torch.randn(2, d))  # which sweep: from clockwise, from counter-clockwise
        self.gru = nn.GRU(d, d, num_layers=layers, bias=False, batch_first=True)

    def forward(self, me: torch.Tensor, x: torch.Tensor, b: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
        """me (K, d), items x (K, I, d) at bearings b (K, I), present where ok -> (K, 2d) at the agent."""
        K = x.shape[0]
        # Sweep 0 holds the items at bearing < 0 in increasing bearing; sweep 1 those at >= 0 in
        # decreasing bearing; each ends with the agent itself. Key -10 puts the rest in front.
        inh = torch.stack([ok & (b < 0), ok & (b >= 0)])  # (2, K, I)
        key = torch.where(inh, torch.stack([b, -b]), torch.full_like(inh, -10.0, dtype=b.dtype))
        key = torch.cat([key, key.new_ones(2, K, 1)], 2)  # the agent last: (2, K, I + 1)
        seq = torch.cat([x, me.unsqueeze(1)], 1)  # (K, I + 1, d)
        on = torch.cat([inh, inh.new_ones(2, K, 1)], 2).to(x.dtype)  # (2, K, I + 1)
        seq = (seq.unsqueeze(0) + self.sweep[:, None, None, :]) * on.unsqueeze(-1)  # (2, K, I + 1, d)
        T = int(on.sum(2).max())  # the longest sweep: the front beyond it is all zero
        order = torch.sort(key, 2)[1][:, :, -T:]  # (2, K, T)
        seq = torch.gather(seq, 2, order.unsqueeze(-1).expand(-1, -1, -1, seq.shape[-1]))
        h = self.gru(seq.reshape(2 * K, T, -1))[1][-1]  # (2K, d) the state on reaching the agent
        return torch.cat([h[:K], h[K:]], -1)


class BiGRU(nn.Module):
    """Stacked bidirectional GRUs over the whole bearing order, masked between layers, read out at the
    agent: every layer after the first sees each item's context on both sides (the shipped core, two
    layers). Its cost is the recurrent steps: about L per layer, against L/2 for Halves. With stride 2
    each step takes two neighbours in bearing order as one token, for half the steps."""

    def __init__(self, d: int, layers: int, stride: int = 1):
        super().__init__()
        self.stride = stride
        self.grus = nn.ModuleList([nn.GRU(d * stride if i == 0 else 2 * d, d, bias=False, batch_first=True,
                                          bidirectional=True) for i in range(layers)])
        self.train()  # sets self.steps

    def train(self, mode: bool = True) -> BiGRU:
        """eval() also lays the weights out for the inference loop: once here, not at every call (and again
        at the next eval(), after training has changed them)."""
        super().train(mode)
        # Per layer, the weights as gru_steps takes them; in training none (typed, so TorchScript can
        # compile a module in either mode).
        self.steps = torch.jit.Attribute([], list[list[torch.Tensor]]) if mode else [gru_weights(g) for g in self.grus]
        return self

    def forward(self, me: torch.Tensor, x: torch.Tensor, b: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
        h, on, _, at = bearing_order(me, x, b, ok)
        if self.stride == 2:
            h, on, at = pair_up(h, on, at)
        K = x.shape[0]
        if self.training or K > 64 or len(self.steps) == 0:
            for gru in self.grus:
                h = gru(h)[0] * on  # (K, I + 1, 2d); zero where absent, so the next layer ignores those slots
            return h[torch.arange(K, device=x.device), at]
        # Inference for a few agents (a robot, a container), the same numbers for less time: both directions
        # in one step loop, and in the last layer only the steps that lead to the agent (each direction
        # stops there). At small batches the count of operations is the cost; at large ones, nn.GRU wins.
        for i in range(len(self.steps) - 1):
            wi, wh_rz, wh_n = self.steps[i]
            hs = gru_steps(torch.stack([h, torch.flip(h, [1])]), wi, wh_rz, wh_n)  # (2, K, T, d)
            h = torch.cat([hs[0], torch.flip(hs[1], [1])], -1) * on
        T = h.shape[1]
        L = int(torch.maximum(at + 1, T - at).max())  # the longer way to the agent
        j = torch.arange(L, device=x.device).unsqueeze(0)
        idx = torch.stack([at.unsqueeze(1) - (L - 1) + j, at.unsqueeze(1) + (L - 1) - j])  # (2, K, L)
        valid = ((idx >= 0) & (idx < T)).unsqueeze(-1).to(h.dtype)
        seqs = torch.gather(h.unsqueeze(0).expand(2, -1, -1, -1), 2,
                            idx.clamp(0, T - 1).unsqueeze(-1).expand(-1, -1, -1, h.shape[-1])) * valid
        wi, wh_rz, wh_n = self.steps[-1]
        hs = gru_steps(seqs, wi, wh_rz, wh_n, every=False)  # each way ends at the agent; zeros in front stay zero
        return torch.cat([hs[0], hs[1]], -1)


def pair_up(h: torch.Tensor, on: torch.Tensor, at: torch.Tensor):
    """Neighbours in bearing order as one token: h (K, T, d), present (K, T, 1), the agent's place (K,) ->
    (K, ceil(T / 2), 2d), (K, ceil(T / 2), 1), the place of the agent's token. Absent items are in front,
    so an odd T takes one more absent slot there."""
    K, T, d = h.shape
    pad = T % 2
    if pad:
        h = torch.cat([h.new_zeros(K, 1, d), h], 1)
        on = torch.cat([on.new_zeros(K, 1, 1), on], 1)
    at = torch.div(at + pad, 2, rounding_mode="floor")
    return h.reshape(K, -1, 2 * d), on.reshape(K, -1, 2).amax(-1, keepdim=True), at


def gru_weights(gru: nn.GRU) -> list[torch.Tensor]:
    """A bias-free bidirectional nn.GRU layer's weights (gates r, z, n) as gru_steps takes them: input
    (2, in, 3d), recurrent r and z (2, d, 2d), recurrent n (2, d, d); direction 0 forward, 1 backward."""
    d = gru.hidden_size
    wi = torch.stack([gru.weight_ih_l0, gru.weight_ih_l0_reverse]).detach()  # (2, 3d, in)
    wh = torch.stack([gru.weight_hh_l0, gru.weight_hh_l0_reverse]).detach()  # (2, 3d, d)
    return [wi.transpose(1, 2).contiguous(), wh[:, : 2 * d].transpose(1, 2).contiguous(),
            wh[:, 2 * d:].transpose(1, 2).contiguous()]


def gru_steps(xs: torch.Tensor, wi: torch.Tensor, wh_rz: torch.Tensor, wh_n: torch.Tensor,
              every: bool = True) -> torch.Tensor:
    """Two bias-free GRUs, as nn.GRU computes them, stepped together: xs (2, K, T, in) and the weights of
    gru_weights -> every state (2, K, T, d), from a zero start, or (every=False) the last (2, K, d)."""
    _, K, T, i = xs.shape
    d = wh_n.shape[2]
    gi = torch.bmm(xs.reshape(2, K * T, i), wi).reshape(2, K, T, 3 * d)  # all input terms at once
    gi_rz, gi_n = gi[..., : 2 * d].unbind(2), gi[..., 2 * d:].unbind(2)  # per step, sliced once, not T times
    h = xs.new_zeros(2, K, d)
    out: list[torch.Tensor] = []
    for t in range(T):  # few ops per step: at small batches their count is the cost
        rz = torch.sigmoid(torch.baddbmm(gi_rz[t], h, wh_rz))  # (2, K, 2d): gates r, z
        n = torch.tanh(torch.addcmul(gi_n[t], rz[..., :d], torch.bmm(h, wh_n)))
        h = torch.lerp(n, h, rz[..., d:])  # (1 - z) n + z h
        if every:
            out.append(h)
    return torch.stack(out, 2) if every else h


class MinLayer(nn.Module):
    """One bidirectional minGRU layer with a residual per-item MLP: (K, T, d) -> (K, T, d), (K, T, 2d)."""

    def __init__(self, d: int, heads: int):
        super().__init__()
        self.heads = heads
        self.gates = nn.Linear(d, 2 * heads)  # forward and backward, one gate per head
        self.values = nn.Linear(d, 2 * d)
        self.mix = mlp(3 * d, 2 * d, d, 2)

    def forward(self, h: torch.Tensor, on: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        K, T, d = h.shape
        both = min_gru(self.gates(h), self.values(h).reshape(K, T, 2, d), on, self.heads)  # (K, T, 2d)
        return (h + self.mix(torch.cat([h, both], -1))) * on.unsqueeze(-1), both


class MinGRU(nn.Module):
    """Stacked bidirectional minGRU layers over the whole bearing order, read out at the agent: the
    context on both sides as in BiGRU, but each layer is a few tensor ops whatever the length."""

    def __init__(self, d: int, layers: int, heads: int = 8):
        super().__init__()
        self.layers = nn.ModuleList([MinLayer(d, heads) for _ in range(layers)])

    def forward(self, me: torch.Tensor, x: torch.Tensor, b: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
        h, on, _, at = bearing_order(me, x, b, ok)
        on = on.squeeze(-1)
        both = h.new_zeros(h.shape[0], h.shape[1], 2 * h.shape[2])
        for layer in self.layers:
            h, both = layer(h, on)
        return both[torch.arange(x.shape[0], device=x.device), at]


class Context(nn.Module):
    """Residual layers over the circular bearing order, each item mixed with its neighbours at +-1, +-2,
    +-4 .. places: two-sided context before the core's sweeps, at a few tensor ops per layer (a recurrence
    would cost a step per item). Absent items stay zero and are never anyone's neighbour."""

    def __init__(self, d: int, layers: int):
        super().__init__()
        self.mix = nn.ModuleList([mlp(3 * d, 2 * d, d, 2) for _ in range(layers)])

    def forward(self, me: torch.Tensor, x: torch.Tensor, b: torch.Tensor, ok: torch.Tensor):
        """me (K, d), x (K, I, d), b, ok (K, I) -> me, x with context, in their own order."""
        h, on, order, _ = bearing_order(me, x, b, ok)  # (K, T, d), present items are the last n of T
        d = h.shape[2]
        back = torch.gather(self.mixed(h, on), 1, torch.argsort(order, 1).unsqueeze(-1).expand(-1, -1, d))
        return back[:, 0], back[:, 1:]  # in the original order

    def mixed(self, h: torch.Tensor, on: torch.Tensor) -> torch.Tensor:
        """h (K, T, d) in bearing order, present (K, T, 1) where the present items are the last of T ->
        h with each layer's neighbours mixed in, the same order."""
        K, T, d = h.shape
        n = on.sum(1, keepdim=True).long()  # (K, 1, 1) present, the agent included
        first = T - n
        rel = (torch.arange(T, device=h.device).view(1, T, 1) - first).clamp_min(0)  # place among the present
        hops = 2 ** torch.arange(len(self.mix), device=h.device)  # layer l mixes in the items at +-2^l places
        offs = torch.stack([-hops, hops], 1).view(1, 1, -1)  # (1, 1, 2L): per layer back, then ahead
        # Every layer's neighbours, found once: (L, K, 2T, d), the T behind, then the T ahead.
        idx = (first + (rel + offs) % n).view(K, T, -1, 2).permute(2, 0, 3, 1).reshape(-1, K, 2 * T, 1)
        idx = idx.expand(-1, -1, -1, d)
        for i, mix in enumerate(self.mix):
            g = torch.gather(h, 1, idx[i])  # (K, 2T, d)
            h = (h + mix(torch.cat([g[:, :T], h, g[:, T:]], -1))) * on
        return h


class Conv(nn.Module):
    """Only neighbour layers (Context's, at +-1, +-2, +-4 .. places; five reach 31 places each side),
    read out at the agent beside the mean over the present items: a dilated circular convolution over
    the bearing order, a few tensor ops per layer and no step loop."""

    def __init__(self, d: int, layers: int):
        super().__init__()
        self.context = Context(d, layers)

    def forward(self, me: torch.Tensor, x: torch.Tensor, b: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
        h, on, _, at = bearing_order(me, x, b, ok)
        h = self.context.mixed(h, on)  # (K, T, d)
        mean = h.sum(1) / on.sum(1)  # (K, d); zero where absent
        return torch.cat([h[torch.arange(h.shape[0], device=h.device), at], mean], -1)  # (K, 2d)


class Scan(nn.Module):
    """sigma and nu of arch "scan", for K agents at once; scriptable, so training and export share it.
    The core (Halves, BiGRU, MinGRU or Conv) scans the items in bearing order and reads out at the agent."""

    def __init__(self, cfg: Config):
        super().__init__()
        H, F, L, d = cfg.hidden, cfg.feat, cfg.layers, cfg.scan_dim
        self.width, self.exact = cfg.width, cfg.bearing == "exact"
        self.sigma = mlp(max(cfg.width, 1), H, F + 2, L)  # -> (features, bearing as a 2-vector)
        self.self_in = nn.Linear(2 * F, d)
        self.intr_in = nn.Linear(F + 2, d)
        self.mate_in = nn.Linear(F + 2, d)
        self.context = Context(d, cfg.scan_context)
        if cfg.scan_core == "bigru":
            self.core = BiGRU(d, cfg.scan_layers, cfg.scan_stride)
        else:
            self.core = {"halves": Halves, "mingru": MinGRU, "conv": Conv}[cfg.scan_core](d, cfg.scan_layers)
        self.nu = mlp(2 * F + 2 * d, H, 3, L)

    def decode(self, vals: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """sigma: message values (..., w) -> features (..., F), bearing unit vector (..., 2)."""
        out = self.sigma(vals)
        if self.exact:
            ang = vals[..., 0] * (2 * math.pi)
            u = torch.stack([torch.cos(ang), torch.sin(ang)], -1)
        else:
            u = out[..., -2:] / (out[..., -2:].norm(2, -1, True) + 1e-6)
        return out[..., :-2], u

    def forward(self, own: torch.Tensor, rho: torch.Tensor, a: torch.Tensor, intr: torch.Tensor,
                intr_mask: torch.Tensor, vals: torch.Tensor, msg_mask: torch.Tensor) -> torch.Tensor:
        """own (K, 2), rho (K, 2F), a = rho_a per intruder (K, M, F), intr (K, M, 2), intr_mask (K, M),
        vals (K, J, w) message values, msg_mask (K, J) -> logits (K, 3)."""
        ri = rotate_into(own, intr)  # (K, M, 2) the agent on +x
        items = [self.intr_in(torch.cat([a, ri / ri.norm(2, -1, True).clamp_min(1e-6)], -1))]  # (K, M, d)
        bear = [torch.atan2(ri[..., 1], ri[..., 0])]  # (K, M) bearing relative to the agent, (-pi, pi]
        valid = [intr_mask]
        if self.width > 0:
            f, u = self.decode(vals)  # (K, J, F), (K, J, 2)
            ru = rotate_into(own, u)
            items.append(self.mate_in(torch.cat([f, ru], -1)))
            bear.append(torch.atan2(ru[..., 1], ru[..., 0]))
            valid.append(msg_mask)
        x, b, ok = torch.cat(items, 1), torch.cat(bear, 1), torch.cat(valid, 1)  # (K, I, d), (K, I), (K, I)
        me = self.self_in(rho)
        if len(self.context.mix) > 0:
            me, x = self.context(me, x, b, ok)
        return self.nu(torch.cat([rho, self.core(me, x, b, ok)], -1))


class TeamNet(nn.Module):
    def __init__(self, cfg: Config):
        super().__init__()
        if not 0 <= cfg.width <= 7:
            raise ValueError(f"width must be in 0..7, got {cfg.width}")
        if cfg.arch not in ARCHS:
            raise ValueError(f"arch must be one of {', '.join(ARCHS)}, got {cfg.arch!r}")
        if cfg.bearing not in BEARINGS:
            raise ValueError(f"bearing must be one of {', '.join(BEARINGS)}, got {cfg.bearing!r}")
        if cfg.scan_core not in SCAN_CORES:
            raise ValueError(f"scan_core must be one of {', '.join(SCAN_CORES)}, got {cfg.scan_core!r}")
        if cfg.scan_stride not in (1, 2) or (cfg.scan_stride == 2 and cfg.scan_core != "bigru"):
            raise ValueError(f"scan_stride must be 1 or 2 (2 with scan_core 'bigru'), got {cfg.scan_stride}")
        if cfg.bearing == "exact" and (cfg.arch != "scan" or cfg.width < 1):
            raise ValueError("bearing 'exact' needs arch 'scan' and width >= 1")
        self.cfg = cfg
        H, F, L = cfg.hidden, cfg.feat, cfg.layers
        self.rho_d = mlp(2, H, F, L)
        self.rho_a = mlp(6 if cfg.body_frame else 2, H, F, L)
        w = max(cfg.width, 1)  # width 0 keeps dummy modules so export code has one shape
        self.tau = mlp(2 * F, H, w, L)
        self.msg_bn = nn.BatchNorm1d(w) if cfg.msg_norm else nn.Identity()
        if cfg.arch == "scan":
            self.scan = Scan(cfg)  # holds sigma and nu
        else:
            self.sigma = mlp(w, H, F, L)
            self.nu = mlp(3 * F, H, 3, L)

    def perceive(self, own, intr, intr_mask, per_intruder: bool = False):
        """rho: own (..., 2), intr (..., M, 2), intr_mask (..., M) -> (..., 2F) [and rho_a (..., M, F)]."""
        feats = self.rho_a(intruder_features(own, intr, self.cfg.body_frame))  # (..., M, F)
        feats = feats * intr_mask.unsqueeze(-1).to(feats.dtype)
        rho = torch.cat([self.rho_d(own), feats.sum(-2)], -1)
        return (rho, feats) if per_intruder else rho

    def encode(self, rho: torch.Tensor, own: torch.Tensor | None = None) -> torch.Tensor:
        """tau + quantization: (..., 2F) -> message values on the 256-level grid (..., w).
        With bearing "exact", value 0 is the sender's own angle / 2 pi instead (needs `own`)."""
        z = self.tau(rho)
        if self.cfg.msg_norm:
            shape = z.shape
            z = self.msg_bn(z.reshape(-1, shape[-1])).reshape(shape)
        v = torch.sigmoid(z)
        if self.cfg.bearing == "exact":
            ang = (torch.atan2(own[..., 1], own[..., 0]) / (2 * math.pi)) % 1.0
            v = torch.cat([ang.unsqueeze(-1), v[..., 1:]], -1)
        return quantize(v)[..., : self.cfg.width]

    def forward(self, own, intr, intr_mask, agent_mask, comm_dropout: float = 0.0, aux: bool = False):
        """Team forward. own (B, N, 2), intr (B, N, M, 2), masks (B, N, M), (B, N) -> logits (B, N, 3).
        aux (scan): also return each sender's decoded-bearing error 1 - cos(decoded - true), (B, N)."""
        B, N = agent_mask.shape
        rho, a = self.perceive(own, intr, intr_mask, per_intruder=True)  # (B, N, 2F), (B, N, M, F)
        msg = self.encode(rho, own)  # (B, N, w)
        eye = torch.eye(N, dtype=torch.bool, device=own.device).unsqueeze(0)
        recv = agent_mask.unsqueeze(1).expand(B, N, N)  # (B, receiver, sender)
        if comm_dropout > 0:
            recv = recv & (eye | (torch.rand(B, N, N, device=own.device) >= comm_dropout))
        if self.cfg.arch == "scan":
            K, M = B * N, intr.shape[-2]
            team = msg.unsqueeze(1).expand(B, N, N, msg.shape[-1]).reshape(K, N, -1)  # (K, N_send, w)
            logits = self.scan(own.reshape(K, 2), rho.reshape(K, -1), a.reshape(K, M, -1), intr.reshape(K, M, 2),
                               intr_mask.reshape(K, M), team, recv.reshape(K, N)).reshape(B, N, 3)
            if not aux:
                return logits
            err = (1 - (self.scan.decode(msg)[1] * own).sum(-1)) if self.cfg.width else own.new_zeros(B, N)
            return logits, err
        if self.cfg.width == 0:
            heard = rho.new_zeros(B, N, self.cfg.feat)
        else:
            sig = self.sigma(msg)  # (B, N_send, F)
            heard = torch.einsum("brs,bsf->brf", recv.to(sig.dtype), sig)
        logits = self.nu(torch.cat([rho, heard], -1))
        return (logits, own.new_zeros(B, N)) if aux else logits


def param_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
