"""Filters of a hazard query: ``home/hazards/**?type=fire;state=confirmed`` (pure code).

Each parameter may list several values separated by ``|`` (``state=tentative|confirmed``);
parameters combine with AND. Unknown parameters or values are an error, not an empty answer,
so that a typo does not look like "no hazards".
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from shared.messages import HAZARD_TYPES, Hazard

STATES = ("tentative", "confirmed", "cleared")


class QueryError(ValueError):
    """A selector parameter the registry does not understand."""


@dataclass(frozen=True)
class HazardFilter:
    types: frozenset[str] = frozenset()  # empty: any type
    states: frozenset[str] = frozenset()  # empty: any state

    def matches(self, h: Hazard) -> bool:
        return (not self.types or h.hazard_type in self.types) and (
            not self.states or h.state in self.states
        )

    def apply(self, hazards: Iterable[Hazard]) -> list[Hazard]:
        return [h for h in hazards if self.matches(h)]


def parse_filter(params: dict[str, str]) -> HazardFilter:
    """Build a filter from selector parameters (name -> raw value)."""
    allowed = {"type": HAZARD_TYPES, "state": STATES}
    chosen: dict[str, frozenset[str]] = {}
    for name, raw in params.items():
        if name not in allowed:
            raise QueryError(f"unknown query parameter {name!r} (allowed: type, state)")
        values = frozenset(v for v in raw.split("|") if v)
        bad = sorted(values - set(allowed[name]))
        if bad or not values:
            raise QueryError(f"{name}={raw!r}: expected one or more of {list(allowed[name])}")
        chosen[name] = values
    return HazardFilter(chosen.get("type", frozenset()), chosen.get("state", frozenset()))


def split_parameters(text: str) -> dict[str, str]:
    """``"a=1;b=2"`` -> ``{"a": "1", "b": "2"}`` (Zenoh's selector parameter syntax)."""
    out: dict[str, str] = {}
    for part in text.split(";"):
        if part:
            name, _, value = part.partition("=")
            out[name] = value
    return out
