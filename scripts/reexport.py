"""Export a model again with the current export code: same weights, same manifest (training and evaluation
records kept), new psi.pt / mu.pt. The weights come from a training run's ckpt.pt, or, for a folder that
holds only the exported files (models/*), out of its psi.pt and mu.pt (trainer.export.load_shipped). Checks
that the new files act exactly as the old ones (trainer.export.same_actions) before it replaces anything.

    python scripts/reexport.py runs/fov360-w1 --out models/fov360-w1
    python scripts/reexport.py models/fov360-w1
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import torch

from trainer.export import export_model, load_shipped, same_actions
from trainer.model import TeamNet
from trainer.train import TrainConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a finished training run (ckpt.pt, manifest.json) or a model folder")
    ap.add_argument("--out", type=Path, help="where to write (default: the folder itself)")
    ap.add_argument("--games", type=int, default=64, help="9 vs 9 games of the check")
    a = ap.parse_args()
    ckpt, man = a.run / "ckpt.pt", a.run / "manifest.json"
    if not man.exists():
        raise SystemExit(f"{a.run} holds no manifest.json")
    if ckpt.exists():
        st = torch.load(ckpt, weights_only=False)
        net = TeamNet(TrainConfig.from_dict(st["cfg"]).model_config())
        net.load_state_dict(st["net"])
    else:
        net = load_shipped(a.run)
    manifest = json.loads(man.read_text())
    extra = {k: manifest[k] for k in ("training", "evaluation") if k in manifest}
    with tempfile.TemporaryDirectory() as tmp:
        new = export_model(net.eval(), Path(tmp) / "model", extra)
        if not same_actions(a.run, new, games=a.games):
            raise SystemExit("the new export does not act as the old one; nothing replaced")
        out = a.out or a.run
        out.mkdir(parents=True, exist_ok=True)
        for f in ("psi.pt", "mu.pt", "manifest.json"):
            shutil.copy(new / f, out / f)
    print(f"re-exported {a.run} into {out}: same messages and actions on {a.games * 9} observations "
          "(in one call and game by game)")


if __name__ == "__main__":
    main()
