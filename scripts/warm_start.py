"""A starting point for fine-tuning a network of other settings: a model folder whose weights are another
model's wherever a weight of the same name has the same shape (perception, the scan's core, nu, ...), and fresh
(seeded) elsewhere. `trainer train --init OUT` with the same network settings then trains from it; the folder's
manifest carries the source's training, so the trained model's cpu_s_with_init counts what the source cost.

    python scripts/warm_start.py models/fov360-w1 ~/runs/relay/b-init width=3 relay=true angle_byte=true \\
        relay_items=true
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from sim.report import provenance
from trainer.export import export_model, load_shipped
from trainer.model import Config, TeamNet, param_count


def value(text: str):
    return {"true": True, "false": False}.get(text.lower(), int(text) if text.lstrip("-").isdigit() else text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source", help="model folder whose weights to reuse")
    ap.add_argument("out", help="model folder to write")
    ap.add_argument("settings", nargs="*", help="network settings that differ from the source's: name=value")
    ap.add_argument("--seed", type=int, default=1, help="seed of the fresh weights")
    a = ap.parse_args()
    src_manifest = json.loads((Path(a.source) / "manifest.json").read_text())
    cfg = Config.from_dict({**src_manifest["network"], **{k: value(v) for k, v in
                                                          (s.split("=", 1) for s in a.settings)}})
    torch.manual_seed(a.seed)
    net = TeamNet(cfg)
    src = load_shipped(a.source).state_dict()
    state = net.state_dict()
    kept = [k for k, v in state.items() if k in src and src[k].shape == v.shape]
    state.update({k: src[k] for k in kept})
    net.load_state_dict(state)
    fresh = [k for k in state if k not in kept]
    base = src_manifest.get("training", {})
    extra = {"training": {"command": None, "cpu_s": 0.0,
                          "cpu_s_with_init": base.get("cpu_s_with_init", base.get("cpu_s", 0.0)),
                          "warm_start": {"source": a.source, "kept": kept, "fresh": fresh, "seed": a.seed,
                                         "source_training": base}, "params": param_count(net)},
             "provenance": provenance()}
    export_model(net, a.out, extra)
    print(f"{a.out}: {len(kept)} tensors from {a.source}, fresh: {', '.join(fresh)}")


if __name__ == "__main__":
    main()
