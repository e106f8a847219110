"""The relays' building blocks: the fixed angle byte, calibration row (b)'s engineered relayed items
(--relay-items) and the label-level development metric (trainer/labels.py)."""

from __future__ import annotations

import numpy as np
import torch

from agentnet.model import load_model
from sim.baselines import engineered, quantize_angle
from sim.expert import expert_actions
from sim.oneonone import HOLD_TOL
from trainer.data import label, random_states
from trainer.evaluate import team_policy
from trainer.export import export_model
from trainer.labels import farthest_sides, hears, knowledge, label_set, play_static, ratio_se, summary
from trainer.model import Config, TeamNet, angle_code, farthest
from trainer.train import TrainConfig, train

TINY = dict(hidden=8, feat=8, layers=2, scan_dim=4, scan_layers=1)
ITEMS = dict(width=3, relay=True, angle_byte=True, relay_items=True)


def unit(phi: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.stack([np.cos(phi), np.sin(phi)], -1).astype(np.float32))


def test_angle_byte_is_the_engineered_code():
    phi = np.random.default_rng(0).uniform(-4, 8, 4000)
    assert np.array_equal(angle_code(unit(phi))[..., 0].numpy(), quantize_angle(phi).astype(np.float32))


def test_farthest_heard_on_each_side():
    """psi's bytes 1-2 are the codes of the teammates trainer.labels counts as the farthest heard on each side
    (the agent's own code when it hears nobody on a side)."""
    rng = np.random.default_rng(1)
    phi = rng.uniform(0, 2 * np.pi, (40, 7))
    A = hears(phi, 0.8)
    code = quantize_angle(phi)
    vals = torch.from_numpy(code.astype(np.float32) / 255)[:, None, :, None].expand(40, 7, 7, 3)
    got = farthest(unit(phi), vals, torch.from_numpy(A)).numpy()
    ccw, cw = farthest_sides(phi, A)
    assert np.array_equal(got[..., 0], code)
    assert np.array_equal(got[..., 1], np.take_along_axis(code, ccw, 1))
    assert np.array_equal(got[..., 2], np.take_along_axis(code, cw, 1))
    alone = farthest(unit(phi[:, :1]), vals[:, :1, :0], torch.zeros(40, 1, 0, dtype=torch.bool)).numpy()
    assert (alone == code[:, :1, None]).all()  # nothing heard (a game's first step): its own code three times


def test_relay_items_export_plays_the_team_network(tmp_path):
    """The exported pair, played one exchange per step on a state that stands still, gives the team network's
    actions after as many training rounds; psi has no weights."""
    torch.manual_seed(2)
    net = TeamNet(Config(fov=360, **ITEMS, **TINY)).eval()
    assert not any(n.startswith(("tau", "sigma_r")) for n, _ in net.named_parameters())
    m = load_model(export_model(net, tmp_path))
    assert m.relay and m.width == 3
    rng = np.random.default_rng(3)
    phi, da, p, ia = random_states(rng, 16, 8, 6)
    b = label(phi, da, p, ia, 360)
    A = hears(phi, 1.0)
    with torch.no_grad():
        team = net(b.own, b.intr, b.intr_mask, b.agent_mask, torch.from_numpy(A),
                   rounds=[torch.from_numpy(A)] * 2).argmax(-1) - 1
    from trainer.labels import LabelSet

    ls = LabelSet(8, 1.0, 0, phi, p, np.zeros_like(phi, int), da, {})
    played = play_static(team_policy(m.psi, m.mu, True, 3), ls, rounds=2)
    assert (played == team.numpy()).mean() >= 0.99


def test_relayed_angle_heard_directly_is_no_item():
    """A relayed angle within a level of a teammate heard directly (or of the agent), or of another relayed one,
    is no item of mu's scan; an angle nobody heard directly is one, once."""
    torch.manual_seed(4)
    scan = TeamNet(Config(fov=360, **ITEMS, **TINY)).eval().scan
    phi = np.array([[0.0, 0.4, -0.4, 1.5]])
    code = torch.from_numpy(quantize_angle(phi)).to(torch.float32)  # agent 0 hears 0..3
    msgs = torch.stack([code, code, code], -1)  # (1, 4, 3): nobody relayed anything
    msgs[0, 1, 1] = code[0, 2]  # teammate 1 relays teammate 2, whom agent 0 hears
    msgs[0, 2, 2] = code[0, 0] + 1  # teammate 2 relays a level from agent 0
    msgs[0, 3, 1] = 100.0  # teammate 3 relays somebody nobody heard ...
    msgs[0, 1, 2] = 101.0  # ... whom teammate 1 relays too, a level off
    msgs[0, 2, 1] = 140.0  # and a second one
    heard = torch.ones(1, 4, dtype=torch.bool)
    _, bear, ok = scan.relayed_items(unit(phi[:, 0]), msgs / 255.0, heard)
    assert ok.sum() == 2  # bytes 1 of teammates 3 and 2
    assert ok[0, 3] and ok[0, 2]  # (K, 2J): bytes 1 of senders 0..3, then bytes 2
    assert torch.allclose(bear[0, 2], torch.tensor(140 * 2 * np.pi / 256 - 2 * np.pi, dtype=torch.float32))
    heard[0, 3] = False  # not heard: what it relays is not either
    assert scan.relayed_items(unit(phi[:, 0]), msgs / 255.0, heard)[2].sum() == 2  # 101 from teammate 1 now


def test_tiny_relay_items_training(tmp_path):
    """Only mu learns; the trained psi says the angle byte and the farthest teammates heard."""
    cfg = TrainConfig(iters=3, batch=8, dagger=1, dagger_games=1, n_max=4, probe_every=0, radio="disc:0.6-2.0",
                      rounds=2, **ITEMS, **TINY)
    train(cfg, tmp_path, show_progress=False)
    m = load_model(tmp_path)
    phi = np.array([[0.0, 0.3, -0.2, 3.0]])
    code = quantize_angle(phi)
    msgs = torch.from_numpy(np.repeat(np.stack([code] * 3, -1), 4, 0).astype(np.uint8))  # (4, 4, 3)
    heard = torch.from_numpy(hears(phi, 0.8)[0])
    out = m.psi(unit(phi[0]), torch.zeros(4, 1, 2) + 2, torch.ones(4, 1, dtype=torch.bool), msgs, heard).numpy()
    assert out[0].tolist() == [code[0, 0], code[0, 1], code[0, 2]]  # hears 1 (ccw) and 2 (cw), not 3
    assert out[3].tolist() == [code[0, 3]] * 3  # alone


def test_angle_byte_relay_sends_its_angle_first():
    """--angle-byte without --relay-items: byte 0 is the angle code, the learned bytes follow."""
    torch.manual_seed(6)
    net = TeamNet(Config(fov=360, width=2, relay=True, angle_byte=True, **TINY)).eval()
    phi, da, p, ia = random_states(np.random.default_rng(7), 4, 5, 5)
    b = label(phi, da, p, ia, 360)
    rho = net.perceive(b.own, b.intr, b.intr_mask)[0]
    r = torch.zeros(4, 5, 8)
    msg = net.message(torch.cat([rho, r], -1), b.own)
    assert torch.equal(torch.round(msg[..., 0] * 255), torch.from_numpy(quantize_angle(phi).astype(np.float32)))
    _, err = net(b.own, b.intr, b.intr_mask, b.agent_mask, aux=True, rounds=[None])
    assert (err == 0).all()  # no bearing to learn


def test_bad_relay_item_settings_are_refused():
    for bad in (dict(relay_items=True, width=3, relay=True), dict(relay_items=True, angle_byte=True, width=2,
                                                                   relay=True), dict(angle_byte=True, arch="deepsets")):
        assert Config(**bad).problems()


def test_label_levels_and_the_one_hop_baseline():
    """Knowledge nests (one hop within two within the component); knowing everyone is the expert up to the angle
    byte; engineered plays the one-hop expert's action on every label; at R = 2 nothing is fixable."""
    ls = label_set(7, 1.0, 300, seed=9)
    k = knowledge(ls.phi, 1.0)
    assert (k["one_hop"] <= k["two_hops"]).all() and (k["two_hops"] <= k["component"]).all()
    assert (k["one_hop"] <= k["items"]).all() and (k["items"] <= k["two_hops"]).all()
    emp = ls.employed
    assert (ls.levels["everyone"] == ls.act)[emp].mean() > 0.97
    assert (ls.levels["one_hop"] != ls.act)[emp].mean() > 0.02  # the radio costs one-hop play labels
    act = play_static(engineered, ls)
    assert np.array_equal(act[emp], ls.levels["one_hop"][emp])
    s = summary(ls, act)
    assert s["fixable_accuracy"]["component"][0] == 0.0 and s["one_hop_agreement"][0] == 1.0
    full = label_set(5, 2.0, 100, seed=9)
    assert not full.fixable().any() and np.array_equal(full.levels["one_hop"], full.levels["everyone"])
    ref, _ = expert_actions(full.phi, full.p, hold_tol=HOLD_TOL)
    assert np.array_equal(ref, full.act)


def test_ratio_se_counts_states_as_clusters():
    hit = np.array([[True, True], [False, False], [True, False]])
    mask = np.array([[True, True], [True, True], [True, False]])
    r, se, n = ratio_se(hit, mask)
    assert (r, n) == (0.6, 5) and 0 < se < 0.5


def test_beyond_counts_bins_the_unheard_teammates():
    from trainer.train import beyond_counts

    phi = np.array([[0.0, 0.3, 2.0, -2.0, np.pi - 0.01]])
    own = unit(phi)  # (1, 5, 2)
    heard = torch.from_numpy(hears(phi, 0.8))
    c = beyond_counts(own, torch.ones(1, 5, dtype=torch.bool), heard)[0, 0]  # agent 0: hears 1, not 2, 3, 4
    assert c.tolist() == [0, 1, 0, 0, 0, 0, 1, 1]  # -2.0 in (-pi, -pi/2]... bin 1; 2.0 and pi - 0.01: bins 6, 7
    assert beyond_counts(own, torch.ones(1, 5, dtype=torch.bool), None).sum() == 0


def test_tiny_relay_with_teacher_and_beyond_head_trains_and_resumes(tmp_path):
    """Calibration row (a)'s recipe: the angle byte, learned bytes 1-2, the KL toward the network hearing everyone
    and the beyond-range head. The head lives in the checkpoint (a resumed run is the whole run), not in the
    export."""
    cfg = TrainConfig(iters=4, batch=8, dagger=0, n_max=4, probe_every=0, radio="disc:0.6-1.4", rounds=2, width=3,
                      relay=True, angle_byte=True, teacher_kl=1.0, beyond_loss=0.5, ckpt_every=2, **TINY)
    a = train(cfg, tmp_path / "a", show_progress=False)
    train(cfg, tmp_path / "b", show_progress=False, minutes=0.0)  # stops after one step, checkpointed
    assert "head" in torch.load(tmp_path / "b" / "ckpt.pt", weights_only=False)
    b = train(cfg, tmp_path / "b", show_progress=False)
    for (k, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert torch.equal(x, y), k
    m = load_model(tmp_path / "b")
    assert m.relay and m.width == 3 and m.manifest["network"]["angle_byte"]
    assert not any("head" in k for k in torch.jit.load(str(tmp_path / "b" / "mu.pt")).state_dict())


def test_lockstep_with_relayed_items_plays_trainer_evals_games(tmp_path, team, no_leaks):
    """Real agent processes of a relayed-items model (psi fixed, three bytes: own angle and the farthest heard
    on each side), a disc radio and a lossy link: the same games as trainer eval, step for step, and not those
    of a team whose psi relays nothing (bytes 1 and 2 the sender's own angle, the edge token)."""
    from agentnet.launcher import launch
    from agentnet.scenario import parse
    from sim.radio import parse as radio_parse
    from sim.rollout import rollout

    torch.manual_seed(4)
    model = export_model(TeamNet(Config(fov=360, **ITEMS, **TINY)), tmp_path / "items")
    n, games, seed = 5, 2, 3
    sc = parse({"model": str(model), "team": team, "n": n, "games": games, "seed": seed, "radio": "disc:0.9",
                "link": {"drop": 0.2}, "processes": [[0, 1, 2], [3, 4]]}, f"{team}.toml")
    rep = launch(sc, record=True)
    m = load_model(model)
    res = rollout(n, seed, indices=range(games), policy=team_policy(m.psi, m.mu, True, 3), fov=m.fov,
                  record=True, link=sc.link, radio=radio_parse("disc:0.9"), width=3)
    assert [g["policy"] for g in rep["results"][0]["per_game"]] == res.captures.tolist()
    np.testing.assert_array_equal(rep["traj"]["phi"], res.traj["phi"])
    assert rep["drops"].get("radio", 0) > 0

    def edge(own, intr, seen, vals, heard):  # psi hears only itself: it relays nobody
        K, N = heard.shape
        return m.psi(own, intr, seen, vals, heard & (torch.arange(N) == (torch.arange(K) % N)[:, None]))

    blind = rollout(n, seed, indices=range(games), policy=team_policy(edge, m.mu, True, 3), fov=m.fov, record=True,
                    link=sc.link, radio=radio_parse("disc:0.9"), width=3)
    assert blind.traj["phi"].shape != res.traj["phi"].shape or not np.array_equal(blind.traj["phi"], res.traj["phi"])
