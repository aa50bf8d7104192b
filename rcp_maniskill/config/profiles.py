"""The settings profiles: `profiles/<name>.toml` holds only what differs from the dataclass defaults."""

from __future__ import annotations

import dataclasses
import functools
import sys
from importlib import resources
from typing import Any

from rcp_maniskill.config.choices import PROFILES
from rcp_maniskill.config.variants import check_variant
from rcp_maniskill.gate import GATED_METHODS

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


@functools.lru_cache(maxsize=None)
def _profile_text(name: str) -> str:
    return resources.files("rcp_maniskill").joinpath("profiles", f"{name}.toml").read_text()


def load_profile(name: str) -> dict[str, Any]:
    """The profile's TOML as a dict (a fresh one per call); `ValueError` naming the allowed profiles if unknown."""
    if name not in PROFILES:
        raise ValueError(f"--profile {name!r} is not one of {', '.join(PROFILES)}")
    return tomllib.loads(_profile_text(name))


def profile_section(cls: type, profile: str, section: str, overrides: dict[str, Any]) -> dict[str, Any]:
    """Keyword arguments for dataclass `cls`: the profile's `[section]`, then the non-None overrides
    (CLI flags); `profile` itself is recorded when `cls` has such a field."""
    values = dict(load_profile(profile).get(section, {}))
    values.update({k: v for k, v in overrides.items() if v is not None})
    values["profile"] = profile
    known = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in values.items() if k in known}


def profile_sets(section: str, name: str) -> bool:
    """Whether some profile sets `name` in `[section]` (or in one of its per-method tables): the
    field's default then depends on the profile (the CLI help says so)."""
    for profile in PROFILES:
        table = load_profile(profile).get(section, {})
        if name in table or any(isinstance(v, dict) and name in v for v in table.values()):
            return True
    return False


#: The rows of a profile that names none: the methods, SSM first (its half of the gate is known soonest).
DEFAULT_ROWS = ("ssm", "rcp", "r3m")


@functools.lru_cache(maxsize=None)
def profile_rows(profile: str) -> tuple[str, ...]:
    """The rows (variants, `config/variants.py`) the profile's protocol trains and evaluates, in the
    plan's order: `[protocol] rows`, or the methods; a name that is no variant is refused, one line."""
    rows = tuple(load_profile(profile).get("protocol", {}).get("rows", DEFAULT_ROWS))
    for r in rows:
        check_variant(r, f"profiles/{profile}.toml [protocol] rows:")
    return rows


@functools.lru_cache(maxsize=None)
def profile_gated(profile: str) -> tuple[str, ...]:
    """The rows whose no-distractor success gates the grid (`[protocol] gated`; default RcP and SSM)."""
    gated = tuple(load_profile(profile).get("protocol", {}).get("gated", GATED_METHODS))
    outside = [g for g in gated if g not in profile_rows(profile)]
    if outside:
        raise ValueError(f"profiles/{profile}.toml [protocol] gated: {', '.join(outside)} is not one of its rows")
    return gated
