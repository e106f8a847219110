"""The radio (sim.radio): its formulas, its seeded draws, its settings, the baselines and the relays under it,
and the runtime's radio against trainer eval's with real processes."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
import torch
from conftest import REPO
from typer.testing import CliRunner

from agentnet.launcher import launch
from agentnet.model import load_model
from agentnet.scenario import ScenarioError, parse
from sim.baselines import engineered, flood
from sim.radio import RadioSpec, TeamRadio, chord, into, packet_error, rx_power_dbm
from sim.radio import parse as radio_parse
from sim.rollout import rollout
from trainer.cli import app as trainer_app
from trainer.evaluate import team_policy

PATHLOSS = RadioSpec("pathloss")


def _angles(B: int, n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0, 2 * np.pi, (B, n))


def test_disc_delivers_exactly_within_range():
    phi = _angles(50, 9)
    d = chord(phi[:, :, None], phi[:, None, :])
    for R in (0.0, 0.35, 0.7, 1.0, 2.0):
        heard = TeamRadio(radio_parse(f"disc:{R}"), 3, np.arange(50), 9, 1).heard(0, phi)
        np.testing.assert_array_equal(heard, (d <= R) | np.eye(9, dtype=bool))
    assert TeamRadio(radio_parse("disc:2"), 3, np.arange(50), 9, 1).heard(7, phi).all()  # 2 = the diameter


def test_a_disc_spread_gives_each_game_its_own_range_within_bounds():
    r = TeamRadio(radio_parse("disc:0.3-2.0"), 1, np.arange(400), 3, 1).r.ravel()
    assert 0.3 <= r.min() and r.max() <= 2.0 and r.std() > 0.4
    again = TeamRadio(radio_parse("disc:0.3-2.0"), 1, np.arange(100, 200), 3, 1).r.ravel()
    np.testing.assert_array_equal(again, r[100:200])  # a game's range depends on its index, not the batch


def test_chord_distance():
    assert chord(0.0, np.pi) == pytest.approx(2.0)
    assert chord(0.1, 0.1 + np.pi / 3) == pytest.approx(1.0)  # 60 degrees apart: the radius
    assert chord(-0.2, 2 * np.pi - 0.2) == pytest.approx(0.0, abs=1e-12)


def test_packet_error_rate_against_values_worked_by_hand():
    # d = 1 game unit = 500 m: rx = 27 - (40 + 25 log10 500) = -80.474 dBm, SNR = 9.526 dB = 8.967,
    # BER = erfc(sqrt(8.967)) = erfc(2.9945) = 2.2948e-05, a 1 + 16 byte frame: 136 bits,
    # PER = 1 - (1 - 2.2948e-05)^136 = 3.116e-03.
    assert rx_power_dbm(PATHLOSS, 1.0) == pytest.approx(-80.4742, abs=1e-4)
    assert packet_error(PATHLOSS, 1.0, 1) == pytest.approx(3.116e-3, rel=2e-3)
    # The formula written out once more, at other distances, widths and shadowing.
    for d, w, shadow in ((0.5, 1, 0.0), (1.2, 2, -3.0), (1.6, 1, 4.0), (2.0, 7, 0.0)):
        rx = 27 - (40 + 10 * 2.5 * math.log10(d * 500)) + shadow
        ber = math.erfc(math.sqrt(10 ** ((rx + 90) / 10)))
        assert packet_error(PATHLOSS, d, w, shadow) == pytest.approx(1 - (1 - ber) ** (8 * (w + 16)), rel=1e-9,
                                                                     abs=1e-15)
    assert packet_error(PATHLOSS, 1.3, 7) > packet_error(PATHLOSS, 1.3, 1)  # a longer frame fails more often


def test_pathloss_delivery_falls_with_distance():
    B, n = 400, 9
    phi = _angles(B, n, 1)
    heard = TeamRadio(PATHLOSS, 0, np.arange(B), n, 1).heard(5, phi)
    d = chord(phi[:, :, None], phi[:, None, :])
    off = ~np.eye(n, dtype=bool)[None].repeat(B, 0)
    frac = [heard[off & (d >= lo) & (d < lo + 0.25)].mean() for lo in np.arange(0, 2, 0.25)]
    assert frac[0] > 0.98 and frac[-1] < 0.4
    assert all(a > b for a, b in zip(frac, frac[1:], strict=False)), frac


def test_radio_draws_are_seeded_and_per_message():
    phi = _angles(20, 6, 2)
    a = TeamRadio(PATHLOSS, 11, np.arange(20), 6, 1)
    np.testing.assert_array_equal(a.heard(3, phi), TeamRadio(PATHLOSS, 11, np.arange(20), 6, 1).heard(3, phi))
    assert (a.heard(3, phi) != TeamRadio(PATHLOSS, 12, np.arange(20), 6, 1).heard(3, phi)).any()  # seed
    assert (a.heard(3, phi) != a.heard(4, phi)).any()  # step
    rows = np.array([4, 9, 17])
    np.testing.assert_array_equal(a.heard(3, phi[rows], rows), a.heard(3, phi)[rows])  # a subset of the games
    d = chord(phi[:, :, None], phi[:, None, :])
    full = a.heard(3, phi)
    for g, r in ((0, 1), (5, 4), (19, 2), (7, 3)):  # the runtime's one-receiver view
        dist, ok = into(PATHLOSS, 11, g, 3, r, phi[g], 1)
        np.testing.assert_allclose(dist, d[g, r])
        np.testing.assert_array_equal(ok, full[g, r])
    spread = radio_parse("disc:0.3-2.0")
    for g in (0, 3, 11):
        np.testing.assert_array_equal(into(spread, 11, g, 3, 2, phi[g], 1)[1],
                                      TeamRadio(spread, 11, np.arange(20), 6, 1).heard(3, phi)[g, 2])


@pytest.mark.parametrize("spec, says", [
    ({"model": "disc", "range": -0.5}, "radio.range must be >= 0"),
    ({"model": "cone", "range": 1.0}, "radio.model must be one of disc, pathloss"),
    ({"model": "disc"}, "radio.range is missing"),
    ({"range": 1.0}, "radio.model is missing"),
    ({"model": "pathloss", "unit_m": 0}, "radio.unit_m must be > 0"),
    ({"model": "pathloss", "shadow_db": -1}, "radio.shadow_db must be >= 0"),
    ({"model": "pathloss", "gain": 3}, "radio.gain is not a radio setting"),
    ({"model": "pathloss", "tx_power_dbm": "high"}, "radio.tx_power_dbm must be a finite number"),
    ({"model": "disc", "range": 1.0, "range_hi": 0.5}, "radio.range_hi must be >= range"),
])
def test_bad_radio_settings_are_named(spec, says):
    with pytest.raises(ValueError, match=says):
        RadioSpec.from_dict(spec)


@pytest.mark.parametrize("text, says", [
    ("disc:-1", "range must be >= 0"), ("disc", "disc:R or disc:LO-HI"), ("cone:1", "must be disc:R"),
    ("pathloss:unit_m", "name=value"), ("pathloss:nope=1", "not a radio setting"),
])
def test_bad_radio_spellings_are_named(text, says):
    with pytest.raises(ValueError, match=says):
        radio_parse(text)
    r = CliRunner().invoke(trainer_app, ["eval", "--model", "greedy", "--sizes", "2", "--games", "1", "--radio", text])
    assert r.exit_code == 2 and says.split()[0] in r.output


def test_spellings_round_trip():
    for text in ("disc:0.7", "disc:0.3-2", "pathloss", "pathloss:shadow_db=4,unit_m=300"):
        assert radio_parse(text).label() == text
        assert RadioSpec.from_dict(radio_parse(text).to_dict()) == radio_parse(text)


def test_baselines_under_the_radio():
    everyone = rollout(6, 4, 6, policy=engineered).captures
    np.testing.assert_array_equal(rollout(6, 4, 6, policy=engineered, radio=radio_parse("disc:2")).captures, everyone)
    np.testing.assert_array_equal(rollout(6, 4, 6, policy=flood, radio=radio_parse("disc:2")).captures, everyone)
    # Out of everyone's reach there is nothing to relay: flood is engineered.
    alone = radio_parse("disc:0")
    np.testing.assert_array_equal(rollout(6, 4, 6, policy=flood, radio=alone).captures,
                                  rollout(6, 4, 6, policy=engineered, radio=alone).captures)


def test_flood_relays_news_over_several_hops():
    """A chain under a disc radio: defenders 0.5 rad apart (neighbours 0.495 apart) with a range of 0.6, so each
    hears only its neighbours and news of defender 0 must cross k hops to reach defender k. Flood's tables
    (its memory) hold each teammate's 1-byte angle as it was k - 1 steps ago, from step k - 1 on."""
    from sim.baselines import quantize_angle
    from sim.game import initial_states
    from sim.observe import observe

    n = 5
    s = initial_states(n, 2, [0])
    s.phi = np.array([[0.5 * k for k in range(n)]])  # the chain, held still: each step sees the same radio
    radio = TeamRadio(radio_parse("disc:0.6"), 0, np.array([0]), n, 1)
    hops = np.abs(np.arange(n)[:, None] - np.arange(n)[None, :])  # (receiver, about)
    mem: dict = {}
    for t in range(n + 1):
        heard = radio.heard(t, s.phi)
        np.testing.assert_array_equal(heard[0], hops <= 1)  # the geometry: only neighbours hear each other
        obs = observe(s.phi, s.d_alive, s.p, s.i_alive, 360)
        obs.heard, obs.step, obs.memory = heard, t, mem
        flood(obs)
        known_t = mem["flood_t"][0]  # (agent, about): the step each teammate's angle dates from, -1: unknown
        want = np.where(hops <= t + 1, t - np.maximum(hops - 1, 0), -1)
        want[hops == 0] = t  # its own: now
        np.testing.assert_array_equal(known_t, want, err_msg=f"step {t}")
        levels = quantize_angle(s.phi[0])  # what was said about each teammate, 1 byte, from however far
        far = (hops >= 1) & (known_t >= 0)
        np.testing.assert_allclose(mem["flood_phi"][0][far], (levels * (2 * np.pi / 256))[None].repeat(n, 0)[far])
    assert known_t[0, n - 1] == known_t[n - 1, 0] == n - (n - 2)  # 4 hops apart: at step 5, as of step 2


def test_a_relay_psi_reads_what_was_heard_the_step_before(tiny_relay):
    m = load_model(tiny_relay)
    assert m.relay and m.manifest["relay"] is True
    own = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    intr = torch.tensor([[[2.0, 0.0]], [[0.0, 2.0]]])
    seen = torch.ones(2, 1, dtype=torch.bool)
    none = m.psi(own, intr, seen, torch.zeros(2, 0, 2, dtype=torch.uint8), torch.zeros(2, 0, dtype=torch.bool))
    msgs = torch.tensor([[[200, 10], [3, 250]], [[90, 90], [0, 0]]], dtype=torch.uint8)
    masked = m.psi(own, intr, seen, msgs, torch.zeros(2, 2, dtype=torch.bool))
    assert torch.equal(none, masked)  # a masked message is not there
    heard = m.psi(own, intr, seen, msgs, torch.ones(2, 2, dtype=torch.bool))
    assert not torch.equal(heard, none)
    swapped = m.psi(own, intr, seen, msgs.flip(1), torch.ones(2, 2, dtype=torch.bool))
    assert torch.equal(heard, swapped)  # in any order


def test_models_before_relays_load_as_non_relays(tiny_model, tmp_path):
    shutil.copytree(tiny_model, tmp_path / "m")
    manifest = json.loads((tmp_path / "m" / "manifest.json").read_text())
    manifest.pop("relay")
    (tmp_path / "m" / "manifest.json").write_text(json.dumps(manifest))
    assert not load_model(tmp_path / "m").relay
    assert not load_model(REPO / "models" / "fov360-w1").relay  # shipped before relays: no field
    manifest["relay"] = "yes"
    (tmp_path / "m" / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="relay must be true or false"):
        load_model(tmp_path / "m")


def test_bad_radio_in_a_scenario_is_named(tiny_model):
    base = {"model": str(tiny_model), "n": 3}
    for radio, says in (({"model": "disc", "range": -1}, "radio.range must be >= 0"),
                        ("disc:", "disc:R or disc:LO-HI"), ({"model": "disc"}, "radio.range is missing")):
        with pytest.raises(ScenarioError, match=says):
            parse({**base, "radio": radio}, "bad.toml")
    with pytest.raises(ScenarioError, match=r"sweep.radio\[1\]"):
        parse({**base, "sweep": {"radio": ["disc:1", "disc:-2"]}}, "bad.toml")


def test_lockstep_with_radio_and_relays_plays_trainer_evals_games(tiny_relay, team, no_leaks):
    """Real agent processes (a relay model), a disc and a path-loss radio on top of lossy links: the same
    games as trainer eval with the same radio and drop, step for step."""
    n, games, seed = 5, 2, 3
    radios = ["disc:0.9", "pathloss:unit_m=700"]
    sc = parse({"model": str(tiny_relay), "team": team, "n": n, "games": games, "seed": seed,
                "link": {"drop": 0.2}, "sweep": {"radio": radios}, "processes": [[0, 1, 2], [3, 4]]}, f"{team}.toml")
    rep = launch(sc, record=True)
    m = load_model(tiny_relay)
    for run, text in zip(rep["runs"], radios, strict=True):
        bins = run["radio"]["by_distance"]
        assert sum(b["expected"] for b in bins) > 0 and run["drops"].get("radio", 0) > 0
        near, far = bins[0]["fraction"], [b["fraction"] for b in bins if b["fraction"] is not None][-1]
        assert near > far
        res = rollout(n, seed, indices=range(games), policy=team_policy(m.psi, m.mu, True, 2), fov=m.fov,
                      record=True, link=sc.link, radio=radio_parse(text), width=2)
        assert [g["policy"] for g in run["results"][0]["per_game"]] == res.captures.tolist()
        np.testing.assert_array_equal(run["traj"]["phi"], res.traj["phi"])
        # ... and not the games of a team whose psi ignores what it heard before
        blind = rollout(n, seed, indices=range(games), policy=_no_relay(m), fov=m.fov, record=True, link=sc.link,
                        radio=radio_parse(text), width=2)
        assert blind.traj["phi"].shape != res.traj["phi"].shape or not np.array_equal(blind.traj["phi"],
                                                                                      res.traj["phi"])
    # The disc's report by distance: each bin is [lo, hi) in game units. Within 0.9 only the links' 20 % drop
    # loses messages; past it none is ever read, though they were awaited.
    disc = json.loads(json.dumps(rep["runs"][0]["radio"]))["by_distance"]  # as a results file holds it
    assert [b["d"] for b in disc] == [[0.25 * k, 0.25 * (k + 1)] for k in range(8)]
    inside = [b for b in disc if b["d"][1] <= 0.9 and b["expected"]]
    outside = [b for b in disc if b["d"][0] >= 0.9 and b["expected"]]
    assert inside and outside
    assert all(0.6 < b["fraction"] <= 1.0 for b in inside), inside
    assert all(b["delivered"] == 0 for b in outside), outside


def _no_relay(m):
    """The relay model with psi fed no messages at all: what a runtime that forgot the relay would play."""
    def psi(own, intr, seen, msgs, mask):
        return m.psi(own, intr, seen, msgs[:, :0], mask[:, :0])
    return team_policy(psi, m.mu, True, 2)


def test_agentnet_run_radio_and_its_no_positions_fallback(tiny_model, team, monkeypatch, no_leaks):
    """`agentnet run --radio disc:0.5` (each agent process's own option; the scenario names no radio) plays the
    games trainer eval plays under that radio. Then the same launch with observations that carry no team
    positions (a simulator before the radio): each agent counts a no_positions drop for every tick it plays,
    keeps running, and reads every message, so the games are those without a radio."""
    from agentnet import wire
    from agentnet.forkserver import ForkServer

    spawn = ForkServer.spawn

    def with_radio(self, argv, log):  # every agent process gets --radio on its command line
        return spawn(self, [*argv, "--radio", "disc:0.5"] if argv[0] == "run" else argv, log)

    monkeypatch.setattr(ForkServer, "spawn", with_radio)
    n, games, seed = 4, 1, 3
    m = load_model(tiny_model)

    def play(**kw):
        return rollout(n, seed, indices=range(games), policy=team_policy(m.psi, m.mu), fov=m.fov, record=True,
                       width=m.width, **kw)

    rep = launch(parse({"model": str(tiny_model), "team": f"{team}-r", "n": n, "games": games, "seed": seed,
                        "agents_per_process": 2}, "r.toml"), record=True)
    ref = play(radio=radio_parse("disc:0.5"))
    np.testing.assert_array_equal(rep["traj"]["phi"], ref.traj["phi"])
    assert rep["drops"].get("radio", 0) > 0 and "no_positions" not in rep["drops"]
    assert rep["radio"]["configured"] is None  # the agents' own option, not the scenario's

    pack = wire.pack_obs
    monkeypatch.setattr(wire, "pack_obs", lambda *a: pack(*a[:7]))  # the simulator sends no team positions
    rep = launch(parse({"model": str(tiny_model), "team": f"{team}-p", "n": n, "games": games, "seed": seed,
                        "agents_per_process": 2}, "p.toml"), record=True)
    steps = [g["steps"] for g in rep["results"][0]["per_game"]]
    played = sum(int(rep["traj"]["d_alive"][:s, g].sum()) for g, s in enumerate(steps))  # (agent, tick) in play
    assert rep["drops"].get("no_positions") == played
    assert rep["drops"].get("radio", 0) == 0 and rep["missing_acts"] == {} and rep["malformed"] == 0
    assert rep["agent_exit_codes"] == {str(i): 0 for i in range(n)}
    np.testing.assert_array_equal(rep["traj"]["phi"], play().traj["phi"])
