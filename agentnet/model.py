"""Load an exported model folder (psi.pt, mu.pt, manifest.json) with torch alone.

The manifest follows agentnet.manifest, the format's one declaration. Every way a folder can be wrong
ends in ModelError with a message that names the folder and the problem, so a daemon or an evaluation
fails before it starts, not mid-game.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch

from agentnet.manifest import check


class ModelError(ValueError):
    """A model folder that cannot be used."""


@dataclass
class Model:
    path: Path
    psi: torch.jit.ScriptModule
    mu: torch.jit.ScriptModule
    manifest: dict

    @property
    def width(self) -> int:
        return int(self.manifest["width"])

    @property
    def fov(self) -> int:
        return int(self.manifest["fov"])

    @property
    def relay(self) -> bool:
        """psi also takes the messages heard the step before (a manifest without the field: it does not)."""
        return bool(self.manifest.get("relay", False))


def load_model(path: str | Path, width: int | None = None) -> Model:
    """Load and validate `path`. `width`, if given, must match the manifest."""
    path = Path(path)
    if not path.is_dir():
        raise ModelError(f"model folder {path} does not exist (expected psi.pt, mu.pt, manifest.json)")
    for name in ("psi.pt", "mu.pt", "manifest.json"):
        if not (path / name).is_file():
            raise ModelError(f"model folder {path} has no {name}")
    try:
        manifest = json.loads((path / "manifest.json").read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ModelError(f"{path / 'manifest.json'} is not valid JSON: {e}") from None
    if bad := check(manifest):  # the export format's own rules (agentnet.manifest), as the writer checks them
        raise ModelError(f"{path / 'manifest.json'}: {'; '.join(bad)}")
    w = manifest["width"]
    if width is not None and width != w:
        raise ModelError(f"width mismatch: {path} was trained with width {w}, but {width} was requested")
    mods = {}
    for name in ("psi", "mu"):
        try:
            mods[name] = torch.jit.load(str(path / f"{name}.pt"), map_location="cpu").eval()
        except Exception as e:  # torch raises RuntimeError or ValueError for corrupt archives
            raise ModelError(f"{path / (name + '.pt')} is not a loadable TorchScript file: {e}") from None
    # One probe call, so a wrong module fails here with its shapes, not in the first game.
    own = torch.tensor([[1.0, 0.0]])
    intr = torch.tensor([[[2.0, 0.0]]])
    seen = torch.tensor([[True]])
    try:
        with torch.no_grad():
            if manifest.get("relay", False):
                msg = mods["psi"](own, intr, seen, torch.zeros(1, 1, w, dtype=torch.uint8), torch.tensor([[True]]))
            else:
                msg = mods["psi"](own, intr, seen)
            if msg.dtype != torch.uint8 or tuple(msg.shape) != (1, w):
                raise ModelError(f"{path / 'psi.pt'} returned {msg.dtype} {tuple(msg.shape)}, "
                                 f"expected uint8 (1, {w}) as the manifest says")
            act = mods["mu"](own, intr, seen, msg.unsqueeze(1), torch.tensor([[True]]))
            if act.dtype != torch.int64 or tuple(act.shape) != (1,):
                raise ModelError(f"{path / 'mu.pt'} returned {act.dtype} {tuple(act.shape)}, expected int64 (1,)")
    except ModelError:
        raise
    except Exception as e:
        raise ModelError(f"{path}: psi/mu do not follow the export contract: {e}") from None
    return Model(path, mods["psi"], mods["mu"], manifest)
