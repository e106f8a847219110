"""Export a finished training run again with the current export code: same weights, same manifest
(training and evaluation records kept), new psi.pt / mu.pt. Checks that the new files act exactly as the
old ones on random observations before it replaces anything.

    python scripts/reexport.py runs/fov360-w1 --out models/fov360-w1
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch

from agentnet.model import load_model
from sim.game import initial_states
from sim.observe import observe
from trainer.export import export_model
from trainer.model import TeamNet
from trainer.train import TrainConfig


def same_actions(a: Path, b: Path, n: int = 9, games: int = 64) -> bool:
    """Both folders' psi and mu on the same observations (every agent hears every teammate), all games in
    one call and one game per call."""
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
    # Game by game too: a call for a few agents (a robot, a container) takes other inference paths.
    for g in range(0, K, n):
        args = own[g:g + n], intr[g:g + n], seen[g:g + n]
        got = team[g:g + n], heard[g:g + n]
        if not (torch.equal(ma.psi(*args), mb.psi(*args)) and torch.equal(ma.mu(*args, *got), mb.mu(*args, *got))):
            return False
    return True


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a training run folder holding ckpt.pt and manifest.json")
    ap.add_argument("--out", type=Path, help="where to write (default: the run folder itself)")
    a = ap.parse_args()
    ckpt, man = a.run / "ckpt.pt", a.run / "manifest.json"
    if not ckpt.exists() or not man.exists():
        raise SystemExit(f"{a.run} holds no finished run (needs ckpt.pt and manifest.json)")
    st = torch.load(ckpt, weights_only=False)
    net = TeamNet(TrainConfig(**st["cfg"]).model_config())
    net.load_state_dict(st["net"])
    manifest = json.loads(man.read_text())
    extra = {k: manifest[k] for k in ("training", "evaluation") if k in manifest}
    with tempfile.TemporaryDirectory() as tmp:
        new = export_model(net.eval(), Path(tmp) / "model", extra)
        if not same_actions(a.run, new):
            raise SystemExit("the new export does not act as the old one; nothing replaced")
        out = a.out or a.run
        out.mkdir(parents=True, exist_ok=True)
        for f in ("psi.pt", "mu.pt", "manifest.json"):
            shutil.copy(new / f, out / f)
    print(f"re-exported {a.run} into {out}: same messages and actions on {64 * 9} observations "
          "(in one call and game by game)")


if __name__ == "__main__":
    main()
