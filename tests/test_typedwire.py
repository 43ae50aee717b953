"""The monitor's typed path (typedwire) agrees with the strict path (jsonwire) on every payload: same JSON bytes
when it accepts, the same refusal and reason when it does not, and it takes the payload itself for the common
case, so that its speed is real (docs/monitor.md, "Cost")."""

from __future__ import annotations

import dataclasses
import json

import msgpack
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from vhfi.nodes.monitor import typedwire
from vhfi.nodes.monitor.jsonwire import WireRejected, json_bytes, wire_to_json_dict
from vhfi.nodes.monitor.typedwire import to_json_record
from vhfi.schema import encode
from vhfi.schema.golden import canonical_examples
from tests.test_fuzz import EXAMPLES, FUZZ, msgpack_maps, msgpack_values, one_field_off, valid_messages


def _strict(raw: bytes):
    """The strict path's outcome: the JSON bytes, or the refusal's reason and text."""
    try:
        obj = wire_to_json_dict(raw)
        return json_bytes(obj), obj
    except WireRejected as exc:
        return ("rejected", exc.reason, str(exc)), None


def _outcome(raw: bytes):
    try:
        rec = to_json_record(raw)
        return rec.data, rec
    except WireRejected as exc:
        return ("rejected", exc.reason, str(exc)), None


def _disagreements(raw: bytes) -> list[str]:
    """What differs between the typed path and the strict path on raw: bytes or refusal, header, dict."""
    (want, obj), (got, rec) = _strict(raw), _outcome(raw)
    if got != want:
        return [f"typed {got!r}; strict {want!r}"]
    out = []
    if rec is not None:  # the header the recorder reads, and the dict the dashboard reads
        if (rec.kind, rec.sender, rec.seq, rec.wall_ns) != (obj["kind"], obj["sender"], obj["seq"], obj["wall_ns"]):
            out.append(f"header {(rec.kind, rec.sender, rec.seq, rec.wall_ns)!r}")
        if rec.fields != obj or list(rec.fields) != list(obj):
            out.append(f"fields {rec.fields!r}; strict {obj!r}")
    return out


def _typed_takes(raw: bytes) -> bool:
    try:
        return typedwire._typed_record(raw) is not None
    except Exception:  # noqa: BLE001 - any refusal: the strict path decides
        return False


@pytest.mark.parametrize("kind", sorted(canonical_examples()))
def test_every_kind_takes_the_typed_path_with_the_strict_paths_bytes(kind):
    raw = encode(canonical_examples()[kind])
    assert _typed_takes(raw), f"{kind}: the common case fell back to the strict path"
    assert _disagreements(raw) == []


def test_a_laws_optional_terms_present_or_absent_give_the_strict_paths_bytes():
    law = canonical_examples()["feedback_law"]
    k = law.b_nm.shape[0]
    with_terms = dataclasses.replace(law, b_dot_nm_s=np.full(k, 0.5), base_quat_wxyz=np.array([1.0, 0, 0, 0]),
                                     b_no_imu_nm=np.full(k, -0.25))  # fmt: skip
    for msg in (law, with_terms):
        raw = encode(msg)
        assert _typed_takes(raw)
        assert _disagreements(raw) == []


NASTY = {
    "nan in an array": lambda w: {**w, "q_rad": {**w["q_rad"], "data": np.array([np.nan, 1.0]).tobytes()}},
    "inf in an array": lambda w: {**w, "tau_nm": {**w["tau_nm"], "data": np.array([1.0, -np.inf]).tobytes()}},
    "sum overflows": lambda w: {**w, "v_rad_s": {**w["v_rad_s"], "data": np.array([1.7e308, 1.7e308]).tobytes()}},
    "bool for an int": lambda w: {**w, "board_id": True},
    "float for an int": lambda w: {**w, "law_seq": 1.0},
    "negative seq": lambda w: {**w, "seq": -1},
    "version as bool": lambda w: {**w, "version": True},
    "3 joints": lambda w: {**w, "joint_index": [0, 1, 2]},
    "extra key in an array": lambda w: {**w, "q_rad": {**w["q_rad"], "x": 1}},
    "3-D array": lambda w: {**w, "q_rad": {"dtype": "<f8", "shape": [1, 1, 2], "data": w["q_rad"]["data"]}},
    "short data": lambda w: {**w, "q_rad": {**w["q_rad"], "data": w["q_rad"]["data"][:-1]}},
    "nil array": lambda w: {**w, "q_rad": None},
    "int key": lambda w: {**w, 5: 1},
}


@pytest.mark.parametrize("case", sorted(NASTY))
def test_a_nasty_board_state_gives_the_strict_paths_outcome(case):
    wire = msgpack.unpackb(encode(canonical_examples()["board_state"]), raw=False)
    assert _disagreements(msgpack.packb(NASTY[case](wire), use_bin_type=True)) == []


def test_a_foreign_key_order_is_recorded_in_the_schemas_order_with_the_same_values():
    """vhfi's encoder sends "kind", the header, then the payload; a map in another order is no other message."""
    for kind in ("board_state", "feedback_law", "linearization"):
        wire = msgpack.unpackb(encode(canonical_examples()[kind]), raw=False)
        raw = msgpack.packb(dict(reversed(list(wire.items()))), use_bin_type=True)
        (strict, obj), (typed, rec) = _strict(raw), _outcome(raw)
        assert rec is not None and _typed_takes(raw)
        assert json.loads(typed) == json.loads(strict) == rec.fields
        assert list(rec.fields) == list(wire)  # the canonical order, not the sender's
        assert list(obj) == list(reversed(list(wire)))


def test_a_record_reads_like_its_dict():
    rec = to_json_record(encode(canonical_examples()["board_state"]))
    assert rec["mode"] == rec.get("mode") == rec.fields["mode"] and "mode" in rec and "nope" not in rec
    assert rec.get("nope", 7) == 7
    assert json.loads(rec.data) == rec.fields


def test_a_non_finite_scalar_or_mapping_value_is_refused_with_the_strict_reason():
    for kind, field, value in (("linearization", "compute_us", float("nan")),
                               ("telemetry", "values", {"rtf": float("inf")})):  # fmt: skip
        wire = msgpack.unpackb(encode(canonical_examples()[kind]), raw=False)
        raw = msgpack.packb({**wire, field: value}, use_bin_type=True)
        assert not _typed_takes(raw)
        assert _disagreements(raw) == []
        assert _strict(raw)[0][1] == "non_finite"


@FUZZ
@given(raw=valid_messages().map(encode))
def test_valid_messages_take_the_typed_path_with_the_strict_paths_bytes(raw):
    assert _typed_takes(raw)
    assert _disagreements(raw) == []


@FUZZ
@given(raw=one_field_off(EXAMPLES))
def test_a_message_one_field_off_gives_the_strict_paths_outcome(raw):
    assert _disagreements(raw) == []


@FUZZ
@given(raw=msgpack_maps() | st.binary(max_size=256) | msgpack_values.map(lambda v: msgpack.packb(v, use_bin_type=True)))
def test_arbitrary_payloads_give_the_strict_paths_outcome(raw):
    assert _disagreements(raw) == []
