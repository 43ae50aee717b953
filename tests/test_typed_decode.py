"""decode()'s typed common case (schema/typed_decode.py) gives the strict path's message, or its refusal with the
same reason and text, for every payload; and valid messages take it, so that its speed is real."""

from __future__ import annotations

import dataclasses

import msgpack
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from vhfi.schema import BoardState, DecodeError, FeedbackLaw, Linearization, decode, encode
from vhfi.schema.codec import decode_strict
from vhfi.schema.golden import canonical_examples
from vhfi.schema.typed_decode import typed_decode
from tests.test_fuzz import EXAMPLES, FUZZ, msgpack_maps, msgpack_values, one_field_off, valid_messages

TYPED = (BoardState, Linearization, FeedbackLaw)
SHAPES = [dict(), dict(n_joints=6), dict(n_joints=12), dict(n_joints=12, floating=True)]


def _same(a, b) -> bool:
    """The same message: type, and every field's value and type; arrays by dtype, shape, bits and read-only flag."""
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not (type(x) is type(y) is np.ndarray and x.dtype == y.dtype and x.shape == y.shape
                    and x.tobytes() == y.tobytes() and not x.flags.writeable and not y.flags.writeable):  # fmt: skip
                return False
        elif type(x) is not type(y) or x != y:
            return False
    return True


def _outcome(decoder, raw, cls, **kw):
    try:
        return decoder(raw, cls, **kw)
    except DecodeError as exc:
        return ("refused", exc.reason, exc.field, str(exc))


def _disagreement(raw, cls, **kw) -> str | None:
    """None when decode() gives what decode_strict gives (the same message, or the same refusal); else both."""
    want, got = _outcome(decode_strict, raw, cls, **kw), _outcome(decode, raw, cls, **kw)
    same = got == want if isinstance(want, tuple) or isinstance(got, tuple) else _same(got, want)
    return None if same else f"decode: {got!r}; decode_strict: {want!r}"


@pytest.mark.parametrize("kind", ["board_state", "linearization", "feedback_law"])
def test_each_kind_takes_the_typed_path_to_the_strict_paths_message(kind):
    msg = canonical_examples()[kind]
    raw = encode(msg)
    assert typed_decode(raw, type(msg)) is not None, "the common case fell back to the strict path"
    for kw in SHAPES:
        for cls in TYPED:
            assert _disagreement(raw, cls, **kw) is None


NASTY = {
    "nan in q": lambda w: {**w, "q_rad": {**w["q_rad"], "data": np.array([np.nan, 1.0]).tobytes()}},
    "short data": lambda w: {**w, "tau_nm": {**w["tau_nm"], "data": w["tau_nm"]["data"][:-1]}},
    "3 joints": lambda w: {**w, "joint_index": [0, 1, 2]},
    "same joint twice": lambda w: {**w, "joint_index": [1, 1]},
    "bool board": lambda w: {**w, "board_id": True},
    "float law_seq": lambda w: {**w, "law_seq": 1.0},
    "law_seq -2": lambda w: {**w, "law_seq": -2},
    "safe without reason": lambda w: {**w, "mode": "safe"},
    "unknown mode": lambda w: {**w, "mode": "armed-ish"},
    "version 2": lambda w: {**w, "version": 2},
    "empty sender": lambda w: {**w, "sender": ""},
    "seq 2**63": lambda w: {**w, "seq": 2**63},
    "2-D q": lambda w: {**w, "q_rad": {"shape": [1, 2], "dtype": "<f8", "data": w["q_rad"]["data"]}},
    "big-endian": lambda w: {**w, "q_rad": {**w["q_rad"], "dtype": ">f8"}},
    "extra field": lambda w: {**w, "extra": 1},
    "no kind": lambda w: {k: v for k, v in w.items() if k != "kind"},
    "another kind": lambda w: {**w, "kind": "feedback_law"},
    "bin sender": lambda w: {**w, "sender": b"board0"},
    "65 dimensions": lambda w: {**w, "q_rad": {"shape": [1] * 65, "dtype": "<f8", "data": bytes(8)}},
    "65 empty dimensions": lambda w: {**w, "v_rad_s": {"shape": [0] * 65, "dtype": "<f8", "data": b""}},
}


@pytest.mark.parametrize("case", sorted(NASTY))
def test_a_nasty_board_state_gets_the_strict_paths_outcome(case):
    wire = msgpack.unpackb(encode(canonical_examples()["board_state"]), raw=False)
    raw = msgpack.packb(NASTY[case](wire), use_bin_type=True)
    for kw in SHAPES[:2]:
        assert _disagreement(raw, BoardState, **kw) is None


def test_a_linearization_or_law_at_an_edge_gets_the_strict_paths_outcome():
    lin = msgpack.unpackb(encode(canonical_examples()["linearization"]), raw=False)
    law = msgpack.unpackb(encode(canonical_examples()["feedback_law"]), raw=False)
    cases = [(Linearization, {**lin, "withheld": ""}),  # present at its default: refused
             (Linearization, {**lin, "compute_us": 3}),  # an int: widened by the strict path
             (Linearization, {**lin, "compute_us": -1.0}),
             (Linearization, {**lin, "tau_dot_nm_s": None}),
             (FeedbackLaw, {**law, "apply_tick": law["state_tick"] - 1}),
             (FeedbackLaw, {**law, "mode": "zoh"}),  # with a non-zero A
             (FeedbackLaw, {**law, "base_quat_wxyz": {"shape": [4], "dtype": "<f8", "data": np.ones(4).tobytes()}}),
             (FeedbackLaw, {**law, "b_dot_nm_s": None}),
             (FeedbackLaw, {**law, "A_rows": {"shape": [1] * 65, "dtype": "<f8", "data": bytes(8)}}),
             (Linearization, {**lin, "x": {"shape": [1] * 65, "dtype": "<f8", "data": bytes(8)}})]  # fmt: skip
    for cls, wire in cases:
        for kw in SHAPES:
            assert _disagreement(msgpack.packb(wire, use_bin_type=True), cls, **kw) is None


@FUZZ
@given(msg=valid_messages())
def test_valid_messages_take_the_typed_path_to_the_strict_paths_message(msg):
    raw = encode(msg)
    if type(msg) in TYPED:
        assert typed_decode(raw, type(msg)) is not None
    for cls in TYPED:
        assert _disagreement(raw, cls) is None


@FUZZ
@given(raw=one_field_off(EXAMPLES), cls=st.sampled_from(TYPED), shape=st.sampled_from(SHAPES))
def test_a_message_one_field_off_gets_the_strict_paths_outcome(raw, cls, shape):
    assert _disagreement(raw, cls, **shape) is None


@FUZZ
@given(raw=msgpack_maps() | st.binary(max_size=256) | msgpack_values.map(lambda v: msgpack.packb(v, use_bin_type=True)),
       cls=st.sampled_from(TYPED))  # fmt: skip
def test_arbitrary_payloads_get_the_strict_paths_outcome(raw, cls):
    assert _disagreement(raw, cls) is None


def _packed_pairs(pairs) -> bytes:
    """A msgpack map from (key, value) pairs, repeats allowed (a dict cannot hold them)."""
    packer = msgpack.Packer(use_bin_type=True)
    return packer.pack_map_header(len(pairs)) + b"".join(packer.pack(k) + packer.pack(v) for k, v in pairs)


def test_a_repeated_key_gets_the_strict_paths_outcome():
    items = list(msgpack.unpackb(encode(canonical_examples()["board_state"]), raw=False).items())
    for extra in (("kind", "health"), ("kind", "board_state"), ("seq", 7), ("seq", -1), ("mode", "idle"),
                  ("q_rad", {"shape": [2], "dtype": "<f8", "data": np.array([np.nan, 0.0]).tobytes()})):  # fmt: skip
        for pairs in ([extra, *items], [*items, extra]):
            assert _disagreement(_packed_pairs(pairs), BoardState) is None


def test_numpys_errors_inside_the_typed_checks_become_the_strict_paths_refusal():
    """Under np.errstate(all="raise") a huge attitude overflows in the norm: the strict path refuses it, and so
    must decode(), never raise FloatingPointError."""
    law = msgpack.unpackb(encode(canonical_examples()["feedback_law"]), raw=False)
    cols = law["A_rows"]["shape"][1] + 6
    k = law["A_rows"]["shape"][0]
    huge = {**law, "A_rows": {"shape": [k, cols], "dtype": "<f8", "data": np.ones((k, cols)).tobytes()},
            "base_quat_wxyz": {"shape": [4], "dtype": "<f8", "data": np.array([1e200, 1e200, 0.0, 0.0]).tobytes()},
            "b_no_imu_nm": {"shape": [k], "dtype": "<f8", "data": np.zeros(k).tobytes()}}  # fmt: skip
    with np.errstate(all="raise"):
        assert _disagreement(msgpack.packb(huge, use_bin_type=True), FeedbackLaw) is None
