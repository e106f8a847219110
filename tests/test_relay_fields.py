"""The distributed scan (--relay-fields): two boundary fields that travel one radio hop per step, each with the
arc it has covered, dropped past half the circle; mu opens its sweeps with the fields from beyond."""

from __future__ import annotations

import numpy as np
import torch

from agentnet.model import load_model
from sim.baselines import quantize_angle
from trainer.data import label, random_states
from trainer.evaluate import team_policy
from trainer.export import export_model
from trainer.labels import LabelSet, hears, play_static
from trainer.model import Config, TeamNet
from trainer.train import TrainConfig, train

TINY = dict(hidden=8, feat=8, layers=2, scan_dim=4, scan_layers=1)
FIELDS = dict(width=4, relay=True, angle_byte=True, relay_fields=True)


def unit(phi: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.stack([np.cos(phi), np.sin(phi)], -1).astype(np.float32))


def ring(net: TeamNet, phi: np.ndarray, radius: float, rounds: int, rho: torch.Tensor | None = None) -> torch.Tensor:
    """The team's messages (N, 4) as bytes after `rounds` exchanges on a still state, every teammate in `radius`."""
    own = unit(phi)[None]  # (1, N, 2)
    N = phi.shape[0]
    heard = torch.from_numpy(hears(phi[None], radius))  # (1, N, N)
    if rho is None:
        rho = torch.zeros(1, N, 2 * net.feat)
    with torch.no_grad():
        msg = net.fields(own, rho, own.new_zeros(1, N, 1, 4), heard.new_zeros(1, N, 1))
        for _ in range(rounds):
            msg = net.fields(own, rho, msg.unsqueeze(1).expand(1, N, N, 4), heard)
    return torch.round(msg[0] * 255)


def test_fields_travel_a_hop_a_round_and_expire_past_half_the_circle():
    """12 agents 30 deg apart, each hearing its two neighbours: every round a field's arc grows by one spacing (24
    levels on the wire's 8-level steps) until it would pass 128 levels, where it starts afresh."""
    torch.manual_seed(0)
    net = TeamNet(Config(fov=360, **FIELDS, **TINY)).eval()
    phi = np.arange(12) * np.pi / 6
    arcs = [ring(net, phi, 0.6, k)[:, 3] for k in range(8)]
    assert (arcs[0] == 0).all()  # nothing heard: both fields start here
    expect = [0, 3, 6, 9, 12, 15, 0, 3]  # nibbles: round(travelled / 8), travelled = last arc + 21 or 22 levels
    for k, a in enumerate(arcs):
        assert (a == expect[k] * 16 + expect[k]).all(), (k, a)
    assert (ring(net, phi, 0.6, 3)[:, 0].numpy() == quantize_angle(phi)).all()  # byte 0: the angle code


def test_a_field_carries_news_from_two_hops_after_two_rounds():
    """What a teammate two hops counter-clockwise perceives reaches the agent's L after two exchanges, not after
    one; R, which comes from the other side, does not move. tau_l and tau_r are set by hand to pass on the
    neighbour's field plus one feature of rho, so a change survives the rounding to a byte."""
    net = TeamNet(Config(fov=360, **FIELDS, **TINY)).eval()
    F2 = 2 * net.feat
    with torch.no_grad():
        for tau in (net.tau_l, net.tau_r):
            for p in tau.parameters():
                p.zero_()
            tau[0].weight[0, F2] = 4.0  # the neighbour's field
            tau[0].weight[1, 0] = 1.0  # rho's first feature
            tau[2].weight[0, :2] = 1.0
            tau[2].bias[0] = -2.0
    phi = np.arange(12) * np.pi / 6
    rho = torch.zeros(1, 12, F2)
    other = rho.clone()
    other[0, 2, 0] = 3.0  # agent 2: two hops counter-clockwise of agent 0
    for rounds, moves in ((1, False), (2, True)):
        a, b = ring(net, phi, 0.6, rounds, rho), ring(net, phi, 0.6, rounds, other)
        assert bool(a[0, 1] != b[0, 1]) == moves, rounds  # L of agent 0
        assert a[0, 2] == b[0, 2]  # its R: from clockwise, where agent 2's news has not come round


def test_relay_fields_export_plays_the_team_network(tmp_path):
    """The exported pair, played one exchange per step on a state that stands still, gives the team network's
    actions after as many training rounds."""
    torch.manual_seed(2)
    net = TeamNet(Config(fov=360, **FIELDS, **TINY)).eval()
    m = load_model(export_model(net, tmp_path))
    assert m.relay and m.width == 4
    rng = np.random.default_rng(3)
    phi, da, p, ia = random_states(rng, 16, 8, 6)
    b = label(phi, da, p, ia, 360)
    A = hears(phi, 1.0)
    with torch.no_grad():
        team = net(b.own, b.intr, b.intr_mask, b.agent_mask, torch.from_numpy(A),
                   rounds=[torch.from_numpy(A)] * 3).argmax(-1) - 1
    ls = LabelSet(8, 1.0, 0, phi, p, np.zeros_like(phi, int), da, {})
    played = play_static(team_policy(m.psi, m.mu, True, 4), ls, rounds=3)
    assert (played == team.numpy()).mean() >= 0.99


def test_boundary_items_open_the_sweeps():
    """mu's two field items stand before and after every other item: the R of the farthest teammate heard
    clockwise, the L of the farthest heard counter-clockwise; absent when nobody is heard on that side."""
    torch.manual_seed(3)
    scan = TeamNet(Config(fov=360, **FIELDS, **TINY)).eval().scan
    phi = np.array([0.0, 0.3, 0.6, -0.2])
    codes = torch.from_numpy(quantize_angle(phi)).to(torch.float32)
    msgs = torch.zeros(1, 4, 4)
    msgs[0, :, 0] = codes
    msgs[0, :, 1] = torch.tensor([10.0, 20.0, 30.0, 40.0])  # L
    msgs[0, :, 2] = torch.tensor([50.0, 60.0, 70.0, 80.0])  # R
    heard = torch.ones(1, 4, dtype=torch.bool)
    own = unit(phi[:1])
    x, b, ok = scan.boundary_items(own, msgs / 255.0, heard)
    assert b.tolist() == [[-4.0, 4.0]] and ok.tolist() == [[True, True]]
    at = unit(codes.numpy() * 2 * np.pi / 256)  # where the messages place the senders (the agent is at 0)
    want = scan.field_bwd(torch.cat([torch.tensor([[30 / 255.0, 0.0]]), at[2:3]], -1))  # agent 2's L
    assert torch.allclose(x[0, 1], want[0])
    want = scan.field_fwd(torch.cat([torch.tensor([[80 / 255.0, 0.0]]), at[3:4]], -1))  # agent 3's R
    assert torch.allclose(x[0, 0], want[0])
    inp, ok = scan.boundary_inputs(own, msgs / 255.0, heard)  # what the beyond head reads: clockwise first
    assert round(float(inp[0, 0, 0]) * 255) == 80 and round(float(inp[0, 1, 0]) * 255) == 30  # 3's R, 2's L
    assert inp[0, 0, 3] < 0 < inp[0, 1, 3]  # the senders: clockwise, counter-clockwise
    heard[0, 3] = False  # nobody clockwise
    assert scan.boundary_items(own, msgs / 255.0, heard)[2].tolist() == [[False, True]]


def test_tiny_relay_fields_training_with_teacher(tmp_path):
    cfg = TrainConfig(iters=3, batch=8, dagger=1, dagger_games=1, n_max=4, probe_every=0, radio="disc:0.7-1.4",
                      rounds=3, teacher_kl=1.0, beyond_loss=0.5, **FIELDS, **TINY)
    train(cfg, tmp_path, show_progress=False)
    head = torch.load(tmp_path / "ckpt.pt", weights_only=False)["head"]  # training-only: a head per side
    assert {k.split(".")[0] for k in head} == {"0", "1"}
    m = load_model(tmp_path)
    assert m.relay and m.width == 4 and m.manifest["network"]["relay_fields"]
    phi = np.array([[0.0, 0.3, -0.2, 3.0]])
    code = quantize_angle(phi)
    msgs = torch.zeros(4, 4, 4, dtype=torch.uint8)
    msgs[..., 0] = torch.from_numpy(code.astype(np.uint8))
    heard = torch.from_numpy(hears(phi, 0.8)[0])
    out = m.psi(unit(phi[0]), torch.zeros(4, 1, 2) + 2, torch.ones(4, 1, dtype=torch.bool), msgs, heard)
    assert out[:, 0].tolist() == code[0].tolist()
    assert out[3, 3] == 0  # alone: both fields start at it
    assert out[0, 3] == 16 * 2 + 1  # agent 0: L from 1 (0.3 rad, 12 levels), R from 2 (0.2 rad, 8 levels)
    first = m.psi(unit(phi[0]), torch.zeros(4, 1, 2) + 2, torch.ones(4, 1, dtype=torch.bool), msgs[:, :0],
                  heard[:, :0])  # a game's first step in the runtime: no message at all
    assert first[:, 3].tolist() == [0] * 4 and first[:, 0].tolist() == code[0].tolist()


def test_bad_relay_field_settings_are_refused():
    for bad in (dict(relay_fields=True, width=4, angle_byte=True), dict(relay_fields=True, width=3, relay=True,
                                                                         angle_byte=True),
                dict(relay_fields=True, relay_items=True, width=4, relay=True, angle_byte=True)):
        assert Config(**bad).problems()
    assert not Config(**FIELDS).problems()
    from trainer.train import check

    check(TrainConfig(beyond_loss=0.2, **FIELDS))  # the head reads the boundary items
    try:
        check(TrainConfig(beyond_loss=0.2, width=3, relay=True, angle_byte=True, relay_items=True))
    except ValueError as e:
        assert "--beyond-loss" in str(e)
    else:
        raise AssertionError("--beyond-loss with --relay-items (no psi that learns) was accepted")


def test_lockstep_with_relay_fields_plays_trainer_evals_games(tmp_path, team, no_leaks):
    """Real agent processes of a distributed-scan model, a disc radio and a lossy link: the same games as
    trainer eval, step for step."""
    from agentnet.launcher import launch
    from agentnet.scenario import parse
    from sim.radio import parse as radio_parse
    from sim.rollout import rollout

    torch.manual_seed(5)
    model = export_model(TeamNet(Config(fov=360, **FIELDS, **TINY)), tmp_path / "fields")
    n, games, seed = 5, 2, 3
    sc = parse({"model": str(model), "team": team, "n": n, "games": games, "seed": seed, "radio": "disc:0.9",
                "link": {"drop": 0.2}, "processes": [[0, 1, 2], [3, 4]]}, f"{team}.toml")
    rep = launch(sc, record=True)
    m = load_model(model)
    res = rollout(n, seed, indices=range(games), policy=team_policy(m.psi, m.mu, True, 4), fov=m.fov,
                  record=True, link=sc.link, radio=radio_parse("disc:0.9"), width=4)
    assert [g["policy"] for g in rep["results"][0]["per_game"]] == res.captures.tolist()
    np.testing.assert_array_equal(rep["traj"]["phi"], res.traj["phi"])
    assert rep["drops"].get("radio", 0) > 0
