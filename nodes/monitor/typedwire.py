"""The recording's JSON of a well-formed message, with the envelope checked in C as the msgpack is parsed.

jsonwire.wire_to_json_dict decodes to plain values and then checks, in
Python, every field's presence and type: at full rate that was most of the
monitor's own cost (docs/monitor.md, "Cost"). Here msgspec decodes straight
into the kind's typed record (schema/typed_records.py): the kind, the version,
exactly the kind's fields, each of its type, header counters >= 0 and the
wire arrays' envelope are checked by the parser itself. Python is left with what msgspec cannot say: the arrays'
shape against their data, and no NaN or inf in a float.

Anything the typed decoder refuses, or any check here that fails, takes the
strict path, which either accepts the payload or says why with its reason:
the typed path accepts only what the strict path accepts, with the same JSON
bytes (tests/test_typedwire.py compares them on valid, mutated and random
payloads). One difference: the typed record writes the fields in the schema's
order ("kind", the header, the payload), which is the order vhfi's encoder
sends; a foreign sender's map in another order is recorded in that order
too, the same values under the same names, where the strict path keeps the
sender's order.
"""

from __future__ import annotations

import array
import math
import sys
import typing

import msgspec

from vhfi.schema.arrays import wire_count
from vhfi.schema.codec import KINDS
from vhfi.schema.typed_records import WireArray, typed_record

from vhfi.nodes.monitor.jsonwire import KIND_FIELD, json_bytes, non_finite, wire_to_json_dict

_NATIVE_IS_WIRE = sys.byteorder == "little"  # array('d') is native float64; the wire's is little-endian


_BY_STRUCT = {t.struct: t for t in map(typed_record, KINDS.values())}
_DECODER = msgspec.msgpack.Decoder(typing.Union[tuple(_BY_STRUCT)])
_ENCODER = msgspec.json.Encoder()


def _as_lists(wire: WireArray) -> list | None:
    """A well-formed 1-D or 2-D array as (nested) lists of finite floats; None refers it to the strict path."""
    dims = wire.shape
    if wire_count(dims, wire.data) is None:
        return None
    flat = array.array("d", wire.data).tolist()
    if non_finite(flat):  # NaN or inf somewhere: referred, the strict path says why
        return None
    if len(dims) == 1:
        return flat
    cols = dims[1]
    return [flat[i * cols:(i + 1) * cols] for i in range(dims[0])]


class JsonRecord:
    """One message as the recording holds it: its header, its JSON bytes and the JSON's dict, each built on first use.

    Read like the dict (rec["mode"], rec.get, in) by the dashboard's view.
    """

    __slots__ = ("kind", "sender", "seq", "wall_ns", "_source", "_data", "_fields")

    def __init__(self, source, data: bytes | None = None):
        self._source = source  # a typed record with its arrays as lists, or the strict path's dict
        self._data = data
        if type(source) is dict:
            self._fields = source
            self.kind, self.sender, self.seq, self.wall_ns = (source[k] for k in (KIND_FIELD, "sender", "seq", "wall_ns"))
        else:
            self._fields = None
            self.kind, self.sender, self.seq, self.wall_ns = (source.__struct_config__.tag, source.sender, source.seq,
                                                              source.wall_ns)  # fmt: skip

    @property
    def data(self) -> bytes:
        """The record's JSON (a dashboard that records nothing never asks)."""
        if self._data is None:
            self._data = _ENCODER.encode(self._source)
        return self._data

    @property
    def fields(self) -> dict:
        if self._fields is None:
            self._fields = msgspec.to_builtins(self._source)
        return self._fields

    def __getitem__(self, name: str):
        return self.fields[name]

    def get(self, name: str, default=None):
        return self.fields.get(name, default)

    def __contains__(self, name: str) -> bool:
        return name in self.fields


def to_json_record(payload: bytes) -> JsonRecord:
    """A payload as the recording's JSON; raises jsonwire.WireRejected, with the strict path's reason, if it is not one."""
    if _NATIVE_IS_WIRE:
        try:
            rec = _typed_record(payload)
        except (msgspec.DecodeError, msgspec.ValidationError, RecursionError, TypeError, ValueError):
            rec = None  # refused by the typed decoder: the strict path says why, or accepts it after all
        if rec is not None:
            return rec
    obj = wire_to_json_dict(payload)
    return JsonRecord(obj, json_bytes(obj))


def _typed_record(payload: bytes) -> JsonRecord | None:
    """The typed path; None where a check after the parse fails (the strict path decides)."""
    rec = _DECODER.decode(payload)
    typed = _BY_STRUCT[type(rec)]
    for name in typed.arrays:
        wire = getattr(rec, name)
        if wire is not msgspec.UNSET:
            lists = _as_lists(wire)
            if lists is None:
                return None
            setattr(rec, name, lists)  # the record is this call's own: its envelope becomes the lists
    for name in typed.floats:
        value = getattr(rec, name)
        if type(value) is float and not math.isfinite(value):
            return None
    for name in typed.float_maps:
        values = getattr(rec, name)
        if values is not msgspec.UNSET and not all(type(v) is int or math.isfinite(v) for v in values.values()):
            return None
    return JsonRecord(rec)
