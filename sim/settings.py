"""Declared settings: a dataclass field carries its default, its help text and the rule it is held to.

Every layer declares its settings this way (sim.link.LinkSpec, agentnet.settings.Play, trainer.model.Config,
trainer.train.TrainConfig, trainer.settings.EvalConfig), and one `problems` reads the rules, so a limit is
written once and a command line, a scenario file and a config object all say the same thing about it.
No imports beyond the standard library: a setting is checked before anything heavy loads.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Mapping
from dataclasses import MISSING, Field, field, fields

RULES = ("choices", "min", "max", "gt", "lt", "unit")
BOUNDS = (("min", operator.ge, ">="), ("max", operator.le, "<="), ("gt", operator.gt, ">"), ("lt", operator.lt, "<"))


def option(default, help: str, **rule) -> Field:
    """A setting: its default, its help text and its rule: choices=, min= and max= (inclusive), gt= and lt=
    (strict), unit= (said after a bound, e.g. " ms")."""
    unknown = set(rule) - set(RULES)
    if unknown:
        raise TypeError(f"unknown rule {', '.join(sorted(unknown))} (known: {', '.join(RULES)})")
    return field(default=default, metadata={"help": help, **rule})


def like(f: Field, default=MISSING, help: str | None = None, **rule) -> Field:
    """Another declaration of the setting `f` (a field of another class): the same help and rule, unless
    given here, so a setting that two configs share keeps one help text and one set of limits."""
    base = {k: v for k, v in f.metadata.items() if k != "help"}
    return option(f.default if default is MISSING else default, f.metadata["help"] if help is None else help,
                  **{**base, **rule})


def declared(cls, name: str) -> Field:
    """The field `name` of the dataclass `cls`."""
    for f in fields(cls):
        if f.name == name:
            return f
    raise KeyError(f"{cls.__name__} declares no setting {name!r}")


def flag(name: str) -> str:
    """A setting's command-line spelling: max_age -> --max-age."""
    return "--" + name.replace("_", "-")


def describe(f: Field) -> str:
    """A setting's help text with its rule, for --help: "... (0..1)", "... (>= 1)", "... (one of: a, b)"."""
    r, unit = f.metadata, f.metadata.get("unit", "")
    if "choices" in r:
        rule = f"one of: {', '.join(map(str, r['choices']))}"
    elif "min" in r and "max" in r:
        rule = f"{r['min']:g}..{r['max']:g}{unit}"
    else:
        rule = ", ".join(f"{say} {r[key]:g}{unit}" for key, _, say in BOUNDS if key in r)
    return f"{f.metadata['help']} ({rule})" if rule else f.metadata["help"]  # not [..]: rich reads it as markup


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and not math.isnan(v)


def problem(f: Field, v, name: str) -> str | None:
    """What is wrong with value `v` of the setting `f`, named `name`; None when it keeps the rule. None
    values are not checked (a setting left to its caller, or "auto")."""
    r = f.metadata
    if v is None:
        return None
    if "choices" in r:
        if v not in r["choices"]:
            return f"{name} must be one of {', '.join(map(str, r['choices']))}, got {v!r}"
        return None
    if not any(k in r for k, *_ in BOUNDS):
        return None
    if not _number(v):
        return f"{name} must be a number, got {v!r}"
    unit = r.get("unit", "")
    if "min" in r and "max" in r:  # a range says both ends, whichever it missed
        if not r["min"] <= v <= r["max"]:
            return f"{name} must be in [{r['min']:g}, {r['max']:g}]{unit}, got {v!r}"
        return None
    for key, ok, say in BOUNDS:
        if key in r and not ok(v, r[key]):
            return f"{name} must be {say} {r[key]:g}{unit}, got {v!r}"
    return None


def problems(obj, cls=None, name: Callable[[str], str] = str) -> list[str]:
    """Every setting of `obj` (a dataclass instance, or a mapping of field names to values, checked against
    the dataclass `cls`) outside its declared rule, one line each, the setting named by `name(field)`.
    Settings the mapping lacks are not checked."""
    cls = cls or type(obj)
    out = []
    for f in fields(cls):
        if isinstance(obj, Mapping):
            if f.name not in obj:
                continue
            v = obj[f.name]
        else:
            v = getattr(obj, f.name)
        if (p := problem(f, v, name(f.name))) is not None:
            out.append(p)
    return out
