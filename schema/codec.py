"""The one encode/decode pair: messages to deterministic msgpack bytes and strictly back."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from typing import Any, TypeVar, overload

import msgpack
import numpy as np

from vhfi.schema.arrays import decode_array, encode_array, is_array_field
from vhfi.schema.checks import describe
from vhfi.schema.errors import (
    REASON_MALFORMED,
    REASON_UNKNOWN_KIND,
    REASON_VERSION,
    REASON_WRONG_KIND,
    DecodeError,
)
from vhfi.schema.fields import is_at_default, is_omitted_at_default
from vhfi.schema.header import SCHEMA_VERSION, Message
from vhfi.schema.messages import MESSAGE_TYPES, validate_n_joints

KIND_FIELD = "kind"
MAX_PAYLOAD_BYTES = 1 << 20  # a Bolt law is well under 1 KiB; refuse to parse anything huge
KINDS: Mapping[str, type[Message]] = {cls.KIND: cls for cls in MESSAGE_TYPES}

M = TypeVar("M", bound=Message)


@functools.cache
def wire_fields(cls: type[Message]) -> tuple[str, ...]:
    """Field names every `cls` message carries, in wire order: header first, then payload (after "kind")."""
    return tuple(f.name for f in dataclasses.fields(cls) if not is_omitted_at_default(f))


@functools.cache
def optional_wire_fields(cls: type[Message]) -> Mapping[str, Any]:
    """Fields carried only when they differ from their default, with that default (schema/fields.py)."""
    return {f.name: f.default for f in dataclasses.fields(cls) if is_omitted_at_default(f)}


@functools.cache
def _decoders(cls: type[Message]) -> tuple[tuple[str, bool], ...]:
    """(name, is an array field) in wire order; cached, since every message on the hot path asks."""
    return tuple((f.name, is_array_field(f)) for f in dataclasses.fields(cls))


def _to_wire(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return encode_array(value)
    if isinstance(value, tuple):
        return list(value)
    if isinstance(value, Mapping):
        return dict(value)  # already sorted by the constructor
    return value


def encode(msg: Message) -> bytes:
    """Msgpack bytes for `msg`; the same message always gives the same bytes."""
    if type(msg) not in MESSAGE_TYPES:
        raise TypeError(f"encode: got {type(msg).__name__}, expected one of {[c.__name__ for c in MESSAGE_TYPES]}")
    # Insertion order is the wire order: "kind", header, payload (dataclass field order).
    wire: dict[str, Any] = {KIND_FIELD: msg.KIND}
    optional = optional_wire_fields(type(msg))
    for name, _ in _decoders(type(msg)):
        value = getattr(msg, name)
        if name in optional and is_at_default(value, optional[name]):
            continue  # at its default: absent, so the bytes are those of the schema before the field existed
        wire[name] = _to_wire(value)
    return msgpack.packb(wire, use_bin_type=True)


def _unpack(payload: Any) -> dict[Any, Any]:
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise DecodeError(f"payload: got {describe(payload)}, expected bytes")
    size = memoryview(payload).nbytes
    if size > MAX_PAYLOAD_BYTES:
        raise DecodeError(f"payload: got {size} bytes, expected at most {MAX_PAYLOAD_BYTES}")
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True, use_list=True)
    except Exception as exc:  # msgpack raises a zoo of types (ExtraData, FormatError, ValueError, ...)
        raise DecodeError(
            f"payload: {size} bytes are not valid msgpack ({type(exc).__name__}{': ' if str(exc) else ''}{exc}); "
            "expected one complete msgpack map"
        ) from exc
    if not isinstance(obj, dict):
        raise DecodeError(f"payload: got {describe(obj)}, expected a msgpack map with a {KIND_FIELD!r} field")
    return obj


def _kind_class(obj: dict[Any, Any], expected_kind: type[Message] | None) -> type[Message]:
    if KIND_FIELD not in obj:
        raise DecodeError(f"missing field {KIND_FIELD!r}, expected one of {sorted(KINDS)}", field=KIND_FIELD)
    kind = obj[KIND_FIELD]
    cls = KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise DecodeError(
            f"field {KIND_FIELD!r}: unknown kind {describe(kind)}, expected one of {sorted(KINDS)}",
            reason=REASON_UNKNOWN_KIND,
            field=KIND_FIELD,
        )
    if expected_kind is not None and cls is not expected_kind:
        raise DecodeError(
            f"field {KIND_FIELD!r}: got {kind!r}, expected {expected_kind.KIND!r}",
            reason=REASON_WRONG_KIND,
            field=KIND_FIELD,
        )
    return cls


def _check_version(obj: dict[Any, Any], kind: str) -> None:
    # Checked before the field set: another version may legitimately have other fields.
    version = obj.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version != SCHEMA_VERSION:
        got = "missing" if "version" not in obj else describe(version)
        raise DecodeError(
            f"{kind}: field 'version': got {got}, expected {SCHEMA_VERSION} (SCHEMA_VERSION)",
            reason=REASON_VERSION,
            field="version",
        )


def _check_field_set(obj: dict[Any, Any], cls: type[Message]) -> None:
    expected = wire_fields(cls)
    if len(obj) == len(expected) + 1 and all(name in obj for name in expected):
        return  # the common case: exactly the expected keys (plus "kind", checked before)
    optional = optional_wire_fields(cls)
    keys = [k for k in obj if k != KIND_FIELD]
    unknown = sorted(str(k) for k in keys if k not in expected and k not in optional)
    missing = [name for name in expected if name not in obj]
    # One encoding per message: an optional field present at its default is not the encoder's output.
    at_default = [name for name, default in optional.items() if name in obj and obj[name] == default]
    if unknown or missing or at_default:
        parts = [f"unknown field(s) {unknown}"] if unknown else []
        parts += [f"missing field(s) {missing}"] if missing else []
        parts += [f"field(s) {at_default} at their default (expected absent)"] if at_default else []
        also = f" (and optionally {list(optional)})" if optional else ""
        raise DecodeError(
            f"{cls.KIND}: {', '.join(parts)}; expected exactly {list(expected)}{also}",
            reason=REASON_MALFORMED,
            field=(unknown or missing or at_default)[0],
        )


@functools.cache
def _typed_decode():
    """schema/typed_decode.py's entry, imported on first use: that module imports this one."""
    from vhfi.schema.typed_decode import typed_decode

    return typed_decode


def _fits(msg: Message, n_joints: int, floating: bool) -> bool:
    try:
        msg.check_n_joints(n_joints, floating)
        return True
    except DecodeError:
        return False  # the strict path below raises it with the kind's name


@overload
def decode(payload: bytes, expected_kind: type[M], *, n_joints: int | None = None, floating: bool = False) -> M: ...
@overload
def decode(payload: bytes, expected_kind: None = None, *, n_joints: int | None = None,
           floating: bool = False) -> Message: ...
def decode(payload: bytes, expected_kind: type[Message] | None = None, *, n_joints: int | None = None,
           floating: bool = False) -> Message:
    """Strictly decode one message; every rejection raises DecodeError naming the field and the expectation.

    expected_kind: the message class the receiver accepts (None: any kind).
    n_joints: when given, shapes must fit a robot with this many joints
        (A: (n, 2n), A_rows: (k, 2n), x: (2n,), joint_index < n).
    floating: with n_joints, the robot stands on the ground: x and A carry the IMU's 6 columns more, and a
        FeedbackLaw its attitude (schema/messages.py, BASE_COLUMNS).
    """
    _check_arguments(expected_kind, n_joints)
    if expected_kind is not None:
        msg = _typed_decode()(payload, expected_kind)  # the common case, parsed in C; None: decided below
        if msg is not None and (n_joints is None or _fits(msg, n_joints, floating)):
            return msg
    return _decode_strict(payload, expected_kind, n_joints, floating)


def decode_strict(payload: bytes, expected_kind: type[Message] | None = None, *, n_joints: int | None = None,
                  floating: bool = False) -> Message:
    """decode() without its typed common case (schema/typed_decode.py): every payload through the checks below."""
    _check_arguments(expected_kind, n_joints)
    return _decode_strict(payload, expected_kind, n_joints, floating)


def _check_arguments(expected_kind: type[Message] | None, n_joints: int | None) -> None:
    """The caller's arguments (not the payload): a programming error, raised as such."""
    if expected_kind is not None and expected_kind not in MESSAGE_TYPES:
        raise TypeError(f"expected_kind: got {expected_kind!r}, expected one of {[c.__name__ for c in MESSAGE_TYPES]}")
    if n_joints is not None:
        validate_n_joints(n_joints)


def _decode_strict(payload: bytes, expected_kind: type[Message] | None, n_joints: int | None,
                   floating: bool) -> Message:  # fmt: skip
    obj = _unpack(payload)
    cls = _kind_class(obj, expected_kind)
    _check_version(obj, cls.KIND)
    _check_field_set(obj, cls)
    try:
        kwargs: dict[str, Any] = {}
        for name, is_array in _decoders(cls):
            if name not in obj:
                continue  # an optional field at its default (the field set was checked above)
            raw = obj[name]
            kwargs[name] = decode_array(raw, name) if is_array else raw
        msg = cls(**kwargs)
        if n_joints is not None:
            msg.check_n_joints(n_joints, floating)
    except DecodeError as exc:
        raise DecodeError(f"{cls.KIND}: {exc}", reason=exc.reason, field=exc.field) from exc
    except (TypeError, ValueError, ArithmeticError) as exc:  # numpy surprises must not escape as tracebacks
        raise DecodeError(
            f"{cls.KIND}: rejected ({type(exc).__name__}: {exc}), expected a well-formed message"
        ) from exc
    return msg
