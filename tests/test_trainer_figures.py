"""`trainer eval --json` then `trainer figures`: every figure is drawn from real (tiny) results."""

import json

import torch
from typer.testing import CliRunner

from trainer.cli import app
from trainer.export import export_model
from trainer.figures import size_lines
from trainer.model import Config, TeamNet

TINY = dict(hidden=12, feat=12, layers=2)


def test_eval_json_then_figures(tmp_path):
    models, results, out = tmp_path / "models", tmp_path / "results", tmp_path / "figs"
    torch.manual_seed(0)
    probes = {"kind": "probe", "seed": 777, "games": 2, "sizes": [3, 6, 9, 15],
              "probes": [{"it": k, "wall_s": 60.0 * k, "ratio": {"3": 0.9, "6": 0.8, "9": 0.7, "15": 0.6}}
                         for k in (1, 2)]}
    export_model(TeamNet(Config(width=1, fov=360, **TINY)), models / "fov360-w1", {"evaluation": probes})
    export_model(TeamNet(Config(width=2, fov=180, **TINY)), models / "fov180-w2")
    run = CliRunner().invoke
    evals = [("sizes_expert", ["--model", "expert"]),
             ("sizes_fov360-w1", ["--model", str(models / "fov360-w1")]),
             ("width_fov360_w1", ["--model", str(models / "fov360-w1")]),
             ("width_fov180_w2", ["--model", str(models / "fov180-w2")]),
             ("drop_fov360-w1_0", ["--model", str(models / "fov360-w1")]),
             ("drop_fov360-w1_0.5", ["--model", str(models / "fov360-w1"), "--drop", "0.5"]),
             ("radio_greedy", ["--model", "greedy"]),
             ("radio_flood_0.7", ["--model", "flood", "--radio", "disc:0.7"]),
             ("radio_fov360-w1_0.7", ["--model", str(models / "fov360-w1"), "--radio", "disc:0.7"]),
             ("radio_fov360-w1_2.0", ["--model", str(models / "fov360-w1"), "--radio", "disc:2.0"]),
             ("latency_fov360-w1_0", ["--model", str(models / "fov360-w1"), "--max-age", "3"]),
             ("latency_fov360-w1_60", ["--model", str(models / "fov360-w1"), "--latency-ms", "60", "--max-age", "3"])]
    for name, args in evals:
        r = run(app, ["eval", *args, "--sizes", "2,3", "--games", "2", "--seed", "5",
                      "--json", str(results / f"{name}.json")])
        assert r.exit_code == 0, r.output
    saved = json.loads((results / "drop_fov360-w1_0.5.json").read_text())
    assert saved["drop"] == 0.5 and saved["width"] == 1 and [x["n"] for x in saved["results"]] == [2, 3]
    assert {"command", "commit", "date", "machine"} <= set(saved["provenance"])  # sim.report.write_results
    # a coarse action map: the figure's code is the same at any grid
    r = run(app, ["figures", "--results", str(results), "--models", str(models), "--out", str(out), "--grid", "21"])
    assert r.exit_code == 0, r.output
    names = {p.name for p in out.iterdir()}
    assert json.loads((results / "radio_flood_0.7.json").read_text())["radio"] == {"model": "disc", "range": 0.7}
    assert {"captures_vs_size.png", "captures_vs_width.png", "captures_vs_drop.png", "training_progress.png",
            "captures_vs_radio.png", "captures_vs_latency.png",
            "messages_fov360-w1.png", "actions_fov360-w1.png", "messages_fov180-w2.png"} <= names
    assert all((out / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for n in names)


def test_figures_without_results_is_a_clear_error(tmp_path):
    r = CliRunner().invoke(app, ["figures", "--results", str(tmp_path), "--models", str(tmp_path),
                                 "--out", str(tmp_path / "f")])
    assert r.exit_code != 0
    assert "no eval results" in r.output


def test_the_size_figure_draws_each_model_folder_by_name(tmp_path):
    """sizes_<model>.json is the model's line whatever path it was evaluated from; an earlier evaluation of the same
    path (sizes_<model>-n9.json) is left out, so the legend names only what ships."""
    (tmp_path / "fov360-w1").mkdir()
    res = [{"_file": "sizes_expert.json", "model": "expert"},
           {"_file": "sizes_fov360-w1.json", "model": "/root/runs/large-360"},
           {"_file": "sizes_fov360-w1-n9.json", "model": "models/fov360-w1"},
           {"_file": "sizes_greedy180.json", "model": "greedy"},
           {"_file": "width_fov360_w1.json", "model": "models/fov360-w1"}]
    assert [r["model"] for r in size_lines(res, tmp_path)] == ["expert", "fov360-w1", "greedy"]
