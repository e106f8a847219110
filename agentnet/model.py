"""Load an exported model folder (psi.pt, mu.pt, manifest.json) with torch alone.

The manifest follows agentnet.manifest, the format's one declaration. Every way a folder can be wrong
ends in ModelError with a message that names the folder and the problem, so a daemon or an evaluation
fails before it starts, not mid-game.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import torch

from agentnet.manifest import check


class ModelError(ValueError):
    """A model folder that cannot be used."""


log = logging.getLogger("agentnet.model")


@dataclass
class Model:
    path: Path
    psi: torch.jit.ScriptModule  # or the compiled backend's psi and mu (agentnet.compiled.Policy), called alike
    mu: torch.jit.ScriptModule
    manifest: dict
    backend: str = "torchscript"  # what runs psi and mu: torchscript or compiled
    policy: object = None  # the compiled backend's Policy
    build: bool = True  # compile what is not built for this machine yet (False: auto, which runs TorchScript)

    def prepare(self, n: int) -> None:
        """Ready psi and mu for teams of up to n now (the compiled backend compiles or loads its programs), so
        that no game waits on it. On auto, where they are not built for this machine, TorchScript plays teams of
        n (said once): `agentnet compile` builds them."""
        from agentnet.compiled import NotBuilt

        if self.policy is None:
            return
        try:
            self.policy.prepare(n)
            on = True
        except NotBuilt:  # only where build is False
            on = False
            why = (f"its compiled programs for teams of {n} are not built for this machine; `agentnet compile "
                   f"{self.path} --team-size {n}` builds them once (minutes; it needs a C++ compiler)")
            if why not in _SAID:
                _SAID.add(why)
                log.warning("%s runs TorchScript: %s", self.path, why)
        self.backend = "compiled" if on else "torchscript"
        self.psi, self.mu = (self.policy.psi, self.policy.mu) if on else (self.policy.ts_psi, self.policy.ts_mu)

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


def default_backend() -> str:
    """AGENTNET_BACKEND, else auto: the compiled backend where its programs are built for this machine, else
    TorchScript."""
    return os.environ.get("AGENTNET_BACKEND", "auto")


def load_model(path: str | Path, width: int | None = None, backend: str | None = None) -> Model:
    """Load and validate `path`. `width`, if given, must match the manifest. `backend`: torchscript, compiled
    (an error where it cannot run; programs not built for this machine are compiled at first use) or auto
    (compiled where its programs are built here, else TorchScript, said once); None: default_backend()."""
    from agentnet.compiled import BACKENDS

    backend = backend or default_backend()
    if backend not in BACKENDS:
        raise ModelError(f"unknown backend {backend!r}; use one of {', '.join(BACKENDS)}")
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
    model = Model(path, mods["psi"], mods["mu"], manifest)
    return with_backend(model, backend) if backend != "torchscript" else model


_SAID: set[str] = set()  # the fallbacks already said, once per reason and process


def with_backend(model: Model, backend: str) -> Model:
    """`model` on the compiled backend where it can run there; with auto, else as it is (TorchScript)."""
    from agentnet.compiled import Policy, compiler, why_not

    if why := why_not(model.path, model.manifest):
        if backend == "compiled":
            raise ModelError(f"{model.path} cannot run on the compiled backend: {why}")
        if why not in _SAID:
            _SAID.add(why)
            log.warning("%s runs TorchScript: %s", model.path, why)
        return model
    build = backend == "compiled"
    policy = Policy(model.path, model.manifest, model.psi, model.mu, compiler(), build=build)
    return Model(model.path, policy.psi, policy.mu, model.manifest, "compiled", policy, build)
