"""Typer options generated from a config dataclass's field declarations (`config/fields.py`).

A command that takes a config writes `**settings` for its fields and is decorated with
`config_options(Cls, section)`: each field offered on the command line (`cli=True`) becomes an
option of that name, with the field's flag, help, choices and default in its help text. Every
option defaults to None, so a flag not given leaves the value to the profile, then to the
dataclass default.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import types
import typing
from typing import Any, Callable, Optional

import typer

from rcp_maniskill.config.choices import one_of
from rcp_maniskill.config.profiles import profile_sets


def option_help(f: dataclasses.Field, section: str | None) -> str:
    """The field's help, its choices and its default (or that a profile sets it)."""
    meta = f.metadata
    notes = [one_of(meta["choices"])] if meta.get("choices") else []
    from_profile = section is not None and profile_sets(section, f.name)
    if f.default is None:
        notes += ["default: the profile's"] if from_profile else []
    else:
        shown = str(f.default).lower() if isinstance(f.default, bool) else f.default
        notes.append(f"default: {shown}" + (", unless the profile sets it" if from_profile else ""))
    return meta["help"] + (f" ({'; '.join(notes)})" if notes else "")


def _option_type(hint: Any) -> type:
    """`int | None` -> int: the type the option parses its value to."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return args[0]
    return hint


def cli_fields(cls: type) -> list[dataclasses.Field]:
    """The fields of `cls` a command offers as options."""
    return [f for f in dataclasses.fields(cls) if f.metadata.get("cli")]


def config_options(cls: type, section: str | None, skip: tuple[str, ...] = ()) -> Callable[[Callable], Callable]:
    """Decorator: the command gets one option per CLI field of dataclass `cls` (but `skip`), before
    its own parameters, and receives them as keyword arguments (None where not given). `section`:
    the profiles' table that may set the field (`train`, `collect`), for the help's default."""
    hints = typing.get_type_hints(cls)

    def decorate(fn: Callable) -> Callable:
        sig = inspect.signature(fn)
        own = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in sig.parameters.values()
               if p.kind is not inspect.Parameter.VAR_KEYWORD]
        taken = {p.name for p in own}
        added = []
        for f in cli_fields(cls):
            if f.name in skip or f.name in taken:
                continue
            flag = f.metadata.get("flag") or "--" + f.name.replace("_", "-")
            option = typer.Option(None, flag, help=option_help(f, section), hidden=f.metadata.get("hidden", False),
                                  metavar=f.metadata.get("metavar"), show_default=False)
            added.append(inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=option,
                                           annotation=Optional[_option_type(hints[f.name])]))

        @functools.wraps(fn)
        def command(*args, **kwargs):
            return fn(*args, **kwargs)

        command.__signature__ = sig.replace(parameters=added + own)
        command.__annotations__ = {**typing.get_type_hints(fn), **{p.name: p.annotation for p in added}}
        return command

    return decorate
