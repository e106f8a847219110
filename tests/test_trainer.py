"""Trainer: invariances, message size, export round-trip, paired evaluation, model-folder errors."""

import json
import shutil

import numpy as np
import pytest
import torch

from agentnet.model import ModelError, load_model
from sim.game import initial_states
from sim.observe import observe
from trainer.data import label, random_states
from trainer.evaluate import evaluate, parse_sizes, team_policy
from trainer.export import Psi, export_model, make_mu
from trainer.model import BiGRU, Config, TeamNet, bearing_order, pair_up
from trainer.train import TrainConfig, train

TINY = dict(hidden=12, feat=12, layers=2)
SCAN = dict(arch="scan", scan_dim=8)
ARCHS = {"deepsets": {}, "scan": SCAN, "scan-2layer": dict(SCAN, scan_layers=2),
         "scan-exact": dict(SCAN, bearing="exact"), "scan-bigru": dict(SCAN, scan_core="bigru", scan_layers=2),
         "scan-bigru-stride2": dict(SCAN, scan_core="bigru", scan_layers=2, scan_stride=2),
         "scan-mingru": dict(SCAN, scan_core="mingru", scan_layers=2), "scan-context": dict(SCAN, scan_context=2),
         "scan-conv": dict(SCAN, scan_core="conv", scan_layers=3)}


def batch(fov=180, B=16, N=5, M=4, seed=0):
    return label(*random_states(np.random.default_rng(seed), B, N, M), fov)


@pytest.fixture(scope="module", params=list(ARCHS))
def net(request):
    torch.manual_seed(0)
    return TeamNet(Config(width=3, **TINY, **ARCHS[request.param])).eval()


def test_psi_invariant_to_intruder_order(net):
    b = batch()
    own, intr, seen = b.own[:, 0], b.intr[:, 0], b.intr_mask[:, 0]
    perm = torch.randperm(intr.shape[1])
    psi = Psi(net)
    a, c = psi(own, intr, seen), psi(own, intr[:, perm], seen[:, perm])
    assert torch.equal(a, c) or (a.int() - c.int()).abs().max() <= 1  # rounding at a level edge


def test_mu_invariant_to_intruders_and_messages(net):
    b = batch()
    own, intr, seen = b.own[:, 0], b.intr[:, 0], b.intr_mask[:, 0]
    msgs = torch.randint(0, 256, (own.shape[0], 5, 3), dtype=torch.uint8)
    mm = torch.rand(own.shape[0], 5) > 0.3
    mu = make_mu(net)
    logits = mu.logits
    pi, pm = torch.randperm(intr.shape[1]), torch.randperm(5)
    ref = logits(own, intr, seen, msgs, mm)
    assert torch.allclose(ref, logits(own, intr[:, pi], seen[:, pi], msgs, mm), atol=1e-5)
    assert torch.allclose(ref, logits(own, intr, seen, msgs[:, pm], mm[:, pm]), atol=1e-5)
    assert torch.equal(mu(own, intr, seen, msgs, mm), mu(own, intr[:, pi], seen[:, pi], msgs[:, pm], mm[:, pm]))


def test_mu_ignores_padded_and_masked_slots(net):
    b = batch()
    own, intr, seen = b.own[:, 0], b.intr[:, 0], b.intr_mask[:, 0]
    msgs = torch.randint(0, 256, (own.shape[0], 5, 3), dtype=torch.uint8)
    mm = torch.rand(own.shape[0], 5) > 0.3
    mm[:, 0] = True
    logits = torch.jit.script(make_mu(net)).logits
    ref = logits(own, intr, seen, msgs, mm)
    # Extra slots holding junk but masked out, and masked slots rewritten with junk, change nothing.
    junk_i, junk_m = torch.randn(own.shape[0], 3, 2) * 3, torch.randint(0, 256, (own.shape[0], 4, 3), dtype=torch.uint8)
    pad = logits(own, torch.cat([intr, junk_i], 1), torch.cat([seen, torch.zeros(16, 3, dtype=torch.bool)], 1),
                 torch.cat([msgs, junk_m], 1), torch.cat([mm, torch.zeros(16, 4, dtype=torch.bool)], 1))
    assert torch.allclose(ref, pad, atol=1e-5)
    rewritten = torch.where(mm.unsqueeze(-1), msgs, torch.randint_like(msgs, 0, 256))
    intr2 = torch.where(seen.unsqueeze(-1), intr, torch.randn_like(intr))
    assert torch.allclose(ref, logits(own, intr2, seen, rewritten, mm), atol=1e-5)


@pytest.mark.parametrize("T", [6, 7])  # T items and the agent: an odd count takes one more absent slot
def test_bigru_stride_2_pairs_neighbours(T):
    """With stride 2 the recurrence takes neighbours in bearing order as one token: the same numbers in
    training, in eval and compiled, and half the steps."""
    torch.manual_seed(4)
    core = BiGRU(8, 2, stride=2)
    me, x, b = torch.randn(5, 8), torch.randn(5, T, 8), torch.rand(5, T) * 6 - 3
    ok = torch.rand(5, T) > 0.3
    out = core.train()(me, x, b, ok)
    assert out.shape == (5, 16)
    assert torch.allclose(out, core.eval()(me, x, b, ok), atol=1e-5)
    assert torch.allclose(out, torch.jit.script(core)(me, x, b, ok), atol=1e-5)
    h, on, _, at = bearing_order(me, x, b, ok)
    hp, onp, atp = pair_up(h, on, at)
    assert hp.shape == (5, (T + 2) // 2, 16) and bool((onp.squeeze(-1)[torch.arange(5), atp] == 1).all())
    # The agent's token holds the agent: its embedding is one of the token's two halves.
    tok = hp[torch.arange(5), atp].reshape(5, 2, 8)
    assert bool(((tok - me.unsqueeze(1)).abs().amax(-1).min(1).values < 1e-6).all())


def test_bigru_inference_loop_is_nn_gru():
    """BiGRU runs nn.GRU in training and its own loop (both directions per step) in eval: the same numbers."""
    torch.manual_seed(3)
    core = BiGRU(8, 2)
    me, x, b = torch.randn(5, 8), torch.randn(5, 7, 8), torch.rand(5, 7) * 6 - 3
    ok = torch.rand(5, 7) > 0.3
    train_out = core.train()(me, x, b, ok)
    assert torch.allclose(train_out, core.eval()(me, x, b, ok), atol=1e-5)
    assert torch.allclose(train_out, torch.jit.script(core.eval())(me, x, b, ok), atol=1e-5)
    # eval() lays the weights out again after they change, and a module compiled in training mode still
    # evaluates (through nn.GRU).
    with torch.no_grad():
        core.grus[1].weight_hh_l0_reverse.mul_(2.0)
    changed = core.train()(me, x, b, ok)
    assert not torch.allclose(changed, train_out, atol=1e-3)
    assert torch.allclose(changed, core.eval()(me, x, b, ok), atol=1e-5)
    assert torch.allclose(changed, torch.jit.script(core.train()).eval()(me, x, b, ok), atol=1e-5)


def test_team_network_equivariant_in_agents(net):
    b = batch()
    perm = torch.randperm(b.own.shape[1])
    out = net(b.own, b.intr, b.intr_mask, b.agent_mask)
    outp = net(b.own[:, perm], b.intr[:, perm], b.intr_mask[:, perm], b.agent_mask[:, perm])
    assert torch.allclose(out[:, perm], outp, atol=1e-5)


@pytest.mark.parametrize("w", [0, 1, 2, 7])
def test_messages_are_exactly_w_bytes(w, tmp_path):
    m = load_model(export_model(TeamNet(Config(width=w, **TINY)), tmp_path))
    b = batch()
    msg = m.psi(b.own[:, 0], b.intr[:, 0], b.intr_mask[:, 0])
    assert msg.dtype == torch.uint8 and msg.shape == (16, w)
    assert m.manifest["width"] == w and m.manifest["bits"] == 8


@pytest.mark.parametrize("arch", list(ARCHS) + ["deepsets-paper"])  # paper: the paper's perception
def test_export_round_trip_matches_team_network(tmp_path, arch):
    torch.manual_seed(1)
    opts = dict(body_frame=False) if arch == "deepsets-paper" else ARCHS[arch]
    tn = TeamNet(Config(width=2, fov=180, **TINY, **opts)).eval()
    m = load_model(export_model(tn, tmp_path))
    s = initial_states(7, 3, np.arange(8))
    s.d_alive[:, 2] = False  # an absent agent
    obs = observe(s.phi, s.d_alive, s.p, s.i_alive, 180)
    with torch.no_grad():
        b = label(s.phi, s.d_alive, s.p, s.i_alive, 180)
        team = tn(b.own, b.intr, b.intr_mask, b.agent_mask).argmax(-1) - 1  # (B, N)
    per_agent = team_policy(m.psi, m.mu)(obs)  # each agent: own obs + the team's messages
    alive = s.d_alive
    assert (per_agent[alive] == team.numpy()[alive]).mean() >= 0.99
    assert (per_agent[~alive] == 0).all()


def test_paired_evaluation_same_games():
    res = evaluate("expert", 360, [3], games=6, seed=11)
    assert res[0]["ratio"] == 1.0
    assert [g["index"] for g in res[0]["per_game"]] == list(range(6))
    assert all(g["expert"] == g["policy"] for g in res[0]["per_game"])
    again = evaluate("expert", 360, [3], games=6, seed=11)
    assert again == res


def test_parse_sizes():
    assert parse_sizes("1-4") == [1, 2, 3, 4]
    assert parse_sizes("9,3,6") == [3, 6, 9]
    for bad in ("", "0-3", "a-b", "3,x"):
        with pytest.raises(ValueError):
            parse_sizes(bad)


def test_model_folder_errors(tmp_path):
    with pytest.raises(ModelError, match="does not exist"):
        load_model(tmp_path / "nope")
    good = export_model(TeamNet(Config(width=1, **TINY)), tmp_path / "good")
    with pytest.raises(ModelError, match="width mismatch"):
        load_model(good, width=2)
    bad = tmp_path / "old"
    shutil.copytree(good, bad)
    man = json.loads((bad / "manifest.json").read_text())
    man["format_version"] = 99
    (bad / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(ModelError, match="format_version"):
        load_model(bad)
    corrupt = tmp_path / "corrupt"
    shutil.copytree(good, corrupt)
    (corrupt / "psi.pt").write_bytes(b"not a torchscript file")
    with pytest.raises(ModelError, match="psi.pt"):
        load_model(corrupt)
    (corrupt / "psi.pt").unlink()
    with pytest.raises(ModelError, match="no psi.pt"):
        load_model(corrupt)
    junk = tmp_path / "junk"
    shutil.copytree(good, junk)
    (junk / "manifest.json").write_text("{not json")
    with pytest.raises(ModelError, match="not valid JSON"):
        load_model(junk)


def test_tiny_training_resumes_reproducibly(tmp_path):
    cfg = TrainConfig(iters=40, batch=16, dagger=1, dagger_games=2, ckpt_every=10, n_max=4, **TINY)
    a = train(cfg, tmp_path / "a", show_progress=False)
    b_dir = tmp_path / "b"
    train(cfg, b_dir, show_progress=False, minutes=0.0)  # stops after one step, checkpointed
    b = train(cfg, b_dir, show_progress=False)  # resumes
    for (k, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert torch.equal(x, y), k
    m = load_model(tmp_path / "a")
    assert m.manifest["training"]["iters"] == 40 and m.manifest["training"]["seed"] == 0


def test_tiny_scan_trains_and_learns_a_bearing(tmp_path):
    """The shaped recipe: the action loss plus the bearing loss, which makes the message a sort key."""
    cfg = TrainConfig(iters=200, batch=32, dagger=1, dagger_games=2, n_max=4, lr=3e-3, bearing_loss=1.0,
                      **TINY, **SCAN)
    net = train(cfg, tmp_path, show_progress=False)
    m = load_model(tmp_path)
    assert m.manifest["arch"] == "scan" and m.manifest["network"]["scan_dim"] == 8
    assert m.manifest["training"]["cpu_s"] > 0
    b = batch(fov=360, B=64)
    with torch.no_grad():
        _, err = net(b.own, b.intr, b.intr_mask, b.agent_mask, aux=True)
        untrained = TeamNet(Config(width=1, **TINY, **SCAN))(b.own, b.intr, b.intr_mask, b.agent_mask, aux=True)[1]
    assert err.mean() < 0.5 * untrained.mean()  # 1 - cos(decoded - true bearing)
    logged = [json.loads(x)["bearing"] for x in (tmp_path / "log.jsonl").read_text().splitlines() if "bearing" in x]
    assert len(logged) == 2 and logged[1] < logged[0]


def test_manifest_records_the_probes(tmp_path):
    cfg = TrainConfig(iters=20, batch=16, dagger=0, n_max=3, probe_every=10, probe_games=2, **TINY)
    train(cfg, tmp_path, show_progress=False)
    ev = load_model(tmp_path).manifest["evaluation"]
    assert ev["seed"] == 777 and ev["games"] == 2
    assert [p["it"] for p in ev["probes"]] == [10, 20]
    assert set(ev["probes"][0]["ratio"]) == {"3", "6", "9", "15"}
    assert all(0.0 <= r <= 2.0 for p in ev["probes"] for r in p["ratio"].values())


def test_bad_train_config(tmp_path):
    with pytest.raises(ValueError, match="--width"):
        train(TrainConfig(width=9), tmp_path, show_progress=False)
    with pytest.raises(ValueError, match="--comm-dropout"):
        train(TrainConfig(comm_dropout=1.5), tmp_path, show_progress=False)
    with pytest.raises(ValueError, match="--scan-core"):
        train(TrainConfig(arch="scan", scan_core="lstm"), tmp_path, show_progress=False)
    with pytest.raises(ValueError, match="--arch"):
        train(TrainConfig(arch="lstm"), tmp_path, show_progress=False)
    with pytest.raises(ValueError, match="--bearing-loss"):
        train(TrainConfig(bearing_loss=1.0), tmp_path, show_progress=False)  # deepsets has no bearing
    with pytest.raises(ValueError, match="--bearing exact"):
        train(TrainConfig(arch="scan", bearing="exact", width=0), tmp_path, show_progress=False)
