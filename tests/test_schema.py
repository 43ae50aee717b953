"""Wire contract: round trips, golden bytes, strict rejection, Inbox ordering and counting, key helpers."""

from __future__ import annotations

import copy
import dataclasses
import logging
import pickle
from collections.abc import Callable
from typing import Any

import msgpack
import numpy as np
import pytest

from vhfi import schema as s
from vhfi.schema import (
    ArmCommand,
    BoardState,
    DecodeError,
    FeedbackLaw,
    Health,
    Inbox,
    KeyExprError,
    Linearization,
    Message,
    Telemetry,
    decode,
    encode,
)
from vhfi.schema.errors import ConfigError
from vhfi.schema.golden import GOLDEN_DIR, WALL_NS, canonical_examples, check_golden, golden_path

EXAMPLES = canonical_examples()
HDR: dict[str, Any] = {"sender": "t", "seq": 1, "tick": 10, "wall_ns": WALL_NS}


def _lin(n: int, **kw: Any) -> Linearization:
    rng = np.random.default_rng(n)
    fields = dict(HDR, state_tick=10, x=rng.normal(size=2 * n), tau_nm=rng.normal(size=n),
                  A=rng.normal(size=(n, 2 * n)), controller="id", compute_us=1.5)
    return Linearization(**(fields | kw))


def _law(n: int = 6, k: int = 2, **kw: Any) -> FeedbackLaw:
    rng = np.random.default_rng(100 + n)
    fields = dict(HDR, board_id=0, A_rows=rng.normal(size=(k, 2 * n)), b_nm=rng.normal(size=k),
                  apply_tick=50, state_tick=10, mode="interp")
    return FeedbackLaw(**(fields | kw))


def _state(**kw: Any) -> BoardState:
    fields = dict(HDR, board_id=0, joint_index=(0, 1), q_rad=[0.1, -0.2], v_rad_s=[1.0, 2.0],
                  tau_nm=[0.0, -0.0], mode="armed", safe_reason="", law_seq=-1)
    return BoardState(**(fields | kw))


ROUND_TRIP_CASES: dict[str, Callable[[], Message]] = {
    **{f"golden_{k}": (lambda m=m: m) for k, m in EXAMPLES.items()},
    "state_idle": lambda: _state(mode="idle"),
    "state_safe_limit": lambda: _state(mode="safe", safe_reason="limit", law_seq=0),
    "state_safe_disarmed": lambda: _state(mode="safe", safe_reason="disarmed", joint_index=(5, 4)),
    "state_extreme_floats": lambda: _state(q_rad=[1e308, 5e-324], v_rad_s=[-1e-300, 3.0]),
    "lin_n1": lambda: _lin(1),
    "lin_n3": lambda: _lin(3),
    "lin_n6_rl": lambda: _lin(6, controller="rl", compute_us=0),
    "lin_withheld": lambda: _lin(6, tau_nm=np.zeros(6), A=np.zeros((6, 12)), withheld="controller output holds NaN"),
    "law_zoh": lambda: _law(mode="zoh", A_rows=np.zeros((2, 12))),
    "law_diag_k1": lambda: _law(k=1, mode="diag"),
    "law_withheld": lambda: _law(mode="withheld", A_rows=np.zeros((2, 12)), b_nm=np.zeros(2)),
    "law_apply_now": lambda: _law(apply_tick=10),
    "arm_false": lambda: ArmCommand(**HDR, board_id=2, arm=False),
    "arm_max_seq": lambda: ArmCommand(**(HDR | {"seq": 2**63 - 1}), board_id=0, arm=True),
    "arm_seq0": lambda: ArmCommand(**(HDR | {"seq": 0, "tick": 0, "wall_ns": 0}), board_id=0, arm=True),
    "health_minimal": lambda: Health(**HDR, node="monitor", status="ok", counters={}),
    "health_numpy_ints": lambda: Health(**HDR, node="b0", status="safe", counters={"x": np.int64(3)}, mode="safe",
                                        safe_reason="stale_peer"),
    "telemetry_empty": lambda: Telemetry(**HDR, node="plant", values={}),
    "telemetry_int_widened": lambda: Telemetry(**HDR, node="plant", values={"overruns": 3, "rtf": 0.5}),
}


@pytest.mark.parametrize("case", ROUND_TRIP_CASES, ids=str)
def test_round_trip(case: str) -> None:
    msg = ROUND_TRIP_CASES[case]()
    payload = encode(msg)
    back = decode(payload, type(msg))
    assert back == msg
    assert type(back) is type(msg)
    assert encode(back) == payload  # re-encoding is byte-stable
    assert decode(payload) == msg  # expected_kind is optional
    for f in dataclasses.fields(back):
        value = getattr(back, f.name)
        if isinstance(value, np.ndarray):
            assert value.dtype == np.float64 and not value.flags.writeable


def test_equality_sees_every_field() -> None:
    law = _law()
    assert law != dataclasses.replace(law, seq=2)
    assert law != dataclasses.replace(law, b_nm=law.b_nm + 1.0)
    assert law != _law(n=3)
    assert law != EXAMPLES["arm_command"]


@pytest.mark.parametrize("kind", sorted(EXAMPLES))
def test_golden_bytes(kind: str) -> None:
    golden = golden_path(kind).read_bytes()
    assert encode(EXAMPLES[kind]) == golden
    assert decode(golden, type(EXAMPLES[kind]), n_joints=6) == EXAMPLES[kind]


def test_golden_files_complete() -> None:
    assert sorted(p.stem for p in GOLDEN_DIR.glob("*.bin")) == sorted(s.KINDS)
    assert check_golden() == []


def test_withheld_linearization_adds_one_key_and_the_plain_one_is_unchanged() -> None:
    # "withheld" is on the wire only when set, so every linearization a controller sends keeps its bytes.
    plain = EXAMPLES["linearization"]
    assert "withheld" not in msgpack.unpackb(encode(plain), raw=False)
    zeros = dataclasses.replace(plain, tau_nm=np.zeros(6), A=np.zeros((6, 12)))
    refused = dataclasses.replace(zeros, withheld="controller output holds NaN or inf")
    wire = msgpack.unpackb(encode(refused), raw=False)
    assert wire.pop("withheld") == "controller output holds NaN or inf"
    assert wire == msgpack.unpackb(encode(zeros), raw=False)
    assert "withheld" not in s.wire_fields(Linearization)  # not required: older senders' messages decode


def test_encoding_independent_of_insertion_order() -> None:
    a = Health(**HDR, node="n", status="ok", counters={"b": 1, "a": 2})
    b = Health(**HDR, node="n", status="ok", counters={"a": 2, "b": 1})
    assert encode(a) == encode(b)
    assert list(a.counters) == ["a", "b"]


# ---- strict decoding: a table of malformed payloads ---------------------------------------------

def _wire(kind: str) -> dict[str, Any]:
    return msgpack.unpackb(golden_path(kind).read_bytes(), raw=False)


def _pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def _edit(base: str, /, **changes: Any) -> bytes:
    wire = _wire(base)
    for key, value in changes.items():
        if value is _DROP:
            del wire[key]
        else:
            wire[key] = value(wire[key]) if callable(value) else value
    return _pack(wire)


_DROP = object()


def _arr(shape: list[int], values: Any = None) -> dict[str, Any]:
    data = np.zeros(shape) if values is None else np.asarray(values, dtype="<f8")
    return {"shape": shape, "dtype": "<f8", "data": data.astype("<f8").tobytes()}


def _with_value(arr: dict[str, Any], index: int, value: float) -> dict[str, Any]:
    data = np.frombuffer(arr["data"], dtype="<f8").copy()
    data[index] = value
    return arr | {"data": data.tobytes()}


GOLDEN_LAW = golden_path("feedback_law").read_bytes()
LAW, LIN, STATE = "feedback_law", "linearization", "board_state"

# id: (payload, expected kind, substring the message must contain, reason)
MALFORMED: dict[str, tuple[Any, type[Message] | None, str, str]] = {
    "version_2": (_edit(LAW, version=2), FeedbackLaw, "'version'", s.REASON_VERSION),
    "version_missing": (_edit(LAW, version=_DROP), FeedbackLaw, "'version'", s.REASON_VERSION),
    "version_str": (_edit(LAW, version="1"), FeedbackLaw, "'version'", s.REASON_VERSION),
    "A_wrong_shape": (_edit(LIN, A=_arr([6, 11])), Linearization, "'A'", s.REASON_SHAPE),
    "A_1d": (_edit(LIN, A=_arr([72])), Linearization, "'A'", s.REASON_SHAPE),
    "A_rows_odd_cols": (_edit(LAW, A_rows=_arr([2, 11])), FeedbackLaw, "'A_rows'", s.REASON_SHAPE),
    "b_nm_len": (_edit(LAW, b_nm=_arr([3])), FeedbackLaw, "'b_nm'", s.REASON_SHAPE),
    "x_odd": (_edit(LIN, x=_arr([11])), Linearization, "'x'", s.REASON_SHAPE),
    "q_rad_len3": (_edit(STATE, q_rad=_arr([3])), BoardState, "'q_rad'", s.REASON_SHAPE),
    "joint_index_len3": (_edit(STATE, joint_index=[0, 1, 2]), BoardState, "'joint_index'", s.REASON_SHAPE),
    "A_rows_nan": (_edit(LAW, A_rows=lambda a: _with_value(a, 5, np.nan)), FeedbackLaw, "'A_rows'",
                   s.REASON_NON_FINITE),
    "x_inf": (_edit(LIN, x=lambda a: _with_value(a, 0, np.inf)), Linearization, "'x'", s.REASON_NON_FINITE),
    "q_rad_neg_inf": (_edit(STATE, q_rad=lambda a: _with_value(a, 1, -np.inf)), BoardState, "'q_rad'",
                      s.REASON_NON_FINITE),
    "compute_us_nan": (_edit(LIN, compute_us=float("nan")), Linearization, "'compute_us'", s.REASON_NON_FINITE),
    "telemetry_inf": (_edit("telemetry", values={"a": float("inf")}), Telemetry, "values", s.REASON_NON_FINITE),
    "data_truncated": (_edit(LAW, A_rows=lambda a: a | {"data": a["data"][:-3]}), FeedbackLaw, "'A_rows'",
                       s.REASON_MALFORMED),
    "data_extra_bytes": (_edit(LAW, b_nm=lambda a: a | {"data": a["data"] + b"\0" * 8}), FeedbackLaw, "'b_nm'",
                         s.REASON_MALFORMED),
    "dtype_f4": (_edit(LAW, b_nm=lambda a: a | {"dtype": "<f4"}), FeedbackLaw, "dtype", s.REASON_MALFORMED),
    "dtype_big_endian": (_edit(LAW, b_nm=lambda a: a | {"dtype": ">f8"}), FeedbackLaw, "dtype", s.REASON_MALFORMED),
    "array_as_list": (_edit(LAW, b_nm=[1.0, 2.0]), FeedbackLaw, "'b_nm'", s.REASON_MALFORMED),
    "array_extra_key": (_edit(LAW, b_nm=lambda a: a | {"order": "C"}), FeedbackLaw, "'b_nm'", s.REASON_MALFORMED),
    "seq_negative": (_edit(LAW, seq=-1), FeedbackLaw, "'seq'", s.REASON_BAD_SEQ),
    "seq_too_big": (_edit(LAW, seq=2**63), FeedbackLaw, "'seq'", s.REASON_BAD_SEQ),
    "seq_str": (_edit(LAW, seq="17"), FeedbackLaw, "'seq'", s.REASON_BAD_SEQ),
    "seq_float": (_edit(LAW, seq=17.0), FeedbackLaw, "'seq'", s.REASON_BAD_SEQ),
    "seq_bool": (_edit(LAW, seq=True), FeedbackLaw, "'seq'", s.REASON_BAD_SEQ),
    "tick_negative": (_edit(LAW, tick=-5), FeedbackLaw, "'tick'", s.REASON_INVALID),
    "kind_unknown": (_edit(LAW, kind="law"), None, "'kind'", s.REASON_UNKNOWN_KIND),
    "kind_missing": (_edit(LAW, kind=_DROP), None, "'kind'", s.REASON_MALFORMED),
    "kind_wrong": (GOLDEN_LAW, Health, "'kind'", s.REASON_WRONG_KIND),
    "field_missing": (_edit(LAW, b_nm=_DROP), FeedbackLaw, "'b_nm'", s.REASON_MALFORMED),
    "field_extra": (_edit(LAW, gain=3.0), FeedbackLaw, "'gain'", s.REASON_MALFORMED),
    "board_id_str": (_edit(LAW, board_id="1"), FeedbackLaw, "'board_id'", s.REASON_MALFORMED),
    "arm_int": (_edit("arm_command", arm=1), ArmCommand, "'arm'", s.REASON_MALFORMED),
    "law_mode_unknown": (_edit(LAW, mode="pd"), FeedbackLaw, "'mode'", s.REASON_INVALID),
    "apply_before_state": (_edit(LAW, apply_tick=3959), FeedbackLaw, "'apply_tick'", s.REASON_INVALID),
    "zoh_with_gains": (_edit(LAW, mode="zoh"), FeedbackLaw, "'A_rows'", s.REASON_INVALID),
    "withheld_with_gains": (_edit(LAW, mode="withheld", b_nm=_arr([2])), FeedbackLaw, "'A_rows'", s.REASON_INVALID),
    "withheld_with_b": (_edit(LAW, mode="withheld", A_rows=_arr([2, 12])), FeedbackLaw, "'b_nm'", s.REASON_INVALID),
    "lin_withheld_with_output": (_edit(LIN, withheld="nan"), Linearization, "'withheld'", s.REASON_INVALID),
    "lin_withheld_not_str": (_edit(LIN, withheld=1, tau_nm=_arr([6]), A=_arr([6, 12])), Linearization,
                             "'withheld'", s.REASON_MALFORMED),
    # One encoding per message: "" is the default, which the encoder leaves out.
    "lin_withheld_empty": (_edit(LIN, withheld=""), Linearization, "'withheld'", s.REASON_MALFORMED),
    "safe_without_reason": (_edit(STATE, safe_reason=""), BoardState, "'safe_reason'", s.REASON_INVALID),
    "armed_with_reason": (_edit(STATE, mode="armed"), BoardState, "'safe_reason'", s.REASON_INVALID),
    "sender_empty": (_edit(LAW, sender=""), FeedbackLaw, "'sender'", s.REASON_INVALID),
    "counter_negative": (_edit("health", counters={"a": -1}), Health, "counters", s.REASON_INVALID),
    "status_unknown": (_edit("health", status="running"), Health, "'status'", s.REASON_INVALID),
    "not_msgpack": (b"\xc1\xc1\xc1", None, "msgpack", s.REASON_MALFORMED),
    "truncated_payload": (GOLDEN_LAW[:-7], FeedbackLaw, "msgpack", s.REASON_MALFORMED),
    "trailing_bytes": (GOLDEN_LAW + b"\x00", FeedbackLaw, "msgpack", s.REASON_MALFORMED),
    "empty_payload": (b"", None, "msgpack", s.REASON_MALFORMED),
    "not_a_map": (_pack([1, 2, 3]), None, "map", s.REASON_MALFORMED),
    "not_bytes": ("hello", None, "payload", s.REASON_MALFORMED),
    "too_large": (b"\0" * (s.MAX_PAYLOAD_BYTES + 1), None, "payload", s.REASON_MALFORMED),
}


@pytest.mark.parametrize("case", MALFORMED, ids=str)
def test_malformed_rejected(case: str) -> None:
    payload, expected, needle, reason = MALFORMED[case]
    with pytest.raises(DecodeError) as info:
        decode(payload, expected)
    assert needle in str(info.value), str(info.value)
    assert "expected" in str(info.value)  # every message says what was expected
    assert info.value.reason == reason


@pytest.mark.parametrize(
    ("kind", "n_joints", "needle"),
    [("linearization", 5, "'A'"), ("feedback_law", 5, "'A_rows'"), ("board_state", 3, "'joint_index'")],
)
def test_n_joints_mismatch(kind: str, n_joints: int, needle: str) -> None:
    golden = golden_path(kind).read_bytes()
    assert decode(golden, n_joints=6) == EXAMPLES[kind]  # fits Bolt
    with pytest.raises(DecodeError, match=needle) as info:
        decode(golden, n_joints=n_joints)
    assert info.value.reason == s.REASON_SHAPE


def _corruptions(golden: bytes) -> tuple[list[bytes], list[bytes]]:
    """Every strict prefix, and every byte with all its bits flipped or only its lowest one.

    XOR 0xFF breaks the msgpack structure; XOR 0x01 keeps it and renames a field ('seq' -> 'req'),
    shifts an int or a count by one, nudges a float: the checks past msgpack.
    """
    cuts = [golden[:i] for i in range(len(golden))]
    flips = [golden[:i] + bytes([golden[i] ^ mask]) + golden[i + 1:] for mask in (0xFF, 0x01) for i in range(len(golden))]
    return cuts, flips


@pytest.mark.parametrize("kind", sorted(EXAMPLES))
def test_every_corruption_is_a_valid_message_or_a_counted_decode_error(kind: str) -> None:
    """The codec's contract on bad bytes: decode returns a message that passes every check the
    constructor and n_joints make, or raises DecodeError with a known reason and says what it
    expected; the Inbox counts exactly those rejections and never applies them."""
    original = EXAMPLES[kind]
    cls = type(original)
    cuts, flips = _corruptions(golden_path(kind).read_bytes())
    inbox = Inbox(cls, n_joints=6)
    rejected: dict[str, int] = dict.fromkeys(s.INBOX_REASONS, 0)
    decoded = 0
    last_seq: dict[str, int] = {}  # the Inbox's order rule, restated: seq strictly rises per sender
    for is_cut, payload in [(True, p) for p in cuts] + [(False, p) for p in flips]:
        msg = None
        try:
            msg = decode(payload, cls, n_joints=6)
        except DecodeError as exc:
            assert exc.reason in s.DECODE_REASONS, exc.reason
            assert "expected" in str(exc), str(exc)
            if is_cut:  # an incomplete map is never mistaken for a message
                assert exc.reason == s.REASON_MALFORMED and "msgpack" in str(exc), str(exc)
            rejected[exc.reason] += 1
        else:
            assert not is_cut, f"a {len(payload)}-byte prefix decoded"
            decoded += 1
            if msg.seq <= last_seq.get(msg.sender, -1):
                rejected[s.REASON_STALE_SEQ] += 1
            else:
                last_seq[msg.sender] = msg.seq
            assert type(msg) is cls and msg != original  # the bytes differ, so the message must too
            assert decode(encode(msg), cls, n_joints=6) == msg
            assert dataclasses.replace(msg) == msg  # rebuilt through the validating constructor
            for f in dataclasses.fields(msg):
                value = getattr(msg, f.name)
                if isinstance(value, np.ndarray):
                    assert value.dtype == np.float64 and not value.flags.writeable
                    assert np.all(np.isfinite(value))
        accepted_before = inbox.accepted
        got = inbox.accept(payload)
        assert (got is None) == (inbox.accepted == accepted_before)
        assert got is None or got == msg  # what the Inbox hands on is what decode made of the bytes
    assert inbox.rejected == rejected
    assert inbox.accepted == decoded - rejected[s.REASON_STALE_SEQ]
    assert inbox.accepted + inbox.rejected_total == len(cuts) + len(flips)
    # The fuzz reaches past the msgpack layer into the message checks.
    assert rejected[s.REASON_MALFORMED] >= len(cuts)
    assert rejected[s.REASON_VERSION] >= 1 and rejected[s.REASON_INVALID] >= 1
    assert rejected[s.REASON_STALE_SEQ] >= 1 and inbox.accepted >= 1


# ---- construction: copies, read-only, validation -----------------------------------------------

def test_arrays_are_read_only_copies() -> None:
    A = np.ones((6, 12))
    x = np.zeros(12)
    msg = Linearization(**HDR, state_tick=0, x=x, tau_nm=np.ones(6), A=A, controller="id", compute_us=1.0)
    A[0, 0] = 99.0
    x[:] = 5.0
    assert msg.A[0, 0] == 1.0 and np.all(msg.x == 0.0)
    assert not msg.A.flags.writeable
    with pytest.raises(ValueError):
        msg.A[0, 0] = 2.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        msg.A = np.zeros((6, 12))  # type: ignore[misc]


def test_maps_are_read_only_copies() -> None:
    counters = {"stale_seq": 1}
    msg = Health(**HDR, node="b0", status="ok", counters=counters)
    counters["stale_seq"] = 7
    assert msg.counters == {"stale_seq": 1}
    with pytest.raises(TypeError):
        msg.counters["stale_seq"] = 3  # type: ignore[index]


def test_copies_stay_validated_and_read_only() -> None:
    for msg in EXAMPLES.values():
        for clone in (copy.deepcopy(msg), pickle.loads(pickle.dumps(msg))):
            assert clone == msg and encode(clone) == encode(msg)
    clone = copy.deepcopy(EXAMPLES["feedback_law"])
    assert not clone.A_rows.flags.writeable
    # "Validated": a copy is rebuilt through the constructor, so a tampered pickle is refused, not restored.
    rebuild, (cls, kwargs) = EXAMPLES["feedback_law"].__reduce__()
    tampered = pickle.dumps(EXAMPLES["feedback_law"]).replace(
        np.asarray(kwargs["b_nm"], dtype="<f8").tobytes(), np.array([np.nan, 0.0]).tobytes()
    )
    assert tampered != pickle.dumps(EXAMPLES["feedback_law"])
    with pytest.raises(DecodeError, match="'b_nm'") as info:
        pickle.loads(tampered)
    assert info.value.reason == s.REASON_NON_FINITE
    with pytest.raises(DecodeError, match="'seq'"):
        rebuild(cls, kwargs | {"seq": -1})


@pytest.mark.parametrize(
    ("build", "needle", "reason"),
    [
        (lambda: _lin(6, A=np.zeros((6, 11))), r"'A'.*\(6, 11\).*\(6, 12\)", s.REASON_SHAPE),
        (lambda: _lin(6, tau_nm=np.zeros(5)), r"'tau_nm'.*\(5,\).*\(6,\)", s.REASON_SHAPE),
        (lambda: _law(k=3, b_nm=np.zeros(2)), r"'b_nm'.*\(2,\).*\(3,\)", s.REASON_SHAPE),
        (lambda: _law(k=7), r"'A_rows'.*k <= n", s.REASON_SHAPE),
        (lambda: _law(A_rows=[[1.0, 2.0], [3.0]]), r"'A_rows'", s.REASON_MALFORMED),
        (lambda: _law(A_rows=np.array([["a", "b"]])), r"'A_rows'.*dtype", s.REASON_MALFORMED),
        (lambda: _state(v_rad_s=[np.nan, 0.0]), r"'v_rad_s'.*nan", s.REASON_NON_FINITE),
        (lambda: _state(joint_index=(1, 1)), r"'joint_index'.*distinct", s.REASON_INVALID),
        (lambda: _state(mode="on"), r"'mode'.*'idle', 'armed', 'safe'", s.REASON_INVALID),
        (lambda: _state(law_seq=-2), r"'law_seq'", s.REASON_INVALID),
        (lambda: ArmCommand(**(HDR | {"version": 2}), board_id=0, arm=True), r"'version'", s.REASON_VERSION),
        (lambda: ArmCommand(**(HDR | {"seq": -1}), board_id=0, arm=True), r"'seq'", s.REASON_BAD_SEQ),
        (lambda: ArmCommand(**HDR, board_id=True, arm=True), r"'board_id'", s.REASON_MALFORMED),
    ],
)
def test_construction_validates(build: Callable[[], Message], needle: str, reason: str) -> None:
    with pytest.raises(DecodeError, match=needle) as info:
        build()
    assert info.value.reason == reason


def test_wall_ns_defaults_to_now() -> None:
    msg = ArmCommand(sender="lin", seq=0, tick=0, board_id=0, arm=True)
    assert msg.wall_ns > WALL_NS


# ---- Inbox --------------------------------------------------------------------------------------

def _arm_bytes(seq: int, sender: str = "linearizer", board_id: int = 0) -> bytes:
    return encode(ArmCommand(sender=sender, seq=seq, tick=0, wall_ns=WALL_NS, board_id=board_id, arm=True))


def test_inbox_seq_must_strictly_increase_per_sender() -> None:
    inbox = Inbox(ArmCommand, board_id=0)
    assert [inbox.accept(_arm_bytes(q)) is not None for q in (1, 2, 5)] == [True, True, True]
    assert inbox.accept(_arm_bytes(5)) is None  # duplicate
    assert inbox.accept(_arm_bytes(3)) is None  # out of order
    assert inbox.accept(_arm_bytes(1, sender="other")) is not None  # senders are independent
    assert inbox.accept(_arm_bytes(6)) is not None
    assert inbox.rejected[s.REASON_STALE_SEQ] == 2
    assert inbox.accepted == 5 and inbox.last_seq("linearizer") == 6
    inbox.forget("linearizer")
    assert inbox.accept(_arm_bytes(1)) is not None


def test_inbox_counts_each_reason() -> None:
    inbox = Inbox(FeedbackLaw, board_id=1, n_joints=6)
    feed = {
        s.REASON_MALFORMED: [b"garbage", GOLDEN_LAW[:-1], None, 42],
        s.REASON_VERSION: [MALFORMED["version_2"][0]],
        s.REASON_NON_FINITE: [MALFORMED["A_rows_nan"][0]],
        # A Linearization with inf counts as wrong_kind: the kind is checked before the content.
        s.REASON_WRONG_KIND: [golden_path("health").read_bytes(), MALFORMED["x_inf"][0]],
        s.REASON_UNKNOWN_KIND: [MALFORMED["kind_unknown"][0]],
        s.REASON_WRONG_BOARD: [encode(dataclasses.replace(EXAMPLES["feedback_law"], board_id=0))],
        s.REASON_SHAPE: [encode(_law(n=5, board_id=1))],
        s.REASON_BAD_SEQ: [MALFORMED["seq_negative"][0]],
    }
    expected = {reason: len(payloads) for reason, payloads in feed.items()}
    for payloads in feed.values():
        for payload in payloads:
            assert inbox.accept(payload) is None
    assert inbox.accept(GOLDEN_LAW) == EXAMPLES["feedback_law"]
    assert inbox.accept(GOLDEN_LAW) is None  # replay
    expected[s.REASON_STALE_SEQ] = 1
    assert {k: v for k, v in inbox.rejected.items() if v} == expected
    assert set(inbox.rejected) == set(s.INBOX_REASONS)
    assert inbox.accepted == 1 and inbox.rejected_total == sum(expected.values())


def test_inbox_with_expected_senders_counts_any_other_and_keeps_its_order() -> None:
    inbox = Inbox(ArmCommand, board_id=0, senders={"linearizer"})
    assert inbox.accept(_arm_bytes(10**17, sender="intruder")) is None  # a valid command, from someone else
    assert inbox.rejected[s.REASON_UNEXPECTED_SENDER] == 1 and inbox.last_seq("intruder") is None
    assert inbox.accept(_arm_bytes(3)) is not None  # the linearizer's own order is untouched by it
    assert inbox.accept(_arm_bytes(10**17, board_id=1, sender="intruder")) is None
    assert inbox.rejected[s.REASON_WRONG_BOARD] == 1  # the addressee is checked first: one reason per payload
    assert inbox.accepted == 1 and inbox.rejected_total == 2
    with pytest.raises(ConfigError, match="senders"):
        Inbox(ArmCommand, senders="linearizer")  # a string is a collection of letters, not of names


def test_inbox_wrong_board_does_not_advance_seq() -> None:
    inbox = Inbox(ArmCommand, board_id=0)
    assert inbox.accept(_arm_bytes(10, board_id=1)) is None
    assert inbox.rejected[s.REASON_WRONG_BOARD] == 1
    assert inbox.accept(_arm_bytes(3, board_id=0)) is not None


def test_inbox_never_raises_on_corrupt_input() -> None:
    inbox = Inbox(FeedbackLaw, n_joints=6)
    for i in range(len(GOLDEN_LAW)):
        inbox.accept(GOLDEN_LAW[:i])
        inbox.accept(GOLDEN_LAW[:i] + bytes([GOLDEN_LAW[i] ^ 0x5A]) + GOLDEN_LAW[i + 1:])
    assert inbox.rejected_total + inbox.accepted == 2 * len(GOLDEN_LAW)
    assert inbox.rejected[s.REASON_MALFORMED] >= len(GOLDEN_LAW)  # at least every cut


def test_inbox_logs_rate_limited(caplog: pytest.LogCaptureFixture) -> None:
    now = [0.0]
    inbox = Inbox(ArmCommand, log_interval_s=1.0, clock=lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="vhfi.schema.inbox"):
        for _ in range(3):
            inbox.accept(b"junk")
        now[0] = 2.0
        inbox.accept(b"junk")
    records = [r.getMessage() for r in caplog.records]
    assert len(records) == 2
    assert "malformed" in records[0] and "msgpack" in records[0]
    assert "2 more" in records[1]
    assert inbox.rejected[s.REASON_MALFORMED] == 4


def test_inbox_rejects_bad_configuration() -> None:
    with pytest.raises(ValueError, match="board_id"):
        Inbox(Health, board_id=0)
    with pytest.raises(TypeError):
        Inbox(dict)  # type: ignore[type-var]
    inbox = Inbox(ArmCommand)
    inbox.rejected[s.REASON_MALFORMED] = 99  # a copy: the inbox's counters are unaffected
    assert inbox.rejected[s.REASON_MALFORMED] == 0


@pytest.mark.parametrize("n_joints", [0, -3, True, 6.0, "6"])
def test_a_bad_n_joints_is_the_receivers_config_error_with_its_fields(n_joints: Any) -> None:
    from vhfi.schema.errors import ConfigError

    golden = golden_path("feedback_law").read_bytes()
    for make in (lambda: decode(golden, n_joints=n_joints), lambda: Inbox(FeedbackLaw, n_joints=n_joints)):
        with pytest.raises(ConfigError) as info:
            make()
        err = info.value
        assert isinstance(err, s.VhfiError) and not isinstance(err, DecodeError)  # the setup, not the message
        assert (err.field, err.value, err.expected) == ("n_joints", n_joints, "an int >= 1")
        assert str(err) == f"n_joints: got {n_joints!r}, expected an int >= 1"


# ---- keys ---------------------------------------------------------------------------------------

def test_key_helpers() -> None:
    assert s.board_state_key("bolt", 0) == "vhfi/bolt/board/0/state"
    assert s.board_law_key("bolt", 0) == "vhfi/bolt/board/0/law"
    assert s.board_arm_key("bolt", 2) == "vhfi/bolt/board/2/arm"
    assert s.board_health_key("bolt", 1) == "vhfi/bolt/board/1/health"
    assert s.linearization_key("bolt") == "vhfi/bolt/controller/0/linearization"
    assert s.health_key("bolt", "linearizer", 0) == "vhfi/bolt/linearizer/0/health"
    assert s.telemetry_key("bolt", "plant", "main") == "vhfi/bolt/plant/main/telemetry"
    assert s.liveliness_key("bolt", "board", 0) == "vhfi/bolt/board/0/alive"
    assert s.topic_pattern("bolt", "board", "state") == "vhfi/bolt/board/*/state"
    assert s.command_key_patterns("bolt") == ("vhfi/bolt/board/*/law", "vhfi/bolt/board/*/arm")
    assert s.parse_key("vhfi/bolt/board/1/law") == s.KeyParts("bolt", "board", "1", "law")


@pytest.mark.parametrize("robot", ["", "a/b", "*", "bo$t", "two words", "x" * 65, None, "**"])
def test_bad_robot_names_rejected(robot: Any) -> None:
    with pytest.raises(KeyExprError, match="robot") as info:
        s.board_state_key(robot, 0)
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize("board_id", [-1, True, "0", 1.0])
def test_bad_board_ids_rejected(board_id: Any) -> None:
    with pytest.raises(KeyExprError, match="board_id"):
        s.board_law_key("bolt", board_id)


@pytest.mark.parametrize("key", ["vhfi/bolt/board", "other/bolt/board/0/law", "vhfi/bolt/board/0/nope",
                                 "vhfi/bolt/board/*/law"])
def test_parse_key_rejects(key: str) -> None:
    with pytest.raises(KeyExprError):
        s.parse_key(key)


@pytest.mark.parametrize(
    ("key", "is_command"),
    [
        ("vhfi/bolt/board/0/law", True),
        ("vhfi/bolt/board/2/arm", True),
        ("vhfi/bolt/board/*/law", True),
        ("vhfi/**", True),
        ("**", True),
        ("vhfi/*/board/0/$*", True),
        ("vhfi/bolt/board/0/state", False),
        ("vhfi/bolt/board/0/health", False),
        ("vhfi/bolt/monitor/0/**", False),
        ("vhfi/bolt/controller/0/linearization", False),
        ("vhfi/bolt/board/0/law/extra", False),
    ],
)
def test_is_command_key(key: str, is_command: bool) -> None:
    assert s.is_command_key(key) is is_command


def test_every_command_helper_is_a_command_key() -> None:
    for helper in (s.board_law_key, s.board_arm_key):
        assert s.is_command_key(helper("bolt", 1))
    for helper in (s.board_state_key, s.board_health_key):
        assert not s.is_command_key(helper("bolt", 1))
    assert set(s.COMMAND_TOPICS) == {"law", "arm"}
