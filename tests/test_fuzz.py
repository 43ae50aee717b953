"""Property-based fuzzing of the strict decoder and of a board's command callbacks (hypothesis).

The decoder: arbitrary bytes and arbitrary msgpack maps raise DecodeError with one of DECODE_REASONS,
never another exception; a message one field away from valid is rejected the same way or decodes to
the one encoding it has; valid messages round-trip.

A board: the code a board node's Zenoh subscribers run (BoardNode.on_<topic> for every command topic),
fed arbitrary bytes and maps, counts one rejection reason per payload, never raises, and queues nothing
for the stager: no law, arm or withheld tick reaches the mailbox, and the firmware's pending law and arm
request stay untouched.

Deterministic (derandomize) and bounded, so the file runs in seconds.
"""

from __future__ import annotations

import dataclasses
import os
import types

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from vhfi.boards.state import F_ARM_REQ, F_PEND_VALID
from vhfi.dynamics.robot import N_JOINTS
from vhfi.dynamics.run_config import RunConfig
from vhfi.schema import (
    COMMAND_TOPICS,
    DECODE_REASONS,
    KINDS,
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    ArmCommand,
    DecodeError,
    FeedbackLaw,
    decode,
    encode,
)
from vhfi.schema.golden import canonical_examples
from vhfi.nodes.context import LINEARIZER_SENDER

FUZZ = settings(derandomize=True, database=None, deadline=None, max_examples=200,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])  # fmt: skip

# -- strategies -------------------------------------------------------------------
FIELD_NAMES = sorted({f.name for cls in MESSAGE_TYPES for f in dataclasses.fields(cls)} | {"kind"})
msgpack_scalars = (st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats()
                   | st.text(max_size=16) | st.binary(max_size=64))  # fmt: skip
msgpack_values = st.recursive(
    msgpack_scalars,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=6,
)
map_keys = st.sampled_from(FIELD_NAMES) | st.text(max_size=12) | st.integers(-5, 5) | st.binary(max_size=4)


@st.composite
def msgpack_maps(draw) -> bytes:
    """A msgpack map of field-like keys; often with a real kind and the current version, to get past them."""
    obj = draw(st.dictionaries(map_keys, msgpack_values, max_size=6))
    if draw(st.booleans()):
        obj["kind"] = draw(st.sampled_from(sorted(KINDS)))
    if draw(st.booleans()):
        obj["version"] = SCHEMA_VERSION
    return msgpack.packb(obj, use_bin_type=True)


def _wire_map(msg) -> dict:
    return msgpack.unpackb(encode(msg), raw=False)


@st.composite
def one_field_off(draw, examples) -> bytes:
    """A valid message's wire map with one field dropped, replaced by an arbitrary value, or one key added."""
    obj = _wire_map(draw(st.sampled_from(examples)))
    name = draw(st.sampled_from(sorted(obj)))
    how = draw(st.sampled_from(("drop", "replace", "add")))
    if how == "drop":
        del obj[name]
    elif how == "replace":
        obj[name] = draw(msgpack_values)
    else:
        obj[draw(map_keys.filter(lambda k: k not in obj))] = draw(msgpack_values)
    return msgpack.packb(obj, use_bin_type=True)


EXAMPLES = list(canonical_examples().values())
finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


@st.composite
def valid_messages(draw):
    """A canonical message of each kind with fresh header values and fresh finite array contents."""
    msg = draw(st.sampled_from(EXAMPLES))
    changes = dict(sender=draw(st.from_regex(r"[A-Za-z0-9_.-]{1,24}", fullmatch=True)),
                   seq=draw(st.integers(0, 2**63 - 1)), tick=draw(st.integers(0, 2**63 - 1)),
                   wall_ns=draw(st.integers(0, 2**63 - 1)))  # fmt: skip
    for f in dataclasses.fields(msg):
        value = getattr(msg, f.name)
        if isinstance(value, np.ndarray) and np.any(value != 0.0):  # zeros are a mode's rule (zoh, withheld)
            changes[f.name] = np.array(draw(st.lists(finite, min_size=value.size, max_size=value.size))).reshape(value.shape)
    if hasattr(msg, "state_tick"):  # a law applies L >= 0 ticks after the state it came from
        changes["state_tick"] = draw(st.integers(0, 2**62))
    if hasattr(msg, "apply_tick"):
        changes["apply_tick"] = changes["state_tick"] + draw(st.integers(0, 40_000))
    if hasattr(msg, "stamp_tick"):  # an IMU sample is measured at or before the tick that publishes it
        changes["stamp_tick"] = draw(st.integers(-1, changes["tick"]))
    return dataclasses.replace(msg, **changes)


# -- (a) the strict decoder ---------------------------------------------------------
def _rejected(raw: bytes, **kw) -> DecodeError:
    try:
        decode(raw, **kw)
    except DecodeError as exc:
        assert exc.reason in DECODE_REASONS, f"reason {exc.reason!r} is not one of {DECODE_REASONS}"
        assert str(exc), "a DecodeError must say what was wrong"
        return exc
    raise AssertionError(f"decode accepted {raw!r}")


@FUZZ
@given(raw=st.binary(max_size=512), expected=st.sampled_from((None, *MESSAGE_TYPES)))
def test_decoder_rejects_arbitrary_bytes_with_a_reason(raw, expected):
    _rejected(raw, expected_kind=expected, n_joints=N_JOINTS)


@FUZZ
@given(raw=msgpack_maps(), expected=st.sampled_from((None, *MESSAGE_TYPES)))
def test_decoder_rejects_arbitrary_msgpack_maps_with_a_reason(raw, expected):
    _rejected(raw, expected_kind=expected)


@FUZZ
@given(raw=one_field_off(EXAMPLES))
def test_a_message_one_field_off_is_rejected_or_is_its_one_encoding(raw):
    try:
        msg = decode(raw, n_joints=N_JOINTS)
    except DecodeError as exc:
        assert exc.reason in DECODE_REASONS and str(exc)
        event(f"rejected: {exc.reason}")
        return
    event("accepted")
    assert encode(msg) == raw, "decode accepted bytes the encoder would not write for this message"


@FUZZ
@given(msg=valid_messages())
def test_valid_messages_round_trip(msg):
    raw = encode(msg)
    back = decode(raw, type(msg), n_joints=N_JOINTS)
    assert back == msg
    assert encode(back) == raw


# -- (b) a board's command callbacks ------------------------------------------------
BOARD = 0


class _Queued:
    """Stands in for one Mailbox entry point: records what would reach the stager, queues nothing."""

    def __init__(self):
        self.calls = []

    def __call__(self, *args):
        self.calls.append(args)
        return True


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    """A real BoardNode (its inboxes, bank and mailbox) over shared memory this fixture owns; no Zenoh session,
    no firmware thread: the subscriber callbacks are called directly, as Zenoh would."""
    from vhfi.nodes.board_node import BoardNode
    from vhfi.nodes.context import NodeContext
    from vhfi.nodes.dataplane.layout import link_fields, link_path, plant_fields, plant_path, run_root
    from vhfi.nodes.dataplane.shm import ShmRegion

    run = RunConfig(duration_s=1.0)
    fw = run.firmware_config()
    run_id = f"fuzz{os.getpid()}"
    plant = ShmRegion(plant_path(run_id), plant_fields(N_JOINTS, fw.n_boards), owner=True)
    pred = ShmRegion(link_path(run_id, fw.predecessor(BOARD)), link_fields(N_JOINTS, fw.n_boards, fw.hop_ticks), owner=True)
    ctx = NodeContext(run_dir=tmp_path_factory.mktemp("board"), node_id=f"board{BOARD}", kind="board",
                      args={"board_id": BOARD}, robot="bolt", run_id=run_id, clock="lockstep", duration_s=1.0,
                      run=run, zenoh_connect=[])  # fmt: skip
    node = BoardNode(ctx)
    spies = {name: _Queued() for name in ("post_law", "post_arm", "post_withheld")}
    for name, spy in spies.items():
        setattr(node.mb, name, spy)
    node.spies = spies
    try:
        yield node
    finally:
        for region in (node.out, node.inl, node.plant, pred, plant):
            region.close()
        run_root(run_id).rmdir()


def _callbacks(node) -> dict:
    """Every topic that commands a board, with the callback the board subscribes to it."""
    missing = [t for t in COMMAND_TOPICS if not callable(getattr(node, f"on_{t}", None))]
    assert not missing, f"BoardNode has no callback on_<topic> for command topics {missing}"
    return {t: getattr(node, f"on_{t}") for t in COMMAND_TOPICS}


def _sample(raw: bytes):
    """What Zenoh hands a subscriber: sample.payload.to_bytes()."""
    return types.SimpleNamespace(payload=types.SimpleNamespace(to_bytes=lambda: raw))


def _inboxes(node) -> dict:
    return {"law": node.inbox_law, "arm": node.inbox_arm}


def _snapshot(node) -> dict:
    st_row = node.bank.mem.status[BOARD]
    return {"rejected": {t: ib.rejected for t, ib in _inboxes(node).items()},
            "accepted": {t: ib.accepted for t, ib in _inboxes(node).items()},
            "queued": {n: len(s.calls) for n, s in node.spies.items()},
            "staged": (int(st_row[F_PEND_VALID]), int(st_row[F_ARM_REQ])), "withheld": node.laws_withheld}  # fmt: skip


def _feed_and_check_rejected(node, topic: str, raw: bytes) -> None:
    before = _snapshot(node)
    _callbacks(node)[topic](_sample(raw))  # must not raise: Zenoh would swallow it and the board go deaf
    after = _snapshot(node)
    grew = {r: n - before["rejected"][topic][r] for r, n in after["rejected"][topic].items() if n != before["rejected"][topic][r]}
    assert list(grew.values()) == [1], f"{topic}: expected one rejection counted under one reason, got {grew}"
    assert _inboxes(node)[topic].last_error, f"{topic}: the rejection must say why"
    for key in ("accepted", "queued", "staged", "withheld"):
        assert after[key] == before[key], f"{topic}: {raw!r} went past the inbox ({key}: {before[key]} -> {after[key]})"
    others = {t: r for t, r in after["rejected"].items() if t != topic}
    assert others == {t: r for t, r in before["rejected"].items() if t != topic}, "another key's inbox counted it"


@FUZZ
@given(topic=st.sampled_from(COMMAND_TOPICS), raw=st.binary(max_size=512))
def test_a_board_rejects_arbitrary_bytes_on_every_command_key(board, topic, raw):
    _feed_and_check_rejected(board, topic, raw)


@FUZZ
@given(topic=st.sampled_from(COMMAND_TOPICS), raw=msgpack_maps())
def test_a_board_rejects_arbitrary_msgpack_maps_on_every_command_key(board, topic, raw):
    _feed_and_check_rejected(board, topic, raw)


def _to_board(msg):
    return dataclasses.replace(msg, board_id=BOARD) if "board_id" in msg.__dataclass_fields__ else msg


BOARD_EXAMPLES = [_to_board(m) for m in EXAMPLES]


@FUZZ
@given(topic=st.sampled_from(COMMAND_TOPICS), raw=one_field_off(BOARD_EXAMPLES))
def test_a_board_rejects_what_the_decoder_rejects_one_field_off_a_valid_command(board, topic, raw):
    """Near-valid payloads reach deeper checks (shapes, finiteness, vocabularies, seq); whatever the strict
    decoder refuses, the board counts and drops."""
    try:
        decode(raw, n_joints=N_JOINTS)
    except DecodeError as exc:
        event(f"{topic}: {exc.reason}")
    else:
        assume(False)  # one field off and still a valid message: nothing to reject
    _feed_and_check_rejected(board, topic, raw)


@pytest.mark.parametrize("topic", COMMAND_TOPICS)
@pytest.mark.parametrize("kind", sorted(KINDS))
def test_a_valid_message_not_for_this_key_is_counted_and_dropped(board, topic, kind):
    """Every kind on every command key: the wrong kind, or the right kind for another board (board 1)."""
    msg = dataclasses.replace(canonical_examples()[kind], sender=f"other.{kind}")
    _feed_and_check_rejected(board, topic, encode(msg))


def test_a_valid_law_and_arm_command_do_reach_the_mailbox(board):
    """The positive control: the checks above can fail, because valid commands do get queued."""
    law, arm = (_to_board(canonical_examples()[k]) for k in ("feedback_law", "arm_command"))
    law = dataclasses.replace(law, sender=LINEARIZER_SENDER, seq=1)  # a board takes commands from it only
    arm = dataclasses.replace(arm, sender=LINEARIZER_SENDER, seq=1)
    assert isinstance(law, FeedbackLaw) and isinstance(arm, ArmCommand)
    before = _snapshot(board)
    board.on_law(_sample(encode(law)))
    board.on_arm(_sample(encode(arm)))
    after = _snapshot(board)
    assert after["queued"]["post_law"] == before["queued"]["post_law"] + 1
    assert after["queued"]["post_arm"] == before["queued"]["post_arm"] + 1
    A_rows, b_nm, apply_tick, seq, _, b_dot, base_quat, b_no_imu = board.spies["post_law"].calls[-1]
    assert np.array_equal(A_rows, law.A_rows) and np.array_equal(b_nm, law.b_nm) and (apply_tick, seq) == (law.apply_tick, 1)
    assert b_dot is None  # the canonical law has no time term
    assert base_quat is None and b_no_imu is None  # nor an attitude: Bolt is on a stand
