"""Declared settings as command-line options: every field of a settings dataclass (sim.settings) becomes one
typer option with the field's default, and its help text and rule (sim.settings.describe), so no command
writes a setting's default, help or limits again. The checks stay the declared ones (sim.settings.problems),
run by whoever builds the settings object, so a command line and a scenario file say the same thing.

    @app.command()
    @options("link", LinkSpec, panel="Link emulation")
    def run(..., link: dict): ...   # link: the values of LinkSpec's fields, by name

No torch, no Zenoh: the CLIs import this at start.
"""

from __future__ import annotations

import functools
import inspect
import typing
from collections.abc import Callable
from dataclasses import MISSING, fields
from typing import Annotated

import typer

from sim.settings import describe, flag

KW = inspect.Parameter.KEYWORD_ONLY


def params(cls, panel: str | None = None, only: tuple[str, ...] | None = None, unset: str | None = None,
           skip: tuple[str, ...] = ()) -> list[inspect.Parameter]:
    """One keyword parameter per field of the dataclass `cls` (those in `only`, less `skip`), annotated with its
    typer option. `unset`: every default is None, and this text says what None means (e.g. "the scenario's")."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in fields(cls):
        if (only is not None and f.name not in only) or f.name in skip:
            continue
        kind, default, help = hints[f.name], f.default, describe(f)
        if default is MISSING:  # a setting without a default is a required option
            default = ...
        if unset is not None:
            kind, default, help = kind | None, None, f"{help}; default: {unset}"
        # A field that may be None (its default, "auto") shows its help's words for it, not "None".
        show = unset is None and f.default not in (None, MISSING)
        info = typer.Option(flag(f.name), help=help, rich_help_panel=panel, show_default=show)
        out.append(inspect.Parameter(f.name, KW, default=default, annotation=Annotated[kind, info]))
    return out


def options(group: str, cls, panel: str | None = None, only: tuple[str, ...] | None = None,
            unset: str | None = None, skip: tuple[str, ...] = ()) -> Callable:
    """Decorate a command: its parameter `group` gives way to one option per field of `cls` (params), and the
    command gets the values they took as a dict, by field name (with `unset`: only those given)."""
    def wrap(func: Callable) -> Callable:
        hints = typing.get_type_hints(func, include_extras=True)
        own = [p.replace(kind=KW, annotation=hints.get(p.name, p.annotation))
               for p in inspect.signature(func).parameters.values() if p.name != group]
        new = params(cls, panel, only, unset, skip)
        names = [p.name for p in new]
        clash = set(names) & {p.name for p in own}
        if clash:
            raise TypeError(f"{func.__name__}: {', '.join(sorted(clash))} declared twice")

        @functools.wraps(func)
        def command(**kw):
            values = {n: kw.pop(n) for n in names}
            if unset is not None:
                values = {k: v for k, v in values.items() if v is not None}
            return func(**kw, **{group: values})

        del command.__wrapped__  # typer reads the signature below, not the function's
        command.__signature__ = inspect.Signature(own + new)
        command.__annotations__ = {p.name: p.annotation for p in own + new}
        return command
    return wrap
