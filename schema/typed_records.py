"""A typed msgspec record per message kind, generated from the schema's dataclass: what a parse in C can check.

msgspec decodes a payload straight into such a record (tagged by "kind"), checking the kind, the version,
exactly the kind's fields, each field's wire type, header counters >= 0 and the wire arrays' envelope as it
parses. Each record accepts what the strict paths accept, or less, never more: what it refuses, they decide.
Two users: the monitor's recording (nodes/monitor/typedwire.py) and decode()'s common case (typed_decode.py).
"""

from __future__ import annotations

import dataclasses
import functools
import typing
from collections.abc import Mapping

import msgspec

from vhfi.schema.arrays import WIRE_DTYPE, is_array_field
from vhfi.schema.codec import KIND_FIELD, optional_wire_fields
from vhfi.schema.header import SCHEMA_VERSION, Message

_COUNTERS = ("seq", "tick", "wall_ns")  # header ints the strict paths require >= 0


class WireArray(msgspec.Struct, forbid_unknown_fields=True):
    """A wire array's envelope (schema/arrays.py: encode_array), exactly its three keys."""

    dtype: typing.Literal[WIRE_DTYPE]  # type: ignore[valid-type]
    shape: list[int]
    data: bytes


class TypedRecord(typing.NamedTuple):
    """One kind's typed record, and what is left for Python to check in it."""

    struct: type[msgspec.Struct]
    arrays: tuple[str, ...]  # wire array fields (optional ones may be UNSET)
    floats: tuple[str, ...]  # scalar float fields, Optional ones included
    float_maps: tuple[str, ...]  # mappings of str to float


def _field_type(hint):
    """The msgspec type of a field: what the strict checks accept of its wire value, or less (never more)."""
    if hint in (int, str, bool):
        return hint
    if hint is float:
        return int | float  # an int stays an int in the JSON, as on the strict path; finiteness checked after
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is tuple:  # tuple[int, int] or tuple[int, ...]: the strict path checks the elements only
        return list[_field_type(args[0])]
    if origin is Mapping or hint is Mapping:
        return dict[str, _field_type(args[1])]
    inner = [a for a in args if a is not type(None)]
    if len(inner) == 1 and type(None) in args:
        return _field_type(inner[0]) | None
    raise TypeError(f"no typed wire field for {hint!r}")


def _is_float(hint) -> bool:
    return hint is float or (type(None) in typing.get_args(hint) and float in typing.get_args(hint))


@functools.cache
def typed_record(cls: type[Message]) -> TypedRecord:
    """cls's typed record (a tagged msgspec Struct with its fields and their wire types), built once."""
    hints = typing.get_type_hints(cls)
    optional = optional_wire_fields(cls)
    fields, arrays, floats, float_maps = [], [], [], []
    for f in dataclasses.fields(cls):
        if is_array_field(f):
            t = WireArray
            arrays.append(f.name)
        elif f.name == "version":
            t = typing.Literal[SCHEMA_VERSION]
        elif f.name in _COUNTERS:
            t = typing.Annotated[int, msgspec.Meta(ge=0)]
        else:
            t = _field_type(hints[f.name])
            hint = hints[f.name]
            if _is_float(hint):
                floats.append(f.name)
            elif typing.get_origin(hint) is Mapping and typing.get_args(hint)[1] is float:
                float_maps.append(f.name)
        # A field the wire omits at its default: absent stays absent in the JSON (UNSET is not encoded).
        fields.append((f.name, t | msgspec.UnsetType, msgspec.UNSET) if f.name in optional else (f.name, t))
    struct = msgspec.defstruct(f"Typed{cls.__name__}", fields, tag_field=KIND_FIELD, tag=cls.KIND,
                               forbid_unknown_fields=True, kw_only=True)  # fmt: skip
    return TypedRecord(struct, tuple(arrays), tuple(floats), tuple(float_maps))
