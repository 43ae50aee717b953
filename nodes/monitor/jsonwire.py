"""Schema messages as JSON, with a JSON Schema per kind: what Foxglove and PlotJuggler read.

JSON rather than the msgpack on the wire: both tools decode JSON channels with
a "jsonschema" schema out of the box, and a float is written as the shortest
text that reads back to the same float64, so a recording holds the very
values published. Arrays become nested lists (row-major), mappings become
objects.

msgspec decodes the msgpack and encodes the JSON: at full rate the monitor
handles thousands of messages a second, and the msgpack package and the
standard library's json (both with C parts) took most of its time
(docs/monitor.md, "Cost"). msgspec decodes more than JSON can hold (bytes,
datetimes, extension objects) and writes NaN and infinities as null rather
than refusing them, so every field's type is checked here, before encoding.
"""

from __future__ import annotations

import array
import dataclasses
import functools
import json
import math
import sys
import typing
from collections.abc import Mapping

import msgspec
import numpy as np

from vhfi.schema.arrays import WIRE_DTYPE, decode_array, is_array_field, wire_count
from vhfi.schema.codec import KINDS, optional_wire_fields, wire_fields
from vhfi.schema.errors import REASON_MALFORMED, REASON_NON_FINITE, REASON_UNKNOWN_KIND, REASON_VERSION, DecodeError, RejectedData
from vhfi.schema.header import SCHEMA_VERSION, Message

KIND_FIELD = "kind"


class WireRejected(RejectedData):
    """A payload the monitor cannot record; ``reason`` as the schema's rejection reasons."""

    def __init__(self, reason: str, detail: str):
        super().__init__(detail, reason=reason)


@functools.cache
def _array_fields(cls: type[Message]) -> frozenset[str]:
    return frozenset(f.name for f in dataclasses.fields(cls) if is_array_field(f))


class _KindShape(typing.NamedTuple):
    """What the envelope check needs of one kind, computed once."""

    required: frozenset[str]  # fields every message of the kind carries
    allowed: frozenset[str]  # those, the optional ones, and "kind"
    arrays: tuple[str, ...]  # the array fields
    fields: tuple[str, ...]  # wire order, for the error message
    optional: tuple[str, ...]
    # Every other field with a check of its type: the JSON Schema's type, and no NaN or inf in a float.
    typed: tuple[tuple[str, typing.Callable[[object], bool], str], ...]  # (name, check, what was expected)


_HEADER_CHECKED = ("version", "seq", "tick", "wall_ns")  # checked first, each with its own reason


@functools.cache
def _shape_of(cls: type[Message]) -> _KindShape:
    required, optional = frozenset(wire_fields(cls)), tuple(sorted(optional_wire_fields(cls)))
    hints = typing.get_type_hints(cls)
    typed = tuple((f.name, _type_check(hints[f.name]), _type_name(hints[f.name])) for f in dataclasses.fields(cls)
                  if not is_array_field(f) and f.name not in _HEADER_CHECKED)  # fmt: skip
    return _KindShape(required, required | set(optional) | {KIND_FIELD}, tuple(sorted(_array_fields(cls))),
                      wire_fields(cls), optional, typed)  # fmt: skip


def _is_finite_number(value: object) -> bool:
    return type(value) is int or (type(value) is float and math.isfinite(value))


def _type_check(hint) -> typing.Callable[[object], bool]:
    """A predicate for one field's wire value: exactly the field's type (a bool is no int), floats finite.

    msgspec decodes msgpack to plain values, but also to bytes, datetimes and extension objects, and writes
    NaN as null: without this, such a value would be recorded where the channel's JSON Schema says otherwise.
    """
    if hint in (int, str, bool):
        return lambda value: type(value) is hint
    if hint is float:
        return _is_finite_number
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is tuple:  # tuple[int, int] or tuple[int, ...]: a list of such elements
        element = _type_check(args[0])
        return lambda value: type(value) is list and all(map(element, value))
    if origin is Mapping or hint is Mapping:
        entry = _type_check(args[1])
        return lambda value: type(value) is dict and all(type(k) is str and entry(v) for k, v in value.items())
    inner = [a for a in args if a is not type(None)]
    if len(inner) == 1 and type(None) in args:  # Optional[X]
        present = _type_check(inner[0])
        return lambda value: value is None or present(value)
    raise TypeError(f"no wire check for {hint!r}")


def _type_name(hint) -> str:
    return hint.__name__ if isinstance(hint, type) else str(hint).replace("typing.", "").replace("collections.abc.", "")


def _holds_non_finite(value: object, depth: int = 0) -> bool:
    """Whether a wire value holds a NaN or an infinity anywhere (depth-limited: msgspec caps nesting too)."""
    if type(value) is float:
        return not math.isfinite(value)
    if depth < 8 and type(value) in (list, dict):
        return any(_holds_non_finite(v, depth + 1) for v in (value.values() if type(value) is dict else value))
    return False


_DECODER = msgspec.msgpack.Decoder()  # untyped: maps, lists, str, bytes, int, float as msgpack.unpackb gives them


def non_finite(values) -> bool:
    """Whether any float is NaN or infinite; a finite sum (one C loop) rules both out for all of them."""
    total = sum(values)
    return total - total != 0.0 and not all(map(math.isfinite, values))


def wire_to_json_dict(payload: bytes) -> dict:
    """Msgpack wire bytes straight to the recording's JSON form, without building the message.

    The monitor only looks and records, so it checks the envelope (a map of a
    known kind, this schema version, exactly the kind's fields, each of the
    field's type, well-formed arrays, no NaN or inf) and not the value ranges
    a board checks before applying a law.
    """
    try:
        obj = _DECODER.decode(payload)
    except (msgspec.DecodeError, RecursionError) as exc:  # msgspec raises RecursionError on deep nesting
        raise WireRejected(REASON_MALFORMED, f"not msgpack: {type(exc).__name__}: {exc}") from None
    if not isinstance(obj, dict):
        raise WireRejected(REASON_MALFORMED, "not a msgpack map")
    cls = KINDS.get(obj.get(KIND_FIELD)) if isinstance(obj.get(KIND_FIELD), str) else None
    if cls is None:
        raise WireRejected(REASON_UNKNOWN_KIND, f"unknown kind {obj.get(KIND_FIELD)!r:.80}")
    if obj.get("version") != SCHEMA_VERSION or type(obj.get("version")) is not int:
        raise WireRejected(REASON_VERSION, f"version {obj.get('version')!r:.80}, expected {SCHEMA_VERSION}")
    shape = _shape_of(cls)
    keys = obj.keys()
    if not (shape.required <= keys and keys <= shape.allowed):
        raise WireRejected(REASON_MALFORMED, f"{cls.KIND}: fields {sorted(map(str, obj))}, expected {list(shape.fields)}"
                                             f" and optionally {list(shape.optional)}")  # fmt: skip
    for name in _HEADER_CHECKED[1:]:
        if type(obj[name]) is not int or obj[name] < 0:
            raise WireRejected(REASON_MALFORMED, f"{cls.KIND}: field {name!r} is {obj[name]!r:.80}, expected an int >= 0")
    for name, check, expected in shape.typed:
        if name in obj and not check(obj[name]):  # an optional field may be absent
            value = obj[name]
            if _holds_non_finite(value):
                raise WireRejected(REASON_NON_FINITE, f"{cls.KIND}: field {name!r} holds NaN or inf; JSON holds neither")
            raise WireRejected(REASON_MALFORMED, f"{cls.KIND}: field {name!r} is {value!r:.80}, expected {expected}")
    for name in shape.arrays:
        if name in obj:  # an optional array (a law's time term) may be absent
            obj[name] = _array_as_lists(obj[name], name)
    return obj


_NATIVE_IS_WIRE = sys.byteorder == "little"  # array('d') is native float64; the wire's is little-endian


def _array_as_lists(wire: object, name: str) -> list:
    """A wire array as nested lists, the same values as decode_array(...).tolist().

    The common case (a well-formed 1-D or 2-D float64 array) skips numpy, which costs more than the
    conversion itself for Bolt's arrays of 2 to 72 numbers; anything else takes the strict decoder,
    which either returns the same lists or says what is wrong.
    """
    if _NATIVE_IS_WIRE and type(wire) is dict and len(wire) == 3 and wire.get("dtype") == WIRE_DTYPE:
        dims, data = wire.get("shape"), wire.get("data")
        if (type(dims) is list and type(data) is bytes and all(type(d) is int for d in dims)
                and wire_count(dims, data) is not None):  # fmt: skip
            flat = array.array("d", data).tolist()
            if non_finite(flat):
                raise WireRejected(REASON_NON_FINITE, f"array {name!r} holds NaN or inf; JSON holds neither")
            if len(dims) == 1:
                return flat
            cols = dims[1]
            return [flat[i * cols:(i + 1) * cols] for i in range(dims[0])]
    try:
        values = decode_array(wire, name)
    except DecodeError as exc:
        raise WireRejected(exc.reason, str(exc)) from None
    if not np.isfinite(values).all():
        raise WireRejected(REASON_NON_FINITE, f"array {name!r} holds NaN or inf; JSON holds neither")
    return values.tolist()


_ENCODER = msgspec.json.Encoder()


def json_bytes(obj: dict) -> bytes:
    """Compact JSON of wire_to_json_dict's output, whose floats are already checked finite.

    A value JSON cannot hold (an extension type the wire may carry) is refused, so the caller counts it.
    """
    try:
        return _ENCODER.encode(obj)
    except (TypeError, ValueError, RecursionError, msgspec.EncodeError) as exc:
        raise WireRejected(REASON_MALFORMED, f"not representable in JSON: {exc}") from None


_SCALARS = {int: {"type": "integer"}, float: {"type": "number"}, str: {"type": "string"}, bool: {"type": "boolean"}}


def _field_schema(f: dataclasses.Field, hints: dict) -> dict:
    if is_array_field(f):
        return {"type": "array", "items": {"anyOf": [{"type": "number"}, {"type": "array"}]},
                "description": "float64 array, row-major nested lists"}  # fmt: skip
    hint = hints[f.name]
    origin = typing.get_origin(hint)
    if hint in _SCALARS:
        return dict(_SCALARS[hint])
    if origin is tuple:
        return {"type": "array", "items": {"type": "integer"}}
    if origin is Mapping or hint is Mapping:
        (_, value_type) = typing.get_args(hint)
        return {"type": "object", "additionalProperties": dict(_SCALARS[value_type])}
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if len(args) == 1 and args[0] in _SCALARS:  # Optional[scalar]
        return {"type": [_SCALARS[args[0]]["type"], "null"]}
    raise TypeError(f"no JSON Schema for field {f.name}: {hint!r}")


@functools.cache
def json_schema(cls: type[Message]) -> bytes:
    """The JSON Schema (draft 2020-12) of one message kind, as MCAP schema data."""
    hints = typing.get_type_hints(cls)
    props = {KIND_FIELD: {"type": "string", "const": cls.KIND}}
    props.update({f.name: _field_schema(f, hints) for f in dataclasses.fields(cls)})
    schema = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": f"vhfi.{cls.KIND}",
              "type": "object", "properties": props,
              # A field the wire omits at its default (Linearization.withheld) is absent from most records.
              "required": [name for name in props if name not in optional_wire_fields(cls)]}  # fmt: skip
    return json.dumps(schema, sort_keys=True).encode()
