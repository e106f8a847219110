"""The export format's manifest (docs/design.md, section 5): its fields, its version and its limits, once.

trainer/export.py writes a manifest with `build`, and agentnet/model.py reads one with `check`: both import
this module, so the writer cannot produce what the reader refuses. It imports no torch (the runtime's
scenario checks and the CLIs read it) and nothing of the trainer.
"""

from __future__ import annotations

from agentnet.wire import ACTIONS, MAX_WIDTH  # a message is what psi says, an action what mu says: on the wire
from sim.observe import FOVS

FORMAT_VERSION = 1
BITS = 8  # a message value travels as one byte
LEVELS = (1 << BITS) - 1  # value v in [0, 1] travels as round(v * LEVELS); the reader decodes byte / LEVELS
ACTION_MEANING = {"-1": "clockwise", "0": "hold", "1": "counter-clockwise"}

# The fields, what each holds, and which a reader needs. A field not listed here is free-form provenance
# (the training command, its seed, the probes' figures) that `build` passes through.
FIELDS = {
    "format_version": "this format's version (FORMAT_VERSION)",
    "arch": "the network: scan or deepsets",
    "width": f"message width w, bytes: 0..{MAX_WIDTH} (0: no communication)",
    "bits": f"bits per message value: {BITS}",
    "fov": f"the field of view the model observes with, degrees: {' or '.join(map(str, FOVS))}",
    "comm_dropout": "the message loss it was trained with",
    "relay": "psi also takes the messages heard the step before (absent: false)",
    "actions": "mu's output: index_to_action (mu's logit index -> action) and the meaning of each action",
    "message": "how a message value is coded in a byte",
    "network": "the network's settings (trainer.model.Config), to rebuild it",
    "programs": "the torch.export programs of psi and mu beside the TorchScript files (absent: none): their file, "
                "the torch that exported them, and mu's buckets (a scan's mu is one program per bucket of S "
                "intruder and S message slots, 'mu_S'; null: one program 'mu' of any shape)",
}
REQUIRED = ("format_version", "width", "bits", "fov")


def build(arch: str, width: int, fov: int, comm_dropout: float, relay: bool, network: dict,
          extra: dict | None = None) -> dict:
    """The manifest of an export, checked as a reader will check it. `extra` adds provenance fields."""
    manifest = {
        "format_version": FORMAT_VERSION,
        "arch": arch,
        "width": width,
        "bits": BITS,
        "fov": fov,
        "comm_dropout": comm_dropout,
        "relay": relay,
        "actions": {"index_to_action": list(ACTIONS), "meaning": dict(ACTION_MEANING)},
        "message": {"levels": LEVELS + 1, "decode": f"value = byte / {LEVELS}",
                    "mu_msgs": "all messages received this step, the agent's own included"},
        "network": network,
    }
    manifest.update(extra or {})
    if bad := check(manifest):
        raise ValueError("; ".join(bad))
    return manifest


def check(manifest) -> list[str]:
    """What makes `manifest` (a parsed manifest.json) unreadable, one line each; [] when a reader can use it."""
    if not isinstance(manifest, dict):
        return ["must hold a JSON object"]
    missing = [k for k in REQUIRED if k not in manifest]
    if missing:
        return [f"lacks {', '.join(missing)}"]
    if manifest["format_version"] != FORMAT_VERSION:
        return [f"has format_version {manifest['format_version']!r}; this agentnet reads version {FORMAT_VERSION}. "
                "Re-export the model."]
    out = []
    w = manifest["width"]
    if isinstance(w, bool) or not isinstance(w, int) or not 0 <= w <= MAX_WIDTH:
        out.append(f"width must be an integer 0..{MAX_WIDTH}, got {w!r}")
    if manifest["bits"] != BITS:
        out.append(f"only {BITS}-bit messages are supported, got {manifest['bits']!r}")
    if manifest["fov"] not in FOVS:
        out.append(f"fov must be {' or '.join(map(str, FOVS))}, got {manifest['fov']!r}")
    if not isinstance(manifest.get("relay", False), bool):
        out.append(f"relay must be true or false, got {manifest['relay']!r}")
    if "programs" in manifest:
        p = manifest["programs"]
        b = p.get("mu", {}).get("buckets", "?") if isinstance(p, dict) and isinstance(p.get("mu"), dict) else "?"
        if not (isinstance(p, dict) and isinstance(p.get("file"), str) and "/" not in p["file"]
                and (b is None or (isinstance(b, list) and b and all(isinstance(x, int) and x > 0 for x in b)))):
            out.append(f"programs must name a file in the folder and mu's buckets (positive integers, or null), "
                       f"got {p!r}")
    return out
