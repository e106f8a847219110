"""Trainer: invariances, message size, comm-dropout masks, export round-trip (shipped models included),
paired evaluation, model-folder errors, the settings schema and the `trainer train` command."""

import json
import shutil
from dataclasses import fields

import numpy as np
import pytest
import torch
from conftest import REPO
from typer.testing import CliRunner

from agentnet.model import ModelError, load_model
from sim.baselines import greedy
from sim.game import initial_states
from sim.link import LinkSpec, TeamLinks
from sim.observe import observe
from sim.rollout import play
from trainer.cli import app
from trainer.data import label, random_states
from trainer.evaluate import evaluate, parse_sizes, team_policy
from trainer.export import FewGRU, Mu, Psi, export_model, load_shipped, same_actions
from trainer.model import BiGRU, Config, TeamNet
from trainer.train import TrainConfig, check, train

TINY = dict(hidden=12, feat=12, layers=2)
SCAN = dict(arch="scan", scan_dim=8, scan_layers=1)
ARCHS = {"deepsets": dict(arch="deepsets"), "scan": SCAN, "scan-2layer": dict(SCAN, scan_layers=2)}
SHIPPED = ("fov360-w1", "fov180-w2", "fov360-w1-drop30", "fov360-w1-deepsets")
# The smallest `trainer train` run: a tiny scan network, no DAgger, no probes.
CLI_TINY = ["--iters", "20", "--batch", "16", "--hidden", "8", "--feat", "8", "--layers", "2", "--scan-dim", "8",
            "--dagger", "0", "--probe-every", "0", "--n-max", "3", "--ckpt-every", "10", "--no-progress"]


def batch(fov=180, B=16, N=5, M=4, seed=0):
    return label(*random_states(np.random.default_rng(seed), B, N, M), fov)


@pytest.fixture(scope="module", params=list(ARCHS))
def net(request):
    torch.manual_seed(0)
    return TeamNet(Config(width=3, **TINY, **ARCHS[request.param])).eval()


def test_psi_invariant_to_intruder_order(net):
    b = batch()
    own, intr, seen = b.own[:, 0], b.intr[:, 0], b.intr_mask[:, 0]
    perm = torch.randperm(intr.shape[1], generator=torch.Generator().manual_seed(1))
    psi = Psi(net)
    a, c = psi(own, intr, seen), psi(own, intr[:, perm], seen[:, perm])
    assert torch.equal(a, c) or (a.int() - c.int()).abs().max() <= 1  # rounding at a level edge


def test_mu_invariant_to_intruders_and_messages(net):
    g = torch.Generator().manual_seed(2)
    b = batch()
    own, intr, seen = b.own[:, 0], b.intr[:, 0], b.intr_mask[:, 0]
    msgs = torch.randint(0, 256, (own.shape[0], 5, 3), dtype=torch.uint8, generator=g)
    mm = torch.rand(own.shape[0], 5, generator=g) > 0.3
    mu = Mu(net)
    logits = mu.logits
    pi, pm = torch.randperm(intr.shape[1], generator=g), torch.randperm(5, generator=g)
    ref = logits(own, intr, seen, msgs, mm)
    assert torch.allclose(ref, logits(own, intr[:, pi], seen[:, pi], msgs, mm), atol=1e-5)
    assert torch.allclose(ref, logits(own, intr, seen, msgs[:, pm], mm[:, pm]), atol=1e-5)
    assert torch.equal(mu(own, intr, seen, msgs, mm), mu(own, intr[:, pi], seen[:, pi], msgs[:, pm], mm[:, pm]))


def test_mu_ignores_padded_and_masked_slots(net):
    g = torch.Generator().manual_seed(3)
    b = batch()
    own, intr, seen = b.own[:, 0], b.intr[:, 0], b.intr_mask[:, 0]
    msgs = torch.randint(0, 256, (own.shape[0], 5, 3), dtype=torch.uint8, generator=g)
    mm = torch.rand(own.shape[0], 5, generator=g) > 0.3
    mm[:, 0] = True
    logits = torch.jit.script(Mu(net)).logits
    ref = logits(own, intr, seen, msgs, mm)
    # Extra slots holding junk but masked out, and masked slots rewritten with junk, change nothing.
    junk_i = torch.randn(own.shape[0], 3, 2, generator=g) * 3
    junk_m = torch.randint(0, 256, (own.shape[0], 4, 3), dtype=torch.uint8, generator=g)
    pad = logits(own, torch.cat([intr, junk_i], 1), torch.cat([seen, torch.zeros(16, 3, dtype=torch.bool)], 1),
                 torch.cat([msgs, junk_m], 1), torch.cat([mm, torch.zeros(16, 4, dtype=torch.bool)], 1))
    assert torch.allclose(ref, pad, atol=1e-5)
    rewritten = torch.where(mm.unsqueeze(-1), msgs, torch.randint(0, 256, msgs.shape, dtype=torch.uint8, generator=g))
    intr2 = torch.where(seen.unsqueeze(-1), intr, torch.randn(intr.shape, generator=g))
    assert torch.allclose(ref, logits(own, intr2, seen, rewritten, mm), atol=1e-5)


@pytest.mark.parametrize("K", [5, 80])  # FewGRU's hand-written loop, and nn.GRU above FEW agents
def test_fewgru_is_the_bigru(K):
    """The export's inference core gives the training core's numbers, plain and compiled."""
    g = torch.Generator().manual_seed(4)
    core = BiGRU(8, 2)
    me, x, b = torch.randn(K, 8, generator=g), torch.randn(K, 7, 8, generator=g), torch.rand(K, 7, generator=g) * 6 - 3
    ok = torch.rand(K, 7, generator=g) > 0.3
    with torch.no_grad():
        ref = core(me, x, b, ok)
        assert ref.shape == (K, 16)
        few = FewGRU(core)
        assert torch.allclose(ref, few(me, x, b, ok), atol=1e-5)
        assert torch.allclose(ref, torch.jit.script(few)(me, x, b, ok), atol=1e-5)


def test_team_network_equivariant_in_agents(net):
    b = batch()
    perm = torch.randperm(b.own.shape[1], generator=torch.Generator().manual_seed(5))
    out = net(b.own, b.intr, b.intr_mask, b.agent_mask)
    outp = net(b.own[:, perm], b.intr[:, perm], b.intr_mask[:, perm], b.agent_mask[:, perm])
    assert torch.allclose(out[:, perm], outp, atol=1e-5)


def test_team_forward_hears_what_the_links_delivered(net):
    """forward(heard=...) is each agent's mu on the messages that arrived from present teammates."""
    b = batch(N=4)
    b.agent_mask[:, 3] = False  # an absent slot: never heard, whatever `heard` says
    B, N = b.agent_mask.shape
    heard = torch.from_numpy(TeamLinks(LinkSpec(drop=0.5), 7, np.arange(B), N).heard(3))
    with torch.no_grad():
        team = net(b.own, b.intr, b.intr_mask, b.agent_mask, heard)
        assert torch.equal(net(b.own, b.intr, b.intr_mask, b.agent_mask), net(
            b.own, b.intr, b.intr_mask, b.agent_mask, torch.ones(B, N, N, dtype=torch.bool)))
        rho = net.perceive(b.own, b.intr, b.intr_mask)[0]
        vals = torch.round(net.message(rho) * 255) / 255  # (B, N, w): every sender's message
        K, M = B * N, b.intr.shape[2]
        each = net.mu(b.own.reshape(K, 2), b.intr.reshape(K, M, 2), b.intr_mask.reshape(K, M),
                      vals.unsqueeze(1).expand(B, N, N, 3).reshape(K, N, 3),
                      (heard & b.agent_mask.unsqueeze(1)).reshape(K, N)).reshape(B, N, 3)
    assert torch.allclose(team, each, atol=1e-5)
    assert not torch.allclose(team, net(b.own, b.intr, b.intr_mask, b.agent_mask), atol=1e-4)


def test_comm_dropout_masks_come_from_the_link_model():
    from sim.link import DELIVER, GROUP_GAMES, train_draws
    from trainer.train import delivered

    cfg = TrainConfig(comm_dropout=0.5, seed=3)
    phi = np.zeros((64, 6))
    m = delivered(cfg, 11, 2, phi)
    assert m.shape == (64, 6, 6) and m.dtype == torch.bool
    assert bool(m[:, torch.arange(6), torch.arange(6)].all())  # an agent always hears itself
    assert 0.4 < 1 - m[:, ~torch.eye(6, dtype=torch.bool)].float().mean() < 0.6
    games, step = train_draws(DELIVER, 11, 2, 64)
    assert games[0] == 2 * GROUP_GAMES
    ref = TeamLinks(LinkSpec(drop=0.5), 3, games, 6).heard(step)
    assert np.array_equal(m.numpy(), ref)  # group 2's states are games of their own, the step hashed
    assert not torch.equal(m, delivered(cfg, 12, 2, phi))
    assert delivered(TrainConfig(), 11, 2, phi) is None


@pytest.mark.parametrize("w", [0, 1, 2, 7])
def test_messages_are_exactly_w_bytes(w, tmp_path):
    m = load_model(export_model(TeamNet(Config(width=w, **TINY, **SCAN)), tmp_path))
    b = batch()
    msg = m.psi(b.own[:, 0], b.intr[:, 0], b.intr_mask[:, 0])
    assert msg.dtype == torch.uint8 and msg.shape == (16, w)
    assert m.manifest["width"] == w and m.manifest["bits"] == 8


@pytest.mark.parametrize("arch", list(ARCHS) + ["deepsets-paper"])  # paper: the paper's perception
def test_export_round_trip_matches_team_network(tmp_path, arch):
    torch.manual_seed(1)
    opts = dict(arch="deepsets", body_frame=False) if arch == "deepsets-paper" else ARCHS[arch]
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
    # The psi.pt / mu.pt pair holds the network whole: rebuilt from them, it exports the same files' actions.
    assert same_actions(tmp_path, export_model(load_shipped(tmp_path), tmp_path / "again"), n=5, games=8)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_models_reexport_to_the_same_actions(name, tmp_path):
    """Each shipped folder, rebuilt from its manifest and the weights in its psi.pt / mu.pt and exported by
    today's code, gives exactly the shipped bytes and actions, batched and game by game."""
    shipped = REPO / "models" / name
    assert load_model(shipped).manifest["network"]  # still loads
    net = load_shipped(shipped)
    assert net.cfg.arch == ("deepsets" if name.endswith("deepsets") else "scan")
    assert same_actions(shipped, export_model(net, tmp_path / name), games=16)


def test_shipped_check_sees_a_different_weight(tmp_path):
    net = load_shipped(REPO / "models" / "fov360-w1")
    with torch.no_grad():
        net.scan.nu[-1].bias[0] += 0.5  # a nudge to one logit
    assert not same_actions(REPO / "models" / "fov360-w1", export_model(net, tmp_path), games=16)


def test_old_settings_are_read_and_removed_options_refused():
    old = {"arch": "scan", "width": 1, "fov": 360, "hidden": 128, "layers": 3, "feat": 128, "body_frame": True,
           "msg_norm": False, "comm_dropout": 0.0, "scan_dim": 64, "scan_layers": 2, "scan_core": "bigru",
           "scan_context": 0, "scan_stride": 1, "bearing": "learned"}
    assert Config.from_dict(old) == Config()
    assert Config.from_dict({"width": 1}).arch == "deepsets"  # manifests from before arch scan
    for key, value in (("scan_core", "halves"), ("scan_context", 2), ("scan_stride", 2), ("msg_norm", True),
                       ("bearing", "exact"), ("msg_l1", 0.1)):
        with pytest.raises(ValueError, match=f"{key} = .* was removed .* a30951c"):
            TrainConfig.from_dict(dict(old, **{key: value}))
    with pytest.raises(ValueError, match="unknown setting 'colour'"):
        Config.from_dict(dict(old, colour=1))


def test_evaluation_pairs_the_policy_with_the_expert_on_the_same_games():
    """Against separate plays of those very games: greedy's captures per game, and the expert's."""
    res = evaluate(greedy, 360, [4], games=6, seed=11)[0]
    s = initial_states(4, 11, np.arange(6))
    mine, theirs = play(s, greedy, fov=360).captures, play(initial_states(4, 11, np.arange(6)), "expert").captures
    assert [g["index"] for g in res["per_game"]] == list(range(6))
    assert [g["policy"] for g in res["per_game"]] == mine.tolist()
    assert [g["expert"] for g in res["per_game"]] == theirs.tolist()
    assert res["policy_captures"] == mine.mean() and res["ratio"] == mine.mean() / theirs.mean()
    assert mine.sum() < theirs.sum()  # greedy is not the expert here


def test_parse_sizes():
    assert parse_sizes("1-4") == [1, 2, 3, 4]
    assert parse_sizes("9,3,6") == [3, 6, 9]
    for bad in ("", "0-3", "a-b", "3,x"):
        with pytest.raises(ValueError):
            parse_sizes(bad)


def test_model_folder_errors(tmp_path):
    with pytest.raises(ModelError, match="does not exist"):
        load_model(tmp_path / "nope")
    good = export_model(TeamNet(Config(arch="deepsets", width=1, **TINY)), tmp_path / "good")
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
    cfg = TrainConfig(arch="deepsets", bearing_loss=0.0, iters=40, batch=16, dagger=1, dagger_games=2,
                      ckpt_every=10, n_max=4, probe_every=0, **TINY)
    a = train(cfg, tmp_path / "a", show_progress=False)
    b_dir = tmp_path / "b"
    train(cfg, b_dir, show_progress=False, minutes=0.0)  # stops after one step, checkpointed
    assert torch.load(b_dir / "ckpt.pt", weights_only=False)["it"] < 40  # it really stopped early
    assert load_model(b_dir).manifest["training"]["iters"] < 40
    b = train(cfg, b_dir, show_progress=False)  # resumes
    for (k, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert torch.equal(x, y), k
    m = load_model(tmp_path / "a")
    assert m.manifest["training"]["iters"] == 40 and m.manifest["training"]["seed"] == 1
    assert load_model(b_dir).manifest["training"]["iters"] == 40


def test_resume_may_change_when_to_probe_and_checkpoint_only(tmp_path):
    """A run resumed with another --probe-every / --ckpt-every ends with the weights of one that never probed:
    probes and checkpoints do not touch the training's random draws. Any other setting is still refused."""
    base = dict(arch="deepsets", bearing_loss=0.0, iters=12, batch=16, dagger=0, n_max=3, probe_games=2, **TINY)
    a = train(TrainConfig(**base, probe_every=0), tmp_path / "a", show_progress=False)
    b_dir = tmp_path / "b"
    train(TrainConfig(**base, probe_every=1), b_dir, show_progress=False, minutes=0.0)  # probes, then stops
    assert "probe" in (b_dir / "log.jsonl").read_text()
    b = train(TrainConfig(**base, probe_every=0, ckpt_every=5), b_dir, show_progress=False)
    for (k, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert torch.equal(x, y), k
    assert load_model(b_dir).manifest["training"]["config"]["probe_every"] == 0
    with pytest.raises(ValueError, match="--lr"):
        train(TrainConfig(**{**base, "lr": 0.5}, probe_every=0), b_dir, show_progress=False)


def test_tiny_training_with_comm_dropout_and_dagger(tmp_path):
    """Comm-dropout in the steps and in the DAgger games (played through sim.link's links)."""
    cfg = TrainConfig(iters=6, batch=8, dagger=1, dagger_games=1, n_max=3, probe_every=0, comm_dropout=0.5,
                      **TINY, **SCAN)
    train(cfg, tmp_path, show_progress=False)
    log = [json.loads(x) for x in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [r["dagger_round"] for r in log if "dagger_round" in r] == [0] and log[0]["added"] > 0
    assert load_model(tmp_path).manifest["comm_dropout"] == 0.5


def test_tiny_relay_trains_under_a_radio(tmp_path):
    """A relay trained with a spread of disc ranges: the radio masks its rounds and its DAgger games, and the
    manifest says what it is and what radio it saw."""
    cfg = TrainConfig(iters=4, batch=8, dagger=1, dagger_games=1, n_max=3, probe_every=0, relay=True, width=2,
                      radio="disc:0.3-2.0", rounds=2, **TINY, **SCAN)
    train(cfg, tmp_path, show_progress=False)
    m = load_model(tmp_path)
    assert m.relay and m.manifest["radio"] == {"model": "disc", "range": 0.3, "range_hi": 2.0}
    log = [json.loads(x) for x in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [r["added"] > 0 for r in log if "dagger_round" in r] == [True]


def test_radio_masks_what_training_delivers():
    from trainer.train import delivered, relay_rounds

    phi = np.array([[0.0, 0.3, np.pi], [0.0, 2.0, 4.0]])
    cfg = TrainConfig(radio="disc:0.5", relay=True, rounds=3)
    heard = delivered(cfg, 7, 0, phi).numpy()
    np.testing.assert_array_equal(heard[0], [[1, 1, 0], [1, 1, 0], [0, 0, 1]])  # 0.3 rad apart: chord 0.299
    np.testing.assert_array_equal(heard[1], np.eye(3, dtype=bool))  # 2 rad apart: chord 1.68
    assert delivered(TrainConfig(), 7, 0, phi) is None  # no radio, no dropout: everyone
    ks = {len(relay_rounds(cfg, it, 0, phi)) for it in range(40)}
    assert ks == {1, 2, 3}  # every depth from 1 to --rounds
    assert relay_rounds(TrainConfig(), 3, 0, phi) == []
    # A spread of ranges: every round of a state hears through that state's range, with its own losses.
    spread = TrainConfig(radio="disc:0.3-1.2", relay=True, rounds=3, comm_dropout=0.3, iters=100)
    phi = np.random.default_rng(0).uniform(0, 2 * np.pi, (64, 6))
    alone = TrainConfig(radio="disc:0.3-1.2")
    for it in range(5):
        for m in relay_rounds(spread, it, 1, phi):
            radio = delivered(alone, it, 1, phi).numpy()  # the radio alone: no losses, the games' ranges
            assert not (m.numpy() & ~radio).any()  # nothing beyond the state's range
        rounds = [m.numpy() for m in relay_rounds(spread, it, 1, phi)]
        if len(rounds) > 1:
            assert (rounds[0] != rounds[1]).any()  # each round its own losses
    with pytest.raises(ValueError, match="--radio"):
        check(TrainConfig(radio="disc:-1"))
    with pytest.raises(ValueError, match="--relay needs"):
        check(TrainConfig(relay=True, width=0))


def test_tiny_scan_trains_and_learns_a_bearing(tmp_path):
    """The shaped recipe: the action loss plus the bearing loss, which makes the message a sort key."""
    cfg = TrainConfig(iters=200, batch=32, dagger=1, dagger_games=2, n_max=4, lr=3e-3, probe_every=0,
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


def test_manifest_records_the_probes(tmp_path, monkeypatch):
    import trainer.train

    assert trainer.train.PROBE_SIZES == (3, 6, 9, 15)  # what a real run probes; here two small sizes do
    monkeypatch.setattr(trainer.train, "PROBE_SIZES", (2, 3))
    cfg = TrainConfig(arch="deepsets", bearing_loss=0.0, iters=20, batch=16, dagger=0, n_max=3, probe_every=10,
                      probe_games=2, **TINY)
    train(cfg, tmp_path, show_progress=False)
    ev = load_model(tmp_path).manifest["evaluation"]
    assert ev["seed"] == 777 and ev["games"] == 2 and ev["sizes"] == [2, 3]
    assert [p["it"] for p in ev["probes"]] == [10, 20]
    assert set(ev["probes"][0]["ratio"]) == {"2", "3"}
    assert all(0.0 <= r <= 2.0 for p in ev["probes"] for r in p["ratio"].values())


def test_bad_train_config(tmp_path):
    for cfg, flag in ((TrainConfig(width=9), "--width"), (TrainConfig(comm_dropout=1.5), "--comm-dropout"),
                      (TrainConfig(arch="lstm"), "--arch"), (TrainConfig(fov=90), "--fov"),
                      (TrainConfig(lr=0.0), "--lr"), (TrainConfig(dagger=-1), "--dagger"),
                      (TrainConfig(batch=2, groups=4), "--batch"),
                      (TrainConfig(arch="deepsets"), "--bearing-loss")):  # deepsets has no bearing
        with pytest.raises(ValueError, match=flag):
            train(cfg, tmp_path, show_progress=False)


def test_defaults_are_the_shipped_recipe():
    """TrainConfig's defaults, so `trainer train --fov 360 --width 1`, are what models/fov360-w1 was first trained
    with (it was then fine-tuned on larger teams, --init: sweeps/large-tune.toml)."""
    manifest = json.loads((REPO / "models" / "fov360-w1" / "manifest.json").read_text())
    run = manifest["training"]
    while "init" in run:
        run = run["init"]["training"]
    assert TrainConfig.from_dict(run["config"]) == TrainConfig()
    assert Config.from_dict(manifest["network"]) == Config()
    out = CliRunner().invoke(app, ["train", "--help"], terminal_width=200).output
    assert "shipped recipe" in out and "--arch deepsets" in out
    assert all(f"--{f.name.replace('_', '-')}" in out for f in fields(TrainConfig))  # every setting is an option


def test_train_command_stops_resumes_and_refuses_another_config(tmp_path):
    run, out = CliRunner(), tmp_path / "run"
    first = run.invoke(app, ["train", *CLI_TINY, "--out", str(out), "--minutes", "0"])
    assert first.exit_code == 0, first.output
    assert "stopped at 1/20" in first.output
    assert torch.load(out / "ckpt.pt", weights_only=False)["it"] < 20
    second = run.invoke(app, ["train", *CLI_TINY, "--out", str(out)])
    assert second.exit_code == 0, second.output
    assert torch.load(out / "ckpt.pt", weights_only=False)["it"] == 20
    m = load_model(out)
    assert m.manifest["arch"] == "scan" and m.manifest["training"]["iters"] == 20
    other = run.invoke(app, ["train", *CLI_TINY, "--out", str(out), "--hidden", "16"])
    assert other.exit_code == 2
    assert "different configuration" in other.output and "--hidden 8 there, 16 here" in other.output
    bad = run.invoke(app, ["train", *CLI_TINY, "--out", str(tmp_path / "bad"), "--width", "9"])
    assert bad.exit_code == 2 and "--width must be in [0, 7], got 9" in bad.output


def test_eval_jobs_play_the_same_games(tiny_relay, tmp_path):
    """trainer eval --jobs 2 (spawned workers, every other game each) gives the per-game results of one process,
    for a relay model under a radio with lossy links. Run as its own process, as users run it: a spawned pool
    leaves multiprocessing's resource tracker running until its parent exits."""
    import subprocess
    import sys

    out = []
    for jobs in (1, 2):
        p = tmp_path / f"j{jobs}.json"
        args = ["eval", "--model", str(tiny_relay), "--sizes", "3,5", "--games", "4", "--seed", "4", "--radio",
                "pathloss", "--drop", "0.2", "--jobs", str(jobs), "--json", str(p)]
        if jobs == 1:  # no pool: in this process (one interpreter and torch start-up fewer)
            r = CliRunner().invoke(app, args)
            assert r.exit_code == 0, r.output
        else:
            r = subprocess.run([sys.executable, "-m", "trainer.cli", *args], capture_output=True, text=True,
                               timeout=120)
            assert r.returncode == 0, r.stderr
        out.append(json.loads(p.read_text())["results"])
    assert out[0] == out[1]
    r = CliRunner().invoke(app, ["eval", "--model", "greedy", "--jobs", "0"])
    assert r.exit_code == 2 and "--jobs must be >= 1" in r.output


def test_stale_messages_are_what_was_said_then(net):
    """forward(stale=...): each receiver reads each sender's message of `age` steps ago: at age 0 it is the
    plain forward, at age 2 it is psi on the state of two steps ago, at -1 nothing is heard."""
    from trainer.data import past_obs

    rng = np.random.default_rng(4)
    B, A1, N, M = 4, 3, 5, 4
    phi, da, p, ia = random_states(rng, B * A1, N, M)
    hist = phi.reshape(B, A1, N), da.reshape(B, A1, N), p.reshape(B, A1, M, 2), ia.reshape(B, A1, M)
    b = label(*(x[:, 0] for x in hist), 360)
    past = past_obs(*hist, 360)
    eye = torch.eye(N, dtype=torch.bool).expand(B, N, N)
    with torch.no_grad():
        fresh = net(b.own, b.intr, b.intr_mask, b.agent_mask)
        got = net(b.own, b.intr, b.intr_mask, b.agent_mask, stale=past + (torch.zeros(B, N, N, dtype=torch.long),))
        torch.testing.assert_close(got, fresh)
        age = torch.where(eye, 0, 2)
        got = net(b.own, b.intr, b.intr_mask, b.agent_mask, stale=past + (age,))
        then = torch.round(net.message(net.perceive(*(x[:, 2] for x in past))[0]) * 255) / 255  # (B, N, w)
        now = torch.round(net.message(net.perceive(b.own, b.intr, b.intr_mask)[0]) * 255) / 255
        team = torch.where(eye.unsqueeze(-1), now.unsqueeze(1), then.unsqueeze(1))  # (B, recv, send, w)
        K = B * N
        want = net.mu(b.own.reshape(K, 2), b.intr.reshape(K, M, 2), b.intr_mask.reshape(K, M),
                      team.reshape(K, N, -1), torch.ones(K, N, dtype=torch.bool)).reshape(B, N, 3)
        torch.testing.assert_close(got, want)
        assert not torch.allclose(got, fresh)  # the old messages changed something
        none = net(b.own, b.intr, b.intr_mask, b.agent_mask, stale=past + (torch.where(eye, 0, -1),))
        torch.testing.assert_close(none, net(b.own, b.intr, b.intr_mask, b.agent_mask, heard=eye))


def test_training_ages_follow_the_link_model():
    """A latency of L ms at T ms a tick is read ceil(L / T) steps late, never before the game began, and the
    draws are seeded (the same step gives the same ages)."""
    from trainer.train import ages

    played = np.ones((6, 11), bool)
    played[0, 3:] = False  # a state 2 steps into its game
    a = ages(TrainConfig(latency_ms="100", tick_ms=20), 5, 0, played, 4).numpy()
    off = ~np.eye(4, dtype=bool)
    assert (a[:, ~off] == 0).all() and (a[1:][:, off] == 5).all()
    assert (a[0][off] == -1).all()  # 5 steps ago is before this game's start
    lossy = TrainConfig(latency_ms="0-200", jitter_ms=10, comm_dropout=0.3)
    b, c = (ages(lossy, 7, 1, np.ones((64, 11), bool), 5) for _ in range(2))
    assert torch.equal(b, c) and b.max() <= 10
    clean = ages(TrainConfig(latency_ms="0-200", jitter_ms=10), 7, 1, np.ones((64, 11), bool), 5)
    heard = b >= 0
    assert (b[heard] >= clean[heard]).all() and (b[heard] > clean[heard]).any()  # a lost message: an older one
    spread = {int(ages(TrainConfig(latency_ms="0-200"), it, 0, played[1:], 3)[0, 0, 1]) for it in range(30)}
    assert len(spread) > 4  # every step its own latency in the range
    for bad in ("fast", "200-100", "-5"):
        with pytest.raises(ValueError, match="--latency-ms"):
            check(TrainConfig(latency_ms=bad))
    with pytest.raises(ValueError, match="--radio"):
        check(TrainConfig(latency_ms="100", radio="disc:1.0"))


def test_visited_keeps_each_states_history():
    from trainer.data import visited

    res = play(initial_states(3, 5, np.arange(2)), greedy, record=True)
    now = visited(res.traj, every=4)
    phi, _, p, _, phi_h, _, p_h, _, played = visited(res.traj, every=4, history=3)
    np.testing.assert_array_equal(phi, now[0])
    np.testing.assert_array_equal(phi_h[:, 0], phi)
    assert phi_h.shape == (len(phi), 4, 3) and p_h.shape == (len(phi), 4, 3, 2)
    assert not played[0, 1:].any() and played[0, 0]  # the first kept state is a game's start
    k = 2  # kept states go by step, then game: the third is step 4 of game 0, with steps 4, 3, 2, 1
    np.testing.assert_array_equal(phi_h[k], res.traj["phi"][[4, 3, 2, 1], 0])
    assert played[k].all()


def test_stale_fine_tuning_starts_from_a_model(tmp_path):
    """--init: the run starts at that model's weights (a DAgger round at step 0, on stale messages), and a
    model with another network is refused."""
    from trainer.train import start_from

    src = tmp_path / "src"
    train(TrainConfig(iters=2, batch=8, dagger=0, n_max=3, probe_every=0, **TINY, **SCAN), src, show_progress=False)
    cfg = TrainConfig(iters=3, batch=8, dagger=1, dagger_games=1, n_max=3, probe_every=0, init=str(src),
                      latency_ms="0-100", max_age=4, **TINY, **SCAN)
    net = TeamNet(cfg.model_config())
    start_from(net, cfg)
    for (k, x), (_, y) in zip(net.state_dict().items(), load_shipped(src).state_dict().items(), strict=True):
        assert torch.equal(x, y), k
    train(cfg, tmp_path / "ft", show_progress=False)
    log = [json.loads(x) for x in (tmp_path / "ft" / "log.jsonl").read_text().splitlines()]
    assert log[0]["it"] == 0 and log[0]["added"] > 0
    tr = load_model(tmp_path / "ft").manifest["training"]
    assert tr["config"]["latency_ms"] == "0-100"
    base = load_model(src).manifest["training"]
    assert tr["init"] == {"model": str(src), "training": base,  # the manifest keeps what the start was and cost
                          "evaluation": load_model(src).manifest["evaluation"]}
    assert tr["cpu_s_with_init"] == pytest.approx(tr["cpu_s"] + base["cpu_s"], abs=0.11)
    with pytest.raises(ValueError, match="another network"):
        train(TrainConfig(iters=1, init=str(src), n_max=3, hidden=16, feat=12, layers=2, **SCAN),
              tmp_path / "bad", show_progress=False)
    with pytest.raises(ValueError, match="--init"):
        check(TrainConfig(init=str(tmp_path / "nothing")))


def test_max_agents_caps_the_states_of_a_large_group():
    """--max-agents: a group of n defenders holds min(batch / groups, max_agents // n) states, at least one,
    from random placements and from the DAgger pool alike."""
    from trainer.data import Pool
    from trainer.train import group_size

    cfg = TrainConfig(batch=256, groups=4, max_agents=576)
    assert [group_size(cfg, n) for n in (1, 9, 10, 30, 60, 600)] == [64, 64, 57, 19, 9, 1]
    assert group_size(TrainConfig(batch=256, groups=4), 60) == 64  # 0: no cap
    pool = Pool()
    for n in (3, 30):
        pool.add(np.zeros((100, n)), np.ones((100, n), bool))
    rng = np.random.default_rng(0)
    got = {s[0].shape[1]: s[0].shape[0] for s in (pool.sample(rng, lambda n: group_size(cfg, n), {3: 1, 30: 1})
                                                  for _ in range(20))}
    assert got == {3: 64, 30: 19}
