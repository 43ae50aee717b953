"""Reading a fleet file's TOML fields: typed readers that name the file, the table and the field on error."""

from __future__ import annotations

import re
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from vhfi.schema.errors import VhfiError
from vhfi.schema.rules import is_finite_positive, is_int


class FleetSpecError(VhfiError, ValueError):
    """A fleet file is invalid. `where` names the file (and the node or table); `problem` says what is
    wrong and what was expected."""

    def __init__(self, where: str, problem: str):
        self.where = where
        self.problem = problem
        super().__init__(f"{where}: {problem}")

    def __reduce__(self):  # picklable with its fields (errors cross process boundaries in sweeps)
        return (type(self), (self.where, self.problem))


def check_known(t: Mapping[str, Any], valid: tuple[str, ...], where: str, what: str) -> None:
    for key in t:
        if key not in valid:
            raise FleetSpecError(where, f"unknown {what} {key!r}; valid {what}s: {', '.join(valid)}")


def check_required(t: Mapping[str, Any], required: tuple[str, ...], where: str) -> None:
    for key in required:
        if key not in t:
            raise FleetSpecError(where, f"missing required field {key!r}")


def tname(v: object) -> str:
    return {dict: "a table", list: "an array", str: "a string", bool: "a boolean",
            int: "an integer", float: "a float"}.get(type(v), type(v).__name__)


def string(t: Mapping[str, Any], key: str, where: str) -> str:
    v = t[key]
    if not isinstance(v, str):
        raise FleetSpecError(where, f"field {key!r}: expected a string, got {tname(v)} {v!r}")
    return v


def pattern(t: Mapping[str, Any], key: str, rx: re.Pattern[str], rule: str, where: str) -> str:
    v = string(t, key, where)
    if not rx.fullmatch(v):
        raise FleetSpecError(where, f"field {key!r}: got {v!r}, expected characters from {rule}")
    return v


def choice(t: Mapping[str, Any], key: str, choices: tuple[str, ...], where: str) -> str:
    v = t[key]
    if v not in choices or not isinstance(v, str):
        raise FleetSpecError(where, f"field {key!r}: got {v!r}, expected one of: {', '.join(choices)}")
    return v


def positive(t: Mapping[str, Any], key: str, where: str) -> float:
    v = t[key]
    if not is_finite_positive(v):
        raise FleetSpecError(where, f"field {key!r}: expected a finite number > 0 [s], got {v!r}")
    return float(v)


def integer(t: Mapping[str, Any], key: str, where: str, minimum: int | None = None) -> int:
    v = t[key]
    if not is_int(v) or (minimum is not None and v < minimum):
        bound = f" >= {minimum}" if minimum is not None else ""
        raise FleetSpecError(where, f"field {key!r}: expected an integer{bound}, got {v!r}")
    return v


def freeze(v: Any) -> Any:
    """Read-only view of a TOML value, so a spec cannot be mutated through its args."""
    if isinstance(v, dict):
        return MappingProxyType({k: freeze(x) for k, x in v.items()})
    if isinstance(v, list):
        return tuple(freeze(x) for x in v)
    return v


def thaw(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {k: thaw(x) for k, x in v.items()}
    if isinstance(v, tuple):
        return [thaw(x) for x in v]
    return v
