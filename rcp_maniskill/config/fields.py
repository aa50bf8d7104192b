"""Config fields declared once: a default, a role and a help text as dataclass field metadata.

Every config dataclass declares its fields with `setting(...)`. The metadata drives three things
that would otherwise be kept by hand beside the dataclass: the per-field checks of `__post_init__`
(`check_fields`), the key lists other modules compare configs by (`keys_with`), and the options of
the `rcp` commands (`cli/options.py`) with their help text and choices (and so `docs/cli.md`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Iterable

#: What a field is for. A field may have several roles.
#: - recipe: makes two trainings the same recipe (shipped weights are current only for their recipe)
#: - architecture: fixed for a run: a resumed or seeded run must have the same value
#: - identity: names the run (task, method): fixed as well
#: - rcp: changes only RcP's training: fixed for a resumed RcP run
ROLES = ("recipe", "architecture", "identity", "rcp")


def setting(default: Any, *, help: str, roles: Iterable[str] = (), choices: Iterable[Any] | None = None,
            minimum: float | None = None, flag: str | None = None, cli: bool = True, hidden: bool = False,
            metavar: str | None = None) -> Any:
    """A dataclass field with its metadata.

    `choices`: the allowed values (checked, and listed in the CLI help); `minimum`: the smallest
    allowed value (numbers; floats must also be finite); `flag`: the CLI flag(s) when they are not
    `--<name-with-dashes>` (e.g. "--cross-negatives/--paper-negatives"); `cli`: whether a command
    that takes this dataclass offers the field as an option; `hidden`: offered but not listed.
    """
    unknown = set(roles) - set(ROLES)
    if unknown:
        raise ValueError(f"unknown roles {sorted(unknown)}: allowed {', '.join(ROLES)}")
    meta = dict(help=help, roles=frozenset(roles), choices=None if choices is None else tuple(choices),
                minimum=minimum, flag=flag, cli=cli, hidden=hidden, metavar=metavar)
    return dataclasses.field(default=default, metadata=meta)


def same_setting(cls: type, name: str) -> Any:
    """A field declared like `cls`'s field `name` (default and metadata): a field two dataclasses
    share (the architecture `TrainConfig` passes on to `ModelConfig`) is declared in one of them."""
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    return dataclasses.field(default=f.default, metadata=f.metadata)


def flag_of(f: dataclasses.Field) -> str:
    """How error messages name the field: its CLI flag (the first of a `--on/--off` pair), or its
    own name where no command offers it."""
    if not f.metadata.get("cli", True):
        return f.name
    return (f.metadata.get("flag") or "--" + f.name.replace("_", "-")).split("/")[0]


def keys_with(cls: type, role: str) -> tuple[str, ...]:
    """The names of `cls`'s fields that have `role`, in declaration order."""
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}: allowed {', '.join(ROLES)}")
    return tuple(f.name for f in dataclasses.fields(cls) if role in f.metadata.get("roles", ()))


def check_fields(obj: Any) -> None:
    """`ValueError` naming the flag, the bad value and what is allowed, for the first field of the
    dataclass instance `obj` outside its declared `choices` or below its `minimum` (None passes)."""
    for f in dataclasses.fields(obj):
        value, meta = getattr(obj, f.name), f.metadata
        if value is None or not meta:
            continue
        choices, minimum = meta.get("choices"), meta.get("minimum")
        if choices is not None and value not in choices:
            raise ValueError(f"{flag_of(f)} {value!r} is not one of {', '.join(map(str, choices))}")
        if minimum is not None:
            _check_minimum(flag_of(f), value, minimum)


def _check_minimum(flag: str, value: Any, minimum: float) -> None:
    if isinstance(value, float):
        if not (value >= minimum and math.isfinite(value)):
            raise ValueError(f"{flag} {value} must be a number >= {minimum:g}" if minimum else
                             f"{flag} {value} must be a non-negative number")
    elif value < minimum:
        raise ValueError(f"{flag} {value} must be at least {minimum}" if minimum >= 1 else f"{flag} {value} must be >= {minimum}")
