"""Variants: named training recipes of the methods, each a row of the tables.

A variant is one of the methods (`ModelConfig.method`: the architecture) with some of its
training settings changed: `rcp_mask` is RcP whose attention is also supervised with the
simulator's robot masks. Its name is what the protocol, the shipped weight files
(`weights/<variant>__seed<k>.pt`), the cells and the tables call it; each method is the variant
of itself that changes nothing. A profile picks which variants it trains (`[protocol] rows`) and
at which budget (`[train]`, `[train.<method>]`); a variant only says what it changes from its
method's recipe, so every row of a profile trains the same budget.

A definition is committed before any policy of it is evaluated (the rules of results/NOTES.md):
changing one makes its shipped weights stale, as a changed profile does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Mapping

from rcp_maniskill.config.choices import METHOD_NAMES, METHODS


@dataclass(frozen=True)
class Variant:
    """One named recipe: `method`'s with the `TrainConfig` fields in `changes` set."""

    name: str  # the row's name: file names, cells, `rcp train --variant`, `rcp eval --method`
    method: str  # the architecture it trains (a key of METHOD_NAMES)
    title: str  # how tables and plot legends name the row
    changes: Mapping[str, Any] = field(default_factory=dict)  # TrainConfig fields over the profile's recipe
    about: str = ""  # one line: what it tests

    @property
    def is_method(self) -> bool:
        """The method itself (changes nothing): its configs record no variant."""
        return self.name == self.method and not self.changes


def _variants(*vs: Variant) -> Mapping[str, Variant]:
    return MappingProxyType({v.name: v for v in vs})


#: Every variant, in the order the tables list their rows.
VARIANTS: Mapping[str, Variant] = _variants(
    Variant("rcp", "rcp", METHOD_NAMES["rcp"], about="robot-centric pooling with the profile's RcP recipe"),
    Variant("rcp_mask", "rcp", "RcP + mask",
            MappingProxyType(dict(ipa_mask_weight=1.0, ipa_target="tool")),
            about="RcP whose attention is also supervised with the simulator's robot masks (around the tool)"),
    Variant("ssm", "ssm", METHOD_NAMES["ssm"], about="spatial-softmax keypoints (the paper's SSM baseline)"),
    Variant("r3m", "r3m", METHOD_NAMES["r3m"], about="average pooling over a ResNet18 (the paper's R3M baseline)"),
)
assert all(m in VARIANTS and VARIANTS[m].is_method for m in METHODS), "every method is a variant of itself"


def check_variant(name: str, flag: str = "--variant") -> Variant:
    """The variant called `name`; `ValueError` naming the allowed names if there is none."""
    if name not in VARIANTS:
        raise ValueError(f"{flag} {name!r} is not one of {', '.join(VARIANTS)}")
    return VARIANTS[name]


def method_of(name: str) -> str:
    """The method a variant trains (a name that is no variant, e.g. an external policy's: itself)."""
    return VARIANTS[name].method if name in VARIANTS else name


def variant_order(names) -> list[str]:
    """`names` that are variants, in the registry's order."""
    names = set(names)
    return [v for v in VARIANTS if v in names]
