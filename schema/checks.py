"""Validators for scalar, text and mapping fields; each returns the normalized value or raises DecodeError."""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from vhfi.schema.errors import REASON_INVALID, REASON_MALFORMED, REASON_NON_FINITE, REASON_SHAPE, DecodeError
from vhfi.schema.rules import is_int, is_real

INT64_MAX = 2**63 - 1
MAX_TEXT_CHARS = 256  # names and statuses are short; a long one is a bug or an attack
MAX_MAP_ENTRIES = 256


def describe(value: Any) -> str:
    """Short `type repr` for error messages, so a huge payload cannot flood a log line."""
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{type(value).__name__} {text}"


def check_int(
    value: Any,
    field: str,
    *,
    lo: int = 0,
    hi: int = INT64_MAX,
    reason: str = REASON_INVALID,
    type_reason: str = REASON_MALFORMED,
) -> int:
    """An int (numpy ints accepted, bool refused) with lo <= value <= hi."""
    # bool is an int subclass; a True where a count belongs is a sender bug.
    if not is_int(value):
        raise DecodeError(f"field {field!r}: got {describe(value)}, expected an int", reason=type_reason, field=field)
    out = int(value)
    if not lo <= out <= hi:
        raise DecodeError(f"field {field!r}: got {out}, expected {lo} <= {field} <= {hi}", reason=reason, field=field)
    return out


def check_float(value: Any, field: str, *, lo: float | None = None) -> float:
    """A finite float; ints are widened losslessly, bool is refused."""
    if not is_real(value):
        raise DecodeError(f"field {field!r}: got {describe(value)}, expected a float", field=field)
    out = float(value)
    if not math.isfinite(out):
        raise DecodeError(
            f"field {field!r}: got {out}, expected a finite float", reason=REASON_NON_FINITE, field=field
        )
    if lo is not None and out < lo:
        raise DecodeError(f"field {field!r}: got {out}, expected >= {lo}", reason=REASON_INVALID, field=field)
    return out


def check_bool(value: Any, field: str) -> bool:
    """A real bool; 0/1 are refused so that a truncated int never arms a board."""
    if not isinstance(value, (bool, np.bool_)):
        raise DecodeError(f"field {field!r}: got {describe(value)}, expected a bool", field=field)
    return bool(value)


def check_str(
    value: Any,
    field: str,
    *,
    choices: Collection[str] | None = None,
    allow_empty: bool = False,
    max_chars: int = MAX_TEXT_CHARS,
) -> str:
    """A str, non-empty unless allowed, and one of `choices` when given."""
    if not isinstance(value, str):
        raise DecodeError(f"field {field!r}: got {describe(value)}, expected a str", field=field)
    if choices is not None:
        if value not in choices:
            valid = ", ".join(repr(c) for c in choices)
            raise DecodeError(
                f"field {field!r}: got {value!r}, expected one of {valid}", reason=REASON_INVALID, field=field
            )
        return value
    if not value and not allow_empty:
        raise DecodeError(
            f"field {field!r}: got an empty str, expected a non-empty str", reason=REASON_INVALID, field=field
        )
    if len(value) > max_chars:
        raise DecodeError(
            f"field {field!r}: got {len(value)} characters, expected at most {max_chars}",
            reason=REASON_INVALID,
            field=field,
        )
    return value


def check_optional_str(value: Any, field: str, *, choices: Collection[str] | None = None) -> str | None:
    """None, or a str as check_str."""
    if value is None:
        return None
    return check_str(value, field, choices=choices, allow_empty=choices is not None)


def check_int_tuple(value: Any, field: str, *, length: int, lo: int = 0, hi: int = INT64_MAX) -> tuple[int, ...]:
    """A tuple or list of exactly `length` ints within [lo, hi]."""
    if not isinstance(value, (tuple, list)):
        raise DecodeError(f"field {field!r}: got {describe(value)}, expected a list of {length} ints", field=field)
    if len(value) != length:
        raise DecodeError(
            f"field {field!r}: got {len(value)} entries, expected {length}", reason=REASON_SHAPE, field=field
        )
    return tuple(check_int(v, f"{field}[{i}]", lo=lo, hi=hi) for i, v in enumerate(value))


def _check_map(value: Any, field: str, check_value: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise DecodeError(f"field {field!r}: got {describe(value)}, expected a map of str keys", field=field)
    if len(value) > MAX_MAP_ENTRIES:
        raise DecodeError(
            f"field {field!r}: got {len(value)} entries, expected at most {MAX_MAP_ENTRIES}",
            reason=REASON_INVALID,
            field=field,
        )
    out: dict[str, Any] = {}
    for key in value:
        name = check_str(key, f"{field} key")
        out[name] = check_value(value[key], f"{field}[{name!r}]")
    # Sorted keys make the encoding independent of the sender's insertion order.
    return MappingProxyType(dict(sorted(out.items())))


def check_counter_map(value: Any, field: str) -> Mapping[str, int]:
    """A read-only str -> non-negative int map, sorted by key."""
    return _check_map(value, field, lambda v, f: check_int(v, f))


def check_float_map(value: Any, field: str) -> Mapping[str, float]:
    """A read-only str -> finite float map, sorted by key."""
    return _check_map(value, field, check_float)

