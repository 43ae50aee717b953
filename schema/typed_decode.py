"""The strict decoder's common case for the command path's messages, parsed in C: the same message as decode().

decode() unpacks the msgpack to plain values and then checks, in Python, the field set, every wire array's
envelope, and each field again as the dataclass is built: about 50 µs per FeedbackLaw on the development VM
(2026-12-17), at every board for every law, and as much per BoardState at the controller, all on the command
path's critical loop. Here msgspec decodes a BoardState, a Linearization or a FeedbackLaw straight into its typed
record (schema/typed_records.py, the monitor's too), which checks the kind, exactly the kind's fields and each
one's wire type as it parses. What is left
(ranges, shapes, finite values, modes, the attitude's norm) is the dataclass's own checks in the common case
(command_encoder.plain_law and plain_linearization, plain_board_state here), and the message is then built
from those values without checking them again.

Anything the typed decoder refuses, or any check that fails, returns None: decode() then runs the strict path,
which refuses with its own reason and text (or, for a case this path leaves to it, accepts). So a payload gets
the very message, or the very refusal, either way (tests/test_typed_decode.py compares both on valid, mutated
and random payloads).
"""

from __future__ import annotations

import dataclasses
import sys
import typing

import msgspec
import numpy as np

from vhfi.schema.arrays import WIRE_DTYPE, wire_count
from vhfi.schema.codec import MAX_PAYLOAD_BYTES
from vhfi.schema.command_encoder import _plain_array, _plain_int, _plain_text, plain_law, plain_linearization
from vhfi.schema.header import HEADER_FIELDS, SCHEMA_VERSION, SEQ_LIMIT
from vhfi.schema.messages import BoardState, FeedbackLaw, Linearization
from vhfi.schema.modes import BOARD_MODES, MODE_SAFE, SAFE_NONE, SAFE_REASONS
from vhfi.schema.typed_records import WireArray, typed_record

_NATIVE_IS_WIRE = sys.byteorder == "little"  # np.frombuffer reads the wire's little-endian float64 as native
UNSET = msgspec.UNSET


TYPED = (BoardState, Linearization, FeedbackLaw)
_RECORDS = {cls: typed_record(cls).struct for cls in TYPED}
_HEADER = HEADER_FIELDS
# The payload fields each builder below sets: a schema change that adds or removes one stops this path, since the
# message is built from these alone.
_BUILT = {BoardState: ("board_id", "joint_index", "q_rad", "v_rad_s", "tau_nm", "mode", "safe_reason", "law_seq"),
          Linearization: ("state_tick", "x", "tau_nm", "A", "controller", "compute_us", "withheld", "tau_dot_nm_s"),
          FeedbackLaw: ("board_id", "A_rows", "b_nm", "apply_tick", "state_tick", "mode", "b_dot_nm_s",
                        "base_quat_wxyz", "b_no_imu_nm")}  # fmt: skip
for _cls, _names in _BUILT.items():
    if {*_HEADER, *_names} != {f.name for f in dataclasses.fields(_cls)}:
        raise RuntimeError(f"{_cls.__name__}'s fields changed: update schema/typed_decode.py")
# One decoder over the union: decoding a single tagged type would take a map without its "kind" as that type.
_DECODER = msgspec.msgpack.Decoder(typing.Union[tuple(_RECORDS.values())])


def _array(wire: WireArray) -> np.ndarray | None:
    """decode_array's result (a read-only float64 view of the payload) for a well-formed 1-D or 2-D map (all
    these kinds carry); else None. (The record's type has already refused any dtype but the wire's.)"""
    if wire_count(wire.shape, wire.data) is None:
        return None
    return np.frombuffer(wire.data, dtype=WIRE_DTYPE).reshape(wire.shape)


def _arrays(record, names: tuple[str, ...]) -> dict | None:
    out = {}
    for name in names:
        wire = getattr(record, name)
        if wire is UNSET:
            out[name] = None  # absent: the dataclass's default
            continue
        arr = _array(wire)
        if arr is None:
            return None
        out[name] = arr
    return out


def _header(record) -> dict | None:
    if not (record.version == SCHEMA_VERSION and _plain_text(record.sender) and _plain_int(record.seq, SEQ_LIMIT - 1)
            and _plain_int(record.tick) and _plain_int(record.wall_ns)):  # fmt: skip
        return None
    return {"version": record.version, "sender": record.sender, "seq": record.seq, "tick": record.tick,
            "wall_ns": record.wall_ns}  # fmt: skip


def plain_board_state(f: dict) -> bool:
    """Everything BoardState checks of its payload fields, for the common case; False: let it decide."""
    joints = f["joint_index"]
    if not (type(joints) is tuple and len(joints) == 2 and all(_plain_int(j) for j in joints)
            and joints[0] != joints[1] and _plain_int(f["board_id"])):  # fmt: skip
        return False
    if not all(_plain_array(f[name], (2,)) for name in ("q_rad", "v_rad_s", "tau_nm")):
        return False
    mode, reason, law_seq = f["mode"], f["safe_reason"], f["law_seq"]
    return (mode in BOARD_MODES and reason in SAFE_REASONS and (mode == MODE_SAFE) == (reason != SAFE_NONE)
            and type(law_seq) is int and -1 <= law_seq <= SEQ_LIMIT - 1)  # fmt: skip


def _board_state(record) -> dict | None:
    arrays = _arrays(record, ("q_rad", "v_rad_s", "tau_nm"))
    if arrays is None:
        return None
    f = {"board_id": record.board_id, "joint_index": tuple(record.joint_index), **arrays, "mode": record.mode,
         "safe_reason": record.safe_reason, "law_seq": record.law_seq}  # fmt: skip
    return f if plain_board_state(f) else None


def _linearization(record) -> dict | None:
    if record.withheld == "":
        return None  # present at its default: the strict path refuses that encoding
    arrays = _arrays(record, ("x", "tau_nm", "A", "tau_dot_nm_s"))
    if arrays is None:
        return None
    f = {"state_tick": record.state_tick, **arrays, "controller": record.controller, "compute_us": record.compute_us,
         "withheld": "" if record.withheld is UNSET else record.withheld}  # fmt: skip
    return f if plain_linearization(f) else None


def _feedback_law(record) -> dict | None:
    arrays = _arrays(record, ("A_rows", "b_nm", "b_dot_nm_s", "base_quat_wxyz", "b_no_imu_nm"))
    if arrays is None:
        return None
    f = {"board_id": record.board_id, **arrays, "apply_tick": record.apply_tick, "state_tick": record.state_tick,
         "mode": record.mode}  # fmt: skip
    return f if plain_law(f) else None


_PAYLOAD = {_RECORDS[BoardState]: _board_state, _RECORDS[Linearization]: _linearization,
            _RECORDS[FeedbackLaw]: _feedback_law}


def typed_decode(payload, cls: type) -> object | None:
    """The message decode(payload, cls) gives, when the payload is the common case; None: ask decode()."""
    expected = _RECORDS.get(cls)
    if expected is None or not _NATIVE_IS_WIRE or type(payload) is not bytes or len(payload) > MAX_PAYLOAD_BYTES:
        return None
    try:
        record = _DECODER.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError, RecursionError):
        return None
    if type(record) is not expected:
        return None  # another kind: the strict path says so
    try:
        header = _header(record)
        fields = None if header is None else _PAYLOAD[type(record)](record)
    except (TypeError, ValueError, ArithmeticError):  # numpy's surprises: the strict path turns them into refusals
        return None
    if fields is None:
        return None
    msg = object.__new__(cls)  # the values are the ones the dataclass would keep: set, not checked again
    for name, value in (*header.items(), *fields.items()):
        object.__setattr__(msg, name, value)
    return msg
