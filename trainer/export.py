"""Shatter the team network into per-agent TorchScript `psi.pt` and `mu.pt` (docs/design.md section 5).

    psi.forward(own f32 (K,2), intr f32 (K,M,2), intr_mask bool (K,M)) -> uint8 (K,w)
    relay:  psi.forward(own, intr, intr_mask, msgs uint8 (K,J,w), msg_mask bool (K,J)) -> uint8 (K,w)
            msgs: what the agent heard the step before, its own included (none at a game's first step)
    mu.forward(own, intr, intr_mask, msgs uint8 (K,J,w), msg_mask bool (K,J)) -> int64 (K,)
`msgs` holds every message the agent received this step, its own included. Both run the team network's
own code (TeamNet.psi, TeamNet.mu) on its own modules; mu steps the scan's GRU by hand for a few agents
(FewGRU), the same numbers in less time. The scripted files carry their own code, so loading them needs
torch alone (see agentnet's loader). load_shipped() rebuilds the team network from such a folder.

Beside them, policy.pt2 holds the same psi and mu as torch.export programs (export_programs), which
agentnet.compiled compiles with AOTInductor for the machine it runs on. A program has fixed shapes but for
the agents per call K: psi takes any number of intruders and messages; the scan's mu loops over its items, so
it is exported once per bucket of S intruder and S message slots (BUCKETS), each slot beyond the call's
masked, and steps its GRU over every slot (FixedGRU): zero items leave a bias-free GRU's state at exactly zero.
"""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path

import torch
import torch.nn as nn

from agentnet.manifest import build
from trainer.model import BiGRU, Config, TeamNet, bearing_order

FEW = 64  # agents per call up to which FewGRU steps by hand; above, nn.GRU is faster
BUCKETS = (9, 15, 30)  # policy.pt2's scan mu programs: up to S intruders seen and S messages heard (team sizes)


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


class FewGRU(nn.Module):
    """BiGRU for inference (frozen weights): nn.GRU for many agents; for a few (a robot, a container) both
    directions in one hand-written step loop, and in the last layer only the steps that lead to the agent
    (each direction stops there). At small batches the count of operations is the cost. The same numbers."""

    def __init__(self, core: BiGRU):
        super().__init__()
        self.grus = core.grus  # the same modules, so the state_dict keeps BiGRU's names
        self.steps = [gru_weights(g) for g in core.grus]  # per layer, the weights laid out once
        self.few = FEW

    def forward(self, me: torch.Tensor, x: torch.Tensor, b: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
        h, on, at = bearing_order(me, x, b, ok)  # (K, T, d), (K, T, 1), (K,)
        K = x.shape[0]
        if K > self.few:
            for gru in self.grus:
                h = gru(h)[0] * on
            return h[torch.arange(K, device=x.device), at]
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


class FixedGRU(nn.Module):
    """BiGRU for torch.export: both layers over every slot (a loop of fixed length, which export unrolls), the
    three recurrent gates in one matrix product a step, and the last layer read at the agent. The padded
    slots are zeros in front of the bearing order, where they leave every state at zero."""

    def __init__(self, core: BiGRU):
        super().__init__()
        self.grus = core.grus
        self.steps = [fused_weights(g) for g in core.grus]

    def forward(self, me: torch.Tensor, x: torch.Tensor, b: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
        h, on, at = bearing_order(me, x, b, ok)  # (K, T, d), (K, T, 1), (K,)
        for wi, wh in self.steps[:-1]:
            hs = fused_steps(torch.stack([h, torch.flip(h, [1])]), wi, wh)  # (2, K, T, d)
            h = torch.cat([hs[0], torch.flip(hs[1], [1])], -1) * on
        T = h.shape[1]
        j = torch.arange(T, device=x.device).unsqueeze(0)
        idx = torch.stack([at.unsqueeze(1) - (T - 1) + j, at.unsqueeze(1) + (T - 1) - j])  # (2, K, T): to the agent
        valid = ((idx >= 0) & (idx < T)).unsqueeze(-1).to(h.dtype)
        seqs = torch.gather(h.unsqueeze(0).expand(2, -1, -1, -1), 2,
                            idx.clamp(0, T - 1).unsqueeze(-1).expand(-1, -1, -1, h.shape[-1])) * valid
        hs = fused_steps(seqs, *self.steps[-1], every=False)  # (2, K, d)
        return torch.cat([hs[0], hs[1]], -1)


def fused_weights(gru: nn.GRU) -> list[torch.Tensor]:
    """A bias-free bidirectional layer's weights for fused_steps: input (2, in, 3d), recurrent (2, d, 3d)."""
    wi = torch.stack([gru.weight_ih_l0, gru.weight_ih_l0_reverse]).detach()  # (2, 3d, in)
    wh = torch.stack([gru.weight_hh_l0, gru.weight_hh_l0_reverse]).detach()  # (2, 3d, d)
    return [wi.transpose(1, 2).contiguous(), wh.transpose(1, 2).contiguous()]


def fused_steps(xs: torch.Tensor, wi: torch.Tensor, wh: torch.Tensor, every: bool = True) -> torch.Tensor:
    """gru_steps with one recurrent product a step (nn.GRU's own form: r gates W_hn h): xs (2, K, T, in) ->
    every state (2, K, T, d), or (every=False) the last (2, K, d)."""
    _, K, T, i = xs.shape
    d = wh.shape[1]
    gi = torch.bmm(xs.reshape(2, K * T, i), wi).reshape(2, K, T, 3 * d)
    h = xs.new_zeros(2, K, d)
    out: list[torch.Tensor] = []
    for t in range(T):
        gh = torch.bmm(h, wh)  # (2, K, 3d)
        g = gi[:, :, t]
        rz = torch.sigmoid(g[..., : 2 * d] + gh[..., : 2 * d])
        n = torch.tanh(g[..., 2 * d:] + rz[..., :d] * gh[..., 2 * d:])
        h = torch.lerp(n, h, rz[..., d:])
        if every:
            out.append(h)
    return torch.stack(out, 2) if every else h


def part(mod: nn.Module, drop: tuple[str, ...] = (), **swap: nn.Module) -> nn.Module:
    """A shallow copy of `mod` (the same tensors) without the children `drop` and with `swap`'s in place
    of theirs: psi.pt and mu.pt each hold only what they run."""
    out = copy.copy(mod)
    out._modules = {k: swap.get(k, m) for k, m in mod._modules.items() if k not in drop}
    return out


class Psi(nn.Module):
    """psi = tau . rho, one agent per row: TeamNet.psi on rho_d, rho_a and tau."""

    def __init__(self, net: TeamNet):
        super().__init__()
        self.net = part(net, drop=("scan", "sigma", "nu"))
        self.width = max(net.width, 1)

    def forward(self, own: torch.Tensor, intr: torch.Tensor, intr_mask: torch.Tensor) -> torch.Tensor:
        none = own.new_zeros(own.shape[0], 0, self.width)  # a non-relay psi reads no messages
        return self.net.psi(own, intr, intr_mask, none, torch.zeros(own.shape[0], 0, dtype=torch.bool))


class RelayPsi(nn.Module):
    """A relay's psi: TeamNet.psi on rho_d, rho_a, sigma_r and tau, and the messages the agent heard the
    step before (bytes, its own included)."""

    def __init__(self, net: TeamNet):
        super().__init__()
        self.net = part(net, drop=("scan", "sigma", "nu"))

    def forward(self, own: torch.Tensor, intr: torch.Tensor, intr_mask: torch.Tensor,
                msgs: torch.Tensor, msg_mask: torch.Tensor) -> torch.Tensor:
        return self.net.psi(own, intr, intr_mask, msgs.float() / 255.0, msg_mask)  # LEVELS


def psi_of(net: TeamNet) -> nn.Module:
    return RelayPsi(net) if net.cfg.relay else Psi(net)


class Mu(nn.Module):
    """mu, one agent per row: TeamNet.mu, with the scan's core as FewGRU. Messages arrive as bytes."""

    def __init__(self, net: TeamNet):
        super().__init__()
        few = {"scan": part(net.scan, core=FewGRU(net.scan.core))} if hasattr(net, "scan") else {}
        self.net = part(net, drop=("tau", "sigma_r"), **few)

    def forward(self, own: torch.Tensor, intr: torch.Tensor, intr_mask: torch.Tensor,
                msgs: torch.Tensor, msg_mask: torch.Tensor) -> torch.Tensor:
        return torch.argmax(self.logits(own, intr, intr_mask, msgs, msg_mask), -1) - 1

    def logits(self, own: torch.Tensor, intr: torch.Tensor, intr_mask: torch.Tensor,
               msgs: torch.Tensor, msg_mask: torch.Tensor) -> torch.Tensor:
        return self.net.mu(own, intr, intr_mask, msgs.float() / 255.0, msg_mask)  # LEVELS


class ExportMu(Mu):
    """mu for torch.export: TeamNet.mu with the scan's core as FixedGRU."""

    def __init__(self, net: TeamNet):
        nn.Module.__init__(self)
        fixed = {"scan": part(net.scan, core=FixedGRU(net.scan.core))} if hasattr(net, "scan") else {}
        self.net = part(net, drop=("tau", "sigma_r"), **fixed)


def _example(net: TeamNet, S: int) -> tuple[torch.Tensor, ...]:
    """psi/mu inputs of 2 agents with S intruder and S message slots (2, not 1: export would fix a size of 1)."""
    w = max(net.width, 1)
    J = S if net.width else 1  # a width-0 mu reads one empty message per agent
    return (torch.tensor([[1.0, 0.0], [0.0, 1.0]]), torch.zeros(2, S, 2), torch.ones(2, S, dtype=torch.bool),
            torch.zeros(2, J, w if net.width else 0, dtype=torch.uint8), torch.ones(2, J, dtype=torch.bool))


def export_programs(net: TeamNet, out: Path, buckets: tuple[int, ...] = BUCKETS) -> dict:
    """Write policy.pt2: psi and mu as torch.export programs (the scan's mu once per bucket, "mu_9", ...;
    Deep-Sets' as "mu"). Returns the manifest's "programs" entry. `net` is frozen (export_model's copy)."""
    from torch.export import Dim
    from torch.export.pt2_archive._package import package_pt2

    K, M = Dim("K", min=1, max=1 << 16), Dim("M", min=1, max=4096)
    dyn = [{0: K}, {0: K, 1: M}, {0: K, 1: M}]
    J = {0: K, 1: Dim("J", min=1, max=4096)} if net.width else {0: K}
    psi_dyn = dyn + [J, J] if net.cfg.relay else dyn
    ex = _example(net, 2)
    programs = {"psi": torch.export.export(psi_of(net), ex[: len(psi_dyn)], dynamic_shapes=psi_dyn, strict=False)}
    if hasattr(net, "scan"):  # a loop over the items: one program per bucket
        for S in buckets:
            programs[f"mu_{S}"] = torch.export.export(ExportMu(net), _example(net, S), strict=False,
                                                      dynamic_shapes=[{0: K}] * 5)
        mu = {"buckets": sorted(buckets)}
    else:
        programs["mu"] = torch.export.export(ExportMu(net), ex, dynamic_shapes=dyn + [J, J], strict=False)
        mu = {"buckets": None}
    for ep in programs.values():  # where each node came from in this code: a third of the file, of no use to a reader
        for node in ep.graph.nodes:
            for k in ("stack_trace", "nn_module_stack", "source_fn_stack", "from_node", "torch_fn"):
                node.meta.pop(k, None)
    package_pt2(out / "policy.pt2", exported_programs=programs)
    return {"file": "policy.pt2", "torch": torch.__version__, "psi": "psi", "mu": mu}


def export_model(net: TeamNet, out: str | Path, extra: dict | None = None,
                 programs: bool | None = None, buckets: tuple[int, ...] = BUCKETS) -> Path:
    """Write psi.pt, mu.pt, policy.pt2 and manifest.json into `out`. `extra` lands in the manifest (training
    command, seed, evaluation figures). `programs`: whether to write policy.pt2 (None: unless the environment
    sets AGENTNET_EXPORT_PROGRAMS=0)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    net = copy.deepcopy(net).cpu().eval()
    for p in net.parameters():
        p.requires_grad_(False)
    torch.jit.script(psi_of(net)).save(str(out / "psi.pt"))
    torch.jit.script(Mu(net)).save(str(out / "mu.pt"))
    extra = dict(extra or {})
    if programs is None:  # the test suite sets it off: 20-30 s of export per model it trains
        programs = os.environ.get("AGENTNET_EXPORT_PROGRAMS", "1") != "0"
    if programs:
        extra["programs"] = export_programs(net, out, buckets)
    else:
        (out / "policy.pt2").unlink(missing_ok=True)
    cfg: Config = net.cfg
    manifest = build(cfg.arch, cfg.width, cfg.fov, cfg.comm_dropout, cfg.relay, cfg.to_dict(), extra)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return out


def add_programs(folder: str | Path, buckets: tuple[int, ...] = BUCKETS) -> dict:
    """Write policy.pt2 into an exported folder, from the weights in its psi.pt and mu.pt, and list it in its
    manifest; psi.pt, mu.pt and the manifest's other fields stay as they are. Returns the "programs" entry."""
    folder = Path(folder)
    net = load_shipped(folder)
    for p in net.parameters():
        p.requires_grad_(False)
    entry = export_programs(net, folder, buckets)
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["programs"] = entry
    tmp = folder / "manifest.json.tmp"
    tmp.write_text(json.dumps(manifest, indent=2) + "\n")
    tmp.replace(folder / "manifest.json")
    return entry


def load_shipped(folder: str | Path) -> TeamNet:
    """The team network of an exported folder, rebuilt from its manifest's "network" settings and the
    weights inside its psi.pt and mu.pt (any export so far: a parameter is found by its name's ending,
    whatever wrapper the export put around it)."""
    folder = Path(folder)
    manifest = json.loads((folder / "manifest.json").read_text())
    net = TeamNet(Config.from_dict(manifest["network"]))
    scripted: dict[str, torch.Tensor] = {}
    for f in ("psi.pt", "mu.pt"):
        scripted.update(torch.jit.load(str(folder / f), map_location="cpu").state_dict())
    state = {}
    for name in net.state_dict():
        found = {k: v for k, v in scripted.items() if k == name or k.endswith("." + name)}
        if not found:
            raise ValueError(f"{folder}: no weights for {name} in psi.pt or mu.pt")
        first = next(iter(found.values()))
        if any(not torch.equal(v, first) for v in found.values()):
            raise ValueError(f"{folder}: psi.pt and mu.pt hold different weights for {name}")
        state[name] = first
    net.load_state_dict(state)
    return net.eval()


def same_actions(a: str | Path, b: str | Path, n: int = 9, games: int = 64) -> bool:
    """Whether two model folders give the same bytes (psi) and actions (mu), torch.equal, on the same
    observations of n vs n games (every agent hears every teammate): all games in one call, and one game
    per call (a call for a few agents, a robot or a container, takes FewGRU's path)."""
    import numpy as np

    from agentnet.model import load_model
    from sim.game import initial_states
    from sim.observe import observe

    ma, mb = load_model(a), load_model(b)
    s = initial_states(n, 4242, np.arange(games))
    o = observe(s.phi, s.d_alive, s.p, s.i_alive, ma.manifest["fov"])
    K = games * n
    own = torch.from_numpy(o.own.astype(np.float32)).reshape(K, 2)
    intr = torch.from_numpy(o.intr.astype(np.float32)).reshape(K, n, 2)
    seen = torch.from_numpy(o.intr_mask).reshape(K, n)
    msg = ma.psi(own, intr, seen)
    if not torch.equal(msg, mb.psi(own, intr, seen)):
        return False
    team = msg.reshape(games, 1, n, -1).expand(games, n, n, msg.shape[-1]).reshape(K, n, -1).contiguous()
    heard = torch.ones(K, n, dtype=torch.bool)
    if not torch.equal(ma.mu(own, intr, seen, team, heard), mb.mu(own, intr, seen, team, heard)):
        return False
    for g in range(0, K, n):
        args = own[g:g + n], intr[g:g + n], seen[g:g + n]
        got = team[g:g + n], heard[g:g + n]
        if not (torch.equal(ma.psi(*args), mb.psi(*args)) and torch.equal(ma.mu(*args, *got), mb.mu(*args, *got))):
            return False
    return True
