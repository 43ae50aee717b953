"""Schema messages as JSON, with a JSON Schema per kind: what Foxglove and PlotJuggler read.

JSON rather than the msgpack on the wire: both tools decode JSON channels with
a "jsonschema" schema out of the box, and Python's float repr round-trips
every float64 exactly, so a recording holds the very values published.
Arrays become nested lists (row-major), mappings become objects.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import typing
from collections.abc import Mapping


import msgpack

from vhfi.schema.arrays import decode_array, is_array_field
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


def wire_to_json_dict(payload: bytes) -> dict:
    """Msgpack wire bytes straight to the recording's JSON form, without building the message.

    The monitor only looks and records, so it checks the envelope (a map of a
    known kind, this schema version, exactly the kind's fields, well-formed
    arrays) and not the value ranges a board checks before applying a law.
    """
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # noqa: BLE001 - msgpack raises many types on garbage
        raise WireRejected(REASON_MALFORMED, f"not msgpack: {type(exc).__name__}") from None
    if not isinstance(obj, dict):
        raise WireRejected(REASON_MALFORMED, "not a msgpack map")
    cls = KINDS.get(obj.get(KIND_FIELD)) if isinstance(obj.get(KIND_FIELD), str) else None
    if cls is None:
        raise WireRejected(REASON_UNKNOWN_KIND, f"unknown kind {obj.get(KIND_FIELD)!r}")
    if obj.get("version") != SCHEMA_VERSION or isinstance(obj.get("version"), bool):
        raise WireRejected(REASON_VERSION, f"version {obj.get('version')!r}, expected {SCHEMA_VERSION}")
    fields = wire_fields(cls)
    extra = set(obj) - set(fields) - {KIND_FIELD}
    if not all(name in obj for name in fields) or not extra <= set(optional_wire_fields(cls)):
        raise WireRejected(REASON_MALFORMED, f"{cls.KIND}: fields {sorted(map(str, obj))}, expected {list(fields)}"
                                             f" and optionally {sorted(optional_wire_fields(cls))}")  # fmt: skip
    for name in ("seq", "tick", "wall_ns"):
        if isinstance(obj[name], bool) or not isinstance(obj[name], int) or obj[name] < 0:
            raise WireRejected(REASON_MALFORMED, f"{cls.KIND}: field {name!r} is {obj[name]!r}, expected an int >= 0")
    for name in _array_fields(cls):
        try:
            obj[name] = decode_array(obj[name], name).tolist()
        except DecodeError as exc:
            raise WireRejected(exc.reason, str(exc)) from None
    return obj


def json_bytes(obj: dict) -> bytes:
    """Compact JSON; NaN and inf are refused (JSON has none), so the caller counts such a message."""
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
    except (ValueError, TypeError) as exc:
        raise WireRejected(REASON_NON_FINITE, f"not representable in JSON: {exc}") from None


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
