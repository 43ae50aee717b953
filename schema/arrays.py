"""Read-only float64 arrays and their wire form {shape, dtype "<f8", data: little-endian bytes}."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import numpy.typing as npt

from vhfi.schema.checks import describe
from vhfi.schema.errors import REASON_MALFORMED, REASON_NON_FINITE, REASON_SHAPE, DecodeError
from vhfi.schema.fields import omitted_at_default

WIRE_DTYPE = "<f8"  # the only dtype on the wire: little-endian IEEE float64
ARRAY_KEYS = ("shape", "dtype", "data")  # wire order, fixed for byte-stable encoding
MAX_ARRAY_ELEMENTS = 1 << 16  # far above any Bolt law (6 x 12); bounds work on hostile input
_ARRAY_META = "vhfi_array"

FloatArray = npt.NDArray[np.float64]


def array_field() -> Any:
    """Dataclass field marker: the codec encodes this field as a wire array."""
    return dataclasses.field(metadata={_ARRAY_META: True})


def optional_array_field() -> Any:
    """An array field the wire carries only when given: None (absent) by default (schema/fields.py)."""
    return omitted_at_default(None, metadata={_ARRAY_META: True})


def is_array_field(f: dataclasses.Field[Any]) -> bool:
    return bool(f.metadata.get(_ARRAY_META, False))


def frozen_array(value: Any, field: str, *, ndim: int) -> FloatArray:
    """A finite, read-only float64 copy of `value` with `ndim` dimensions.

    Copying detaches the message from the caller's buffer, so later writes to
    the caller's array cannot change a message already built or queued.
    """
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged lists and the like
        raise DecodeError(
            f"field {field!r}: got {describe(value)}, expected a float64 array ({exc})", field=field
        ) from exc
    if raw.dtype.kind not in "iuf":
        raise DecodeError(
            f"field {field!r}: got dtype {raw.dtype}, expected real numbers (float64)", field=field
        )
    if raw.ndim != ndim:
        raise DecodeError(
            f"field {field!r}: got shape {raw.shape}, expected {ndim} dimension(s)", reason=REASON_SHAPE, field=field
        )
    arr = np.array(raw, dtype=np.float64, order="C", copy=True)
    finite = np.isfinite(arr)
    if not finite.all():
        where = tuple(int(i) for i in np.argwhere(~finite)[0])
        raise DecodeError(
            f"field {field!r}: element {where} is {arr[where]}, expected finite values",
            reason=REASON_NON_FINITE,
            field=field,
        )
    arr.setflags(write=False)
    return arr


def encode_array(arr: FloatArray) -> dict[str, Any]:
    """Wire map for one array; C order, little-endian regardless of host byte order."""
    data = np.ascontiguousarray(arr, dtype=WIRE_DTYPE).tobytes()
    return {"shape": list(arr.shape), "dtype": WIRE_DTYPE, "data": data}


def wire_count(shape, data: bytes) -> int | None:
    """The element count of a well-formed 1-D or 2-D wire array (shape: its dimensions, ints; each and their
    product within MAX_ARRAY_ELEMENTS; data 8 bytes an element), else None: the fast paths' envelope check,
    which refers anything else to decode_array."""
    if not 1 <= len(shape) <= 2:
        return None
    count = 1
    for d in shape:
        if not 0 <= d <= MAX_ARRAY_ELEMENTS:
            return None
        count *= d
    return count if count <= MAX_ARRAY_ELEMENTS and len(data) == 8 * count else None


def decode_array(obj: Any, field: str) -> FloatArray:
    """Parse a wire array map strictly; content checks (finite, shape) follow in the message constructor."""
    if not isinstance(obj, dict):
        raise DecodeError(
            f"field {field!r}: got {describe(obj)}, expected an array map with keys {list(ARRAY_KEYS)}", field=field
        )
    keys = set(obj)
    if keys != set(ARRAY_KEYS):
        missing = sorted(set(ARRAY_KEYS) - keys)
        extra = sorted(str(k) for k in keys - set(ARRAY_KEYS))
        parts = ([f"missing keys {missing}"] if missing else []) + ([f"unknown keys {extra}"] if extra else [])
        raise DecodeError(
            f"field {field!r}: array map has {' and '.join(parts)}, expected exactly {list(ARRAY_KEYS)}", field=field
        )
    dtype, shape, data = obj["dtype"], obj["shape"], obj["data"]
    if dtype != WIRE_DTYPE:
        raise DecodeError(f"field {field!r}: got dtype {dtype!r}, expected {WIRE_DTYPE!r}", field=field)
    if not isinstance(shape, list) or not all(
        isinstance(s, int) and not isinstance(s, bool) and 0 <= s <= MAX_ARRAY_ELEMENTS for s in shape
    ):
        raise DecodeError(
            f"field {field!r}: got shape {describe(shape)}, expected a list of non-negative ints", field=field
        )
    if not isinstance(data, bytes):
        raise DecodeError(f"field {field!r}: got data {describe(data)}, expected msgpack bin bytes", field=field)
    count = 1
    for s in shape:
        count *= s
    if count > MAX_ARRAY_ELEMENTS:
        raise DecodeError(
            f"field {field!r}: shape {shape} holds {count} elements, expected at most {MAX_ARRAY_ELEMENTS}",
            reason=REASON_SHAPE,
            field=field,
        )
    itemsize = np.dtype(WIRE_DTYPE).itemsize
    if len(data) != count * itemsize:
        raise DecodeError(
            f"field {field!r}: data holds {len(data)} bytes, expected {count * itemsize} for shape {shape}",
            reason=REASON_MALFORMED,
            field=field,
        )
    return np.frombuffer(data, dtype=WIRE_DTYPE).reshape(shape)
