"""The monitor: JSON wire form, MCAP recording (and a cut one), seq gaps, read-only session, plots, a live late join."""

from __future__ import annotations

import collections
import dataclasses
import json
import os
import signal
import struct
import subprocess
import sys
import time
import types
from typing import NamedTuple

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from vhfi.nodes.monitor.jsonwire import WireRejected, json_bytes, json_schema, wire_to_json_dict
from vhfi.nodes.monitor.monitor import Monitor
from vhfi.nodes.monitor.readonly import ReadOnlySession, ReadOnlyViolation
from vhfi.nodes.monitor.recorder import FLUSH_PERIOD_S, McapRecorder, stream_of
from vhfi.nodes.monitor.recording_reader import ReadStatus, iter_recorded_messages
from vhfi.nodes.monitor.seqgaps import EPOCH_JUMP, SeqTracker
from vhfi.nodes.cli.plot import PlotError, read_recording
from vhfi.nodes.transport.config import make_config
from vhfi.schema import (BoardState, FeedbackLaw, Health, Linearization, Telemetry, board_arm_key, board_health_key, board_law_key,
                         board_state_key, decode, encode, fleet_config_key, health_key, linearization_key, liveliness_key,
                         telemetry_key)  # fmt: skip
from vhfi.schema.codec import optional_wire_fields
from vhfi.schema.messages import MESSAGE_TYPES

from .fleet_helpers import FleetRun, leftovers, next_port, write_fleet

Q = np.array([0.1, -0.2])


def board_state(b: int, seq: int, tick: int) -> BoardState:
    return BoardState(sender=f"board{b}", seq=seq, tick=tick, board_id=b, joint_index=(b, b + 3), q_rad=Q + seq * 1e-3,
                      v_rad_s=Q * 3.3, tau_nm=Q / 7, mode="armed", safe_reason="", law_seq=seq)  # fmt: skip


def read_mcap(path) -> list[tuple]:
    with open(path, "rb") as fh:
        return [(s, c, m) for s, c, m in make_reader(fh).iter_messages()]


def test_json_form_holds_exactly_the_published_values():
    law = FeedbackLaw(sender="linearizer", seq=7, tick=40, board_id=1, A_rows=np.random.default_rng(0).normal(size=(2, 12)),
                      b_nm=np.array([1 / 3, -2e-17]), apply_tick=80, state_tick=40, mode="interp")  # fmt: skip
    awkward = BoardState(sender="board1", seq=6, tick=240, board_id=1, joint_index=(1, 4),
                         q_rad=np.array([5e-324, -1e-300]), v_rad_s=np.array([1.7976931348623157e308, 0.1 + 0.2]),
                         tau_nm=np.array([-0.0, 1 / 3]), mode="armed", safe_reason="", law_seq=6)  # fmt: skip
    for msg in (board_state(0, 5, 200), law, awkward):
        obj = json.loads(json_bytes(wire_to_json_dict(encode(msg))))  # the recording's encoder
        for name in ("seq", "tick", "wall_ns", "sender"):
            assert obj[name] == getattr(msg, name)
        arrays = ("q_rad", "v_rad_s", "tau_nm") if isinstance(msg, BoardState) else ("A_rows", "b_nm")
        for name in arrays:
            assert np.array_equal(np.asarray(obj[name]), getattr(msg, name)), name  # bit-exact floats


def test_each_kind_has_a_json_schema_naming_every_field():
    for cls in MESSAGE_TYPES:
        schema = json.loads(json_schema(cls))
        fields = {"kind"} | {f.name for f in dataclasses.fields(cls)}
        assert set(schema["properties"]) == fields, cls
        assert set(schema["required"]) == fields - set(optional_wire_fields(cls)), cls
    assert "withheld" not in json.loads(json_schema(Linearization))["required"]


def test_a_withheld_linearization_is_recorded_with_its_reason():
    """The wire carries Linearization.withheld only when set; the monitor records both forms."""
    common = dict(sender="controller", seq=3, tick=800, state_tick=800, x=np.zeros(12), controller="id", compute_us=1.0)
    plain = Linearization(tau_nm=np.ones(6), A=np.ones((6, 12)), **common)
    withheld = Linearization(tau_nm=np.zeros(6), A=np.zeros((6, 12)), withheld="controller output holds NaN", **common)
    assert "withheld" not in wire_to_json_dict(encode(plain))
    assert wire_to_json_dict(encode(withheld))["withheld"] == "controller output holds NaN"


def _packed(edit, message=None):
    import msgpack

    good = msgpack.unpackb(encode(message or board_state(0, 1, 40)), raw=False)
    return msgpack.packb(edit(good), use_bin_type=True)


def _ext(code: int):
    import msgpack

    return msgpack.ExtType(code, b"x")


def _timestamp():
    import msgpack

    return msgpack.Timestamp(1, 0)  # packed as msgpack's extension -1, which msgspec decodes to a datetime


def _nan_in(name: str):
    """A board state whose array `name` holds a NaN (the wire's little-endian float64 bytes)."""
    return _packed(lambda m: {**m, name: {**m[name], "data": np.float64(np.nan).tobytes() + m[name]["data"][8:]}})


HEALTH = Health(sender="board0", seq=1, tick=400, node="board0", status="ok", counters={"law_stale": 0})
TELEMETRY = Telemetry(sender="plant", seq=1, tick=400, node="plant", values={"rtf": 0.5})
LINEARIZATION = Linearization(sender="controller", seq=3, tick=800, state_tick=800, x=np.zeros(12), controller="id",
                              compute_us=1.0, tau_nm=np.ones(6), A=np.ones((6, 12)))  # fmt: skip


BAD_PAYLOADS = {
    "not msgpack": (lambda: b"\xc1garbage", "malformed"),
    "not a map": (lambda: b"\x93\x01\x02\x03", "malformed"),
    "another version": (lambda: _packed(lambda m: {**m, "version": 99}), "version"),
    "unknown kind": (lambda: _packed(lambda m: {**m, "kind": "nope"}), "unknown_kind"),
    "a field missing": (lambda: _packed(lambda m: {k: v for k, v in m.items() if k != "tick"}), "malformed"),
    "an extra field": (lambda: _packed(lambda m: {**m, "extra": 1}), "malformed"),
    "seq not an int": (lambda: _packed(lambda m: {**m, "seq": "7"}), "malformed"),
    "tick negative": (lambda: _packed(lambda m: {**m, "tick": -1}), "malformed"),
    "array bytes cut": (lambda: _packed(lambda m: {**m, "q_rad": {**m["q_rad"], "data": m["q_rad"]["data"][:-3]}}),
                        "malformed"),
    "trailing bytes": (lambda: encode(board_state(0, 1, 40)) + b"\x00", "malformed"),
    "an extension type": (lambda: _packed(lambda m: {**m, "mode": _ext(5)}), "malformed"),
    "a counter keyed by a number": (lambda: _packed(lambda m: {**m, "counters": {1: 0}}, HEALTH), "malformed"),
    "NaN in an array": (lambda: _nan_in("v_rad_s"), "non_finite"),
    "inf in a telemetry value": (lambda: _packed(lambda m: {**m, "values": {"rtf": float("inf")}}, TELEMETRY),
                                 "non_finite"),
    "NaN in a scalar": (lambda: _packed(lambda m: {**m, "compute_us": float("nan")}, LINEARIZATION), "non_finite"),
    # What msgspec decodes but JSON (or the channel's JSON Schema) cannot hold: each field's type is checked.
    "nested too deep": (lambda: b"\x81\xa4kind" + b"\x91" * 5000 + b"\x01", "malformed"),
    "NaN in a counter": (lambda: _packed(lambda m: {**m, "counters": {"law_stale": float("nan")}}, HEALTH), "non_finite"),
    "NaN in a list field": (lambda: _packed(lambda m: {**m, "joint_index": [0, float("nan")]}), "non_finite"),
    "bytes in a text field": (lambda: _packed(lambda m: {**m, "node": b"abc"}, HEALTH), "malformed"),
    "a timestamp extension": (lambda: _packed(lambda m: {**m, "mode": _timestamp()}), "malformed"),
    "a map in an int field": (lambda: _packed(lambda m: {**m, "board_id": {1: 2}}), "malformed"),
    "a bool as an int": (lambda: _packed(lambda m: {**m, "board_id": True}), "malformed"),
    "a float version": (lambda: _packed(lambda m: {**m, "version": 1.0}), "version"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(BAD_PAYLOADS))
def test_bad_payloads_are_rejected_with_a_reason(case):
    payload, reason = BAD_PAYLOADS[case]
    with pytest.raises(WireRejected) as exc:
        json_bytes(wire_to_json_dict(payload()))
    assert exc.value.reason == reason, exc.value


def test_the_checks_pass_the_good_forms_of_the_bad_payloads():
    """Each bad case above is one edit away from a message that records: the checks refuse the edit, not the kind."""
    for message in (board_state(0, 1, 40), HEALTH, TELEMETRY, LINEARIZATION):
        assert json.loads(json_bytes(wire_to_json_dict(encode(message))))["kind"] == message.KIND
    assert json.loads(json_bytes(wire_to_json_dict(_packed(lambda m: {**m, "values": {"rtf": 1e308}}, TELEMETRY))))


def test_the_recorder_checks_the_envelope_not_the_values(tmp_path):
    rec = McapRecorder(tmp_path / "r.mcap")
    key = board_state_key("bolt", 0)
    odd = _packed(lambda m: {**m, "mode": "no-such-mode", "law_seq": 10**12})  # a board would refuse; recorded
    nan = encode(board_state(0, 2, 80)).replace(np.float64(Q[0] + 2e-3).tobytes(), np.float64(np.nan).tobytes())
    assert nan != encode(board_state(0, 2, 80))
    assert rec.record(key, odd, time.time_ns())["mode"] == "no-such-mode"
    assert rec.record(key, nan, time.time_ns()) is None  # JSON holds no NaN: counted, not written
    report = rec.close()
    assert report["messages"] == 1 and report["rejected"] == {f"{key}:non_finite": 1}


def test_recorder_writes_a_channel_per_key_with_schema_source_time_and_counts_gaps(tmp_path):
    path = tmp_path / "r.mcap"
    rec = McapRecorder(path, metadata={"fleet": "t", "run": {"kp": 1000.0}})
    sent = {}
    for seq in (1, 2, 3, 5, 6, 9):  # 4, 7 and 8 lost
        msg = board_state(0, seq, 40 * seq)
        sent[seq] = msg
        rec.record("vhfi/bolt/board/0/state", encode(msg), time.time_ns())
    assert rec.record("vhfi/bolt/board/0/state", b"\xc1", time.time_ns()) is None
    report = rec.close()
    assert report["seq"]["vhfi/bolt/board/0/state"]["missing"] == 3
    assert report["missing_total"] == 3
    assert report["rejected"] == {"vhfi/bolt/board/0/state:malformed": 1}
    msgs = read_mcap(path)
    assert len(msgs) == 6
    for schema, channel, message in msgs:
        assert channel.topic == "vhfi/bolt/board/0/state" and channel.message_encoding == "json"
        assert schema.encoding == "jsonschema" and schema.name == "vhfi.board_state"
        obj = json.loads(message.data)
        assert message.publish_time == sent[obj["seq"]].wall_ns  # the source timestamp
        assert obj["q_rad"] == sent[obj["seq"]].q_rad.tolist()


# --- sequence accounting ---------------------------------------------------------------------------------------------


def arrivals(counts: dict) -> dict:
    return {k: counts[k] for k in ("received", "missing", "reordered", "duplicate")}


def seq_counts(seqs, stream="s") -> dict:
    tracker = SeqTracker()
    for seq in seqs:
        tracker.see(stream, seq)
    return tracker.report()[stream]


@pytest.mark.parametrize("seqs,expected", [
    # the case: 4 arrives late (fills its gap), 6 twice (one duplicate, received once)
    ((1, 2, 3, 5, 4, 6, 6), dict(received=6, missing=0, reordered=1, duplicate=1, first_seq=1, last_seq=6)),
    ((1, 2, 5, 3), dict(received=4, missing=1, reordered=1, duplicate=0, first_seq=1, last_seq=5)),  # 4 never came
    ((10, 12, 11, 11, 15), dict(received=4, missing=2, reordered=1, duplicate=1, first_seq=10, last_seq=15)),
    ((1, 2, 2, 2, 3), dict(received=3, missing=0, reordered=0, duplicate=2, first_seq=1, last_seq=3)),
    ((7, 5, 6), dict(received=3, missing=0, reordered=2, duplicate=0, first_seq=5, last_seq=7)),  # joined on a late one
    ((7, 4), dict(received=2, missing=2, reordered=1, duplicate=0, first_seq=4, last_seq=7)),  # 5, 6 never came
    ((3, 9, 9, 3), dict(received=2, missing=5, reordered=0, duplicate=2, first_seq=3, last_seq=9)),
])  # fmt: skip
def test_seq_counts_reordering_and_duplicates(seqs, expected):
    counts = seq_counts(seqs)
    assert {k: counts[k] for k in expected} == expected, counts
    assert counts["restarts"] == 0 and counts["received"] + counts["missing"] == counts["span"]


def test_seq_counts_match_a_brute_force_count_on_shuffled_lossy_streams():
    rng = np.random.default_rng(11)
    for _ in range(50):
        kept = [s for s in range(1000, 1300) if rng.random() > 0.1]  # 10 % lost
        dup = rng.choice(kept, size=15)
        seqs = np.array(kept + list(dup))
        order = np.argsort(np.arange(len(seqs)) + rng.normal(0, 8, size=len(seqs)))  # local reordering
        seqs = [int(s) for s in seqs[order]]
        distinct = set(seqs)
        expected_reordered, top, seen = 0, None, set()
        for s in seqs:
            if s not in seen and top is not None and s < top:
                expected_reordered += 1
            seen.add(s)
            top = s if top is None else max(top, s)
        counts = seq_counts(seqs)
        assert counts["received"] == len(distinct)
        assert counts["duplicate"] == len(seqs) - len(distinct)
        assert counts["missing"] == max(seqs) - min(seqs) + 1 - len(distinct)
        assert counts["reordered"] == expected_reordered
        assert (counts["first_seq"], counts["last_seq"], counts["restarts"]) == (min(seqs), max(seqs), 0)


def test_seq_streams_are_counted_per_sender():
    tracker = SeqTracker()
    law = {"kind": "feedback_law", "sender": "linearizer"}
    arm = {"kind": "arm_command", "sender": "linearizer"}
    other = {"kind": "feedback_law", "sender": "linearizer-b"}
    # laws and arm commands of one sender share its counter; another sender's seqs are its own
    for key, msg, seq in [(board_law_key("bolt", 0), law, 1), (board_arm_key("bolt", 1), arm, 2),
                          (board_law_key("bolt", 0), other, 1), (board_law_key("bolt", 2), law, 4),
                          (board_law_key("bolt", 1), other, 2), (board_law_key("bolt", 1), law, 3),
                          (board_law_key("bolt", 2), other, 2)]:  # fmt: skip
        tracker.see(stream_of(key, msg["kind"], msg["sender"]), seq)
    report = tracker.report()
    assert set(report) == {"sender:linearizer", "sender:linearizer-b"}
    assert arrivals(report["sender:linearizer"]) == {"received": 4, "missing": 0, "reordered": 1, "duplicate": 0}
    assert arrivals(report["sender:linearizer-b"]) == {"received": 2, "missing": 0, "reordered": 0, "duplicate": 1}
    # BoardState and Linearization are per key; Health and Telemetry are not tracked
    state_key = board_state_key("bolt", 1)
    assert stream_of(state_key, "board_state", "board1") == state_key
    assert stream_of(board_health_key("bolt", 1), "health", "board1") is None


def test_a_restarted_sender_starts_a_new_epoch_not_a_gap():
    # Seqs start at wall-clock µs (nodes/runtime.first_seq): a restart 0.5 s later jumps ~500 000 ahead.
    first = 1_700_000_000_000_000
    before = [first + i for i in range(100) if i != 40]  # one lost before the restart
    after = [first + 500_000 + i for i in range(20)]
    counts = seq_counts(before + after)
    assert counts["restarts"] == 1
    assert counts["missing"] == 1  # the lost one stays missing; the jump itself is not counted
    assert counts["received"] == 119 and counts["span"] == 120
    assert (counts["first_seq"], counts["last_seq"]) == (after[0], after[-1])
    # a jump of EPOCH_JUMP is still a gap; one more is a restart
    assert seq_counts([1, 1 + EPOCH_JUMP])["missing"] == EPOCH_JUMP - 1
    assert seq_counts([1, 2 + EPOCH_JUMP])["restarts"] == 1
    # the old epoch's stragglers, arriving after the restart, are stale: no second restart, not received
    straggler = seq_counts(before + after[:5] + [first + 99] + after[5:])
    assert (straggler["restarts"], straggler["stale"], straggler["received"]) == (1, 1, 119)


def test_an_arrival_far_below_the_top_is_stale_never_a_restart():
    # Seeds only grow, so a seq more than EPOCH_JUMP below the top is a very late arrival, not a restart.
    top = 3 * EPOCH_JUMP
    whole = seq_counts(range(1, top))
    late_dup = seq_counts([*range(1, top), 5])  # 5 was received long ago: a late duplicate
    assert (late_dup["received"], late_dup["stale"], late_dup["restarts"]) == (top - 1, 1, 0), late_dup
    assert (late_dup["span"], late_dup["first_seq"], late_dup["last_seq"]) == (whole["span"], 1, top - 1)
    gap = seq_counts([*range(1, 5), *range(6, top), 5])  # 5 never came in time: its gap was final
    assert (gap["received"], gap["missing"], gap["stale"], gap["restarts"]) == (top - 2, 1, 1, 0), gap
    back = seq_counts([50_000, 50_001, 3, 4])  # below the first seq seen, too: stale
    assert (back["restarts"], back["stale"], back["received"], back["first_seq"]) == (0, 2, 2, 50_000), back
    for counts in (late_dup, gap, back):
        assert counts["received"] + counts["missing"] == counts["span"], counts


def test_a_gap_older_than_the_epoch_jump_is_final():
    seqs = [1, 3, 3 + EPOCH_JUMP // 2, 3 + EPOCH_JUMP, 3 + EPOCH_JUMP + EPOCH_JUMP // 2]
    counts = seq_counts(seqs)
    assert counts["missing"] == counts["span"] - len(seqs) and counts["restarts"] == 0
    late = seq_counts(seqs + [2])
    assert (late["restarts"], late["stale"]) == (0, 1) and late["missing"] == counts["missing"]  # 2 stays missing
    assert late["received"] == counts["received"] and late["span"] == counts["span"]


def test_recorder_reports_the_reordered_and_duplicate_counts(tmp_path):
    rec = McapRecorder(tmp_path / "r.mcap")
    key = board_state_key("bolt", 0)
    for seq in (1, 2, 3, 5, 4, 6, 6):
        rec.record(key, encode(board_state(0, seq, 40 * seq)), time.time_ns())
    report = rec.close()
    assert report["missing_total"] == 0
    assert arrivals(report["seq"][key]) == {"received": 6, "missing": 0, "reordered": 1, "duplicate": 1}
    assert report["messages"] == 7  # the file keeps every arrival, the duplicate too


# --- the session: read-only, and subscribed to everything the fleet publishes ----------------------------------------


class RecordingSession:
    """A stand-in Zenoh session that notes every call the monitor makes, and keeps the handlers it is given."""

    def __init__(self):
        self.calls = []
        self.handlers = {}

    def declare_subscriber(self, key, handler):
        self.calls.append(("declare_subscriber", key))
        self.handlers[("data", key)] = handler
        return _Undeclarable()

    def liveliness(self):
        session = self

        class Liveliness:
            def declare_subscriber(self, key, handler, history=False):
                session.calls.append(("liveliness.declare_subscriber", key, history))
                session.handlers[("alive", key)] = handler
                return _Undeclarable()

        return Liveliness()

    def get(self, key, **kw):
        self.calls.append(("get", key))
        return []

    def __getattr__(self, name):
        self.calls.append((name, None))
        raise AssertionError(f"the monitor called {name}")


class _Undeclarable:
    def undeclare(self):
        pass


def fleet_keys(robot: str = "bolt", n_boards: int = 3) -> list[str]:
    """Every key a running fleet publishes on (schema/keys.py)."""
    keys = [linearization_key(robot), telemetry_key(robot, "linearizer", 0)]
    for b in range(n_boards):
        keys += [make(robot, b) for make in (board_state_key, board_law_key, board_arm_key, board_health_key)]
    for kind in ("plant", "controller", "linearizer", "monitor"):
        keys += [health_key(robot, kind, 0), telemetry_key(robot, kind, 0)]
    return keys


def test_the_monitor_subscribes_to_every_fleet_key_and_cannot_command_anything(tmp_path):
    raw = RecordingSession()
    session = ReadOnlySession(raw)
    mon = Monitor(session, record=str(tmp_path / "x.mcap"))
    data = [c[1] for c in raw.calls if c[0] == "declare_subscriber"]
    alive = [c for c in raw.calls if c[0] == "liveliness.declare_subscriber"]
    assert data and alive, raw.calls  # it subscribed at all
    assert ("get", fleet_config_key("bolt")) in raw.calls
    for key in fleet_keys():
        assert any(zenoh.KeyExpr(p).includes(zenoh.KeyExpr(key)) for p in data), f"{key} not subscribed: {data}"
    for node in ("board/0", "plant/0", "controller/0", "linearizer/0"):
        kind, nid = node.split("/")
        token = liveliness_key("bolt", kind, nid)
        assert any(zenoh.KeyExpr(c[1]).includes(zenoh.KeyExpr(token)) and c[2] for c in alive), (token, alive)
    # The handlers it gave Zenoh feed the view: a sample and a token arrive, and the monitor handles both.
    payload = types.SimpleNamespace(to_bytes=lambda: encode(board_state(1, 3, 120)))
    sample = types.SimpleNamespace(key_expr=board_state_key("bolt", 1), payload=payload)
    token = types.SimpleNamespace(key_expr=liveliness_key("bolt", "plant", 0), kind=zenoh.SampleKind.PUT)
    for (what, _key), handler in raw.handlers.items():
        handler(sample if what == "data" else token)
    handled = 0
    while n := mon.pump(0.0):  # a zero budget handles at least one arrival per call
        handled += n
    assert handled == 2
    assert mon.view.messages == 1 and mon.view.boards[1]["tick"] == 120 and mon.view.nodes["plant0"].alive
    report = mon.close()
    assert report["recording"]["messages"] == 1
    kinds = {c[0] for c in raw.calls}
    assert kinds == {"declare_subscriber", "liveliness.declare_subscriber", "get"}, raw.calls
    for write in ("declare_publisher", "put", "delete", "declare_queryable"):
        with pytest.raises(ReadOnlyViolation):
            getattr(session, write)("vhfi/bolt/board/0/law")
    with pytest.raises(ReadOnlyViolation):
        session.liveliness().declare_token("vhfi/bolt/monitor/0/alive")


# --- the view and the dashboard -------------------------------------------------------------------------------------


def feed(view, msg, key, now_ns):
    view.add(key, wire_to_json_dict(encode(msg)), now_ns)


def home_states(tick: int, modes=("armed", "armed", "armed")) -> list[BoardState]:
    from vhfi.dynamics.robot import Q_HOME_RAD

    return [BoardState(sender=f"board{b}", seq=tick, tick=tick, board_id=b, joint_index=(b, b + 3),
                       q_rad=Q_HOME_RAD[[b, b + 3]], v_rad_s=np.zeros(2), tau_nm=np.array([0.5 * b, -0.25]),
                       mode=modes[b], safe_reason="law_timeout" if modes[b] == "safe" else "", law_seq=1)
            for b in range(3)]  # fmt: skip


def table_rows(table) -> list[list[str]]:
    """A rich table as text cells, row by row (the first line of each row)."""
    from rich.console import Console

    console = Console(record=True, width=400, color_system=None)
    console.print(table)
    rows = []
    for line in console.export_text().splitlines():
        if line.startswith("│") or line.startswith("┃"):
            rows.append([c.strip() for c in line.strip("│┃").split("│" if line.startswith("│") else "┃")])
    return rows


def test_the_dashboard_shows_modes_rejections_ring_latencies_rates_and_liveliness():
    from vhfi.nodes.monitor.dashboard import render
    from vhfi.nodes.monitor.view import FleetView
    from vhfi.schema import Health, Linearization

    view = FleetView()
    t0 = 1_000_000_000_000
    for msg in home_states(400, modes=("armed", "armed", "safe")):
        feed(view, msg, board_state_key("bolt", msg.board_id), t0)
    counters = {"law_stale_seq": 2, "arm_malformed": 1, "firmware_limit": 3, "law_waits_given_up": 50,
                "laws_applied": 99, "ring_stale_ticks": 2, "latency_p50_us": 1100, "latency_p99_us": 2300}
    feed(view, Health(sender="board0", seq=1, tick=400, node="board0", status="ok", counters=counters),
         board_health_key("bolt", 0), t0)  # fmt: skip
    feed(view, Health(sender="board1", seq=1, tick=400, node="board1", status="ok",
                      counters={"ring_stale_ticks": 2, "latency_p50_us": 900, "latency_p99_us": 4100}),
         board_health_key("bolt", 1), t0)  # fmt: skip
    x, A = np.zeros(12), np.zeros((6, 12))
    for i in range(600):  # 600 linearizations in the last 1.2 s, at 500 Hz, each 150 µs of compute
        tick = 80 * i
        lin = Linearization(sender="controller", seq=i + 1, tick=tick, state_tick=tick, x=x, tau_nm=np.zeros(6), A=A,
                            controller="id", compute_us=150.0, wall_ns=t0 + i * 2_000_000)  # fmt: skip
        feed(view, lin, linearization_key("bolt"), t0 + i * 2_000_000)
        law = FeedbackLaw(sender="linearizer", seq=i + 1, tick=tick, board_id=0, A_rows=A[:2], b_nm=np.zeros(2),
                          apply_tick=tick + 40, state_tick=tick, mode="interp",
                          wall_ns=lin.wall_ns + 300_000)  # fmt: skip
        feed(view, law, board_law_key("bolt", 0), t0 + i * 2_000_000 + 300_000)
    view.liveliness(liveliness_key("bolt", "plant", 0), alive=True)
    view.liveliness(liveliness_key("bolt", "controller", 0), alive=False)
    view.sample_for_display()  # one redraw's torque sample per joint
    now = t0 + 1_200_000_000
    nodes, boards, path = render(view, now).renderables
    by_node = {r[0]: r for r in table_rows(nodes)}
    assert by_node["plant0"][1] == "yes" and by_node["controller0"][1] == "gone" and by_node["board2"][1] == "?"
    assert "linearization 300" in by_node["controller0"][2]  # 600 arrivals in the 2 s window
    assert "law 300" in by_node["linearizer0"][2] and "law in 300" in by_node["board0"][2]
    assert by_node["board1"][3] == "1200 ms" and by_node["plant0"][3] == "–"  # age of the last message
    by_board = {r[0]: r for r in table_rows(boards)}
    # board, mode, latched, tick, rejected (law_*, arm_*, firmware_* but not law_waits_given_up), ring, latency
    assert by_board["0"][1:7] == ["armed", "–", "400", "6", "2", "1100 / 2300"], by_board["0"]
    assert by_board["1"][1:7] == ["armed", "–", "400", "0", "2", "900 / 4100"], by_board["1"]
    assert by_board["2"][1:7] == ["safe", "law_timeout", "400", "0", "–", "–"], by_board["2"]
    assert by_board["1"][7].split()[1:] == ["▅", "+0.500"], by_board["1"]  # its first joint: sparkline, torque
    figures = {r[0]: r[1] for r in table_rows(path)}
    assert figures["controller rate"] == "300 Hz"
    assert figures["controller compute p50 / p99"] == "150 / 150 µs"
    assert figures["linearizer latency p50 / p99"] == "300 / 300 µs"
    assert figures["end to end (state → law active), worst board p99"] == "4100 µs"
    assert figures["messages / undecodable"] == "1205 / 0"
    assert figures["right-foot tracking error"] == "–"  # no reference known (its figure: the next tests)
    # The headers' units in brackets are drawn: rich takes "[ticks]" (lowercase first) for a style tag.
    import io

    from rich.console import Console

    console = Console(width=220, record=True, file=io.StringIO())
    console.print(render(view, now))
    assert "ring stale [ticks]" in console.export_text()


class CountingTracker:
    """A foot tracker that counts its calls (the forward kinematics the view must not run per message)."""

    def __init__(self):
        self.calls = 0

    def __call__(self, t_s, q_rad):
        self.calls += 1
        return 0.0


def test_the_view_runs_forward_kinematics_once_per_redraw_not_per_message():
    from vhfi.nodes.monitor.view import FleetView

    tracker = CountingTracker()
    view = FleetView(foot_tracker=tracker)
    for tick in range(40, 4040, 40):
        for msg in home_states(tick):
            feed(view, msg, board_state_key("bolt", msg.board_id), tick)
    assert tracker.calls == 0 and view.newest_full[0] == 4000
    view.sample_for_display()
    assert tracker.calls == 1 and len(view.torque_history[0]) == 1


def test_the_foot_error_is_the_distance_to_the_reference_at_the_state_tick():
    from vhfi.boards.config import TICK_S
    from vhfi.nodes.monitor.view import FleetView, FootTracker

    view = FleetView(foot_tracker=FootTracker({"radius_m": 0.04, "frequency_hz": 1.0}))
    for tick, expected_mm in ((0, 0.0), (round(0.25 / TICK_S), 40.0 * np.sqrt(2))):  # home foot vs p*(t)
        for msg in home_states(tick):
            feed(view, msg, board_state_key("bolt", msg.board_id), 1)
        view.sample_for_display()
        assert view.foot_error_mm == pytest.approx(expected_mm, abs=1e-6), tick


def test_plot_uses_only_the_ticks_every_board_reported():
    from vhfi.nodes.cli.plot import run_log_from_states

    states = {}
    for tick in (40, 80, 120):
        for msg in home_states(tick):
            if not (tick == 80 and msg.board_id == 2):  # board 2's state of tick 80 lost
                states.setdefault(tick, {})[msg.board_id] = wire_to_json_dict(encode(msg))
    log = run_log_from_states(states, None, "t")
    assert list(np.round(log.t_s / 25e-6).astype(int)) == [40, 120]
    assert np.array_equal(log.tau_nm[:, [2, 5]], [[1.0, -0.25], [1.0, -0.25]])  # board 2: its own rows
    assert log.source == "board estimates"


def test_the_monitor_joins_as_a_client_and_says_where_it_could_not_connect(monkeypatch):
    from vhfi.nodes.monitor import monitor as monitor_module

    opened = []
    monkeypatch.setattr(monitor_module.zenoh, "open", lambda conf: opened.append(conf) or RecordingSession())
    monitor_module.open_monitor_session(["tcp/10.0.0.5:7447"])
    assert json.loads(opened[0].get_json("mode")) == "client"  # no peer mesh: the router forwards to it
    assert json.loads(opened[0].get_json("connect/endpoints")) == ["tcp/10.0.0.5:7447"]

    def refuse(conf):
        raise zenoh.ZError("connection refused")

    monkeypatch.setattr(monitor_module.zenoh, "open", refuse)
    with pytest.raises(monitor_module.MonitorError, match="tcp/10.0.0.5:7447.*--connect"):
        monitor_module.open_monitor_session(["tcp/10.0.0.5:7447"])


def test_a_monitor_started_late_is_told_which_nodes_are_alive(tmp_path):
    endpoint = f"tcp/127.0.0.1:{next_port()}"
    fleet = zenoh.open(make_config("peer", listen=[endpoint]))
    try:
        token = fleet.liveliness().declare_token(liveliness_key("bolt", "plant", 0))
        session = ReadOnlySession(zenoh.open(make_config("client", connect=[endpoint])))
        try:
            mon = Monitor(session)  # after the token: only liveliness history can tell it
            assert "plant0" not in mon.view.nodes  # nothing known before the history arrives

            def plant_alive():
                mon.pump(0.05)
                node = mon.view.nodes.get("plant0")
                return None if node is None else node.alive

            wait_for(lambda: plant_alive() is True, 30, "the late monitor seeing the plant alive")
            assert mon.view.nodes["plant0"].alive is True
            token.undeclare()
            wait_for(lambda: plant_alive() is False, 30, "the monitor seeing the plant gone")
            assert mon.view.nodes["plant0"].alive is False
            assert set(mon.view.nodes) == {"plant0"}  # no other node invented
            mon.close()
        finally:
            session.close()
    finally:
        fleet.close()


def test_monitor_stops_on_ctrl_c_finalizes_and_prints_its_report_without_a_terminal(tmp_path, capsys):
    import threading

    from vhfi.nodes.cli.main import build_parser
    from vhfi.nodes.cli.monitor import cmd_monitor

    endpoint = f"tcp/127.0.0.1:{next_port()}"
    record = tmp_path / "m.mcap"
    fleet = zenoh.open(make_config("peer", listen=[endpoint]))
    stop = threading.Event()
    publisher = None
    try:
        boards = StatePublisher(fleet)

        def publish_then_interrupt():
            interrupted = False
            while not stop.is_set():
                for _ in range(20):
                    boards.round()
                    time.sleep(0.002)  # pacing the stand-in boards, not a wait
                # Ctrl-C once 30 states are on disk: cmd_monitor's handler is installed by then
                if not interrupted and sum(states_per_board(record).values()) >= 30:
                    os.kill(os.getpid(), signal.SIGINT)
                    interrupted = True

        publisher = threading.Thread(target=publish_then_interrupt, daemon=True)
        publisher.start()
        args = build_parser().parse_args(["monitor", "--connect", endpoint, "--record", str(record),
                                          "--screenshot", str(tmp_path / "d.png")])  # fmt: skip
        assert cmd_monitor(args) == 0
    finally:
        stop.set()
        if publisher is not None:
            publisher.join(timeout=60)  # it puts on the session: let it finish before the session closes
        fleet.close()
    report = json.loads(capsys.readouterr().out)  # not a terminal: the report on stdout, as JSON
    rec = report["recording"]
    assert rec["messages"] == report["messages"] >= 30 and rec["missing_total"] == 0, report
    msgs, status = recorded(record)
    assert status.complete and len(msgs) == rec["messages"]  # finalized, with everything handled
    assert (tmp_path / "d.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --- plots, and a recording cut short -------------------------------------------------------------------------------


def test_plot_rejects_corrupt_and_missing_files_with_clear_errors(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(os.urandom(4096))
    with pytest.raises(PlotError, match="MCAP"):
        read_recording(bad)
    with pytest.raises(PlotError, match="no such file"):
        read_recording(tmp_path / "missing.mcap")
    out = subprocess.run([sys.executable, "-m", "vhfi.nodes.cli", "plot", str(bad), "--out", str(tmp_path / "o")],
                         capture_output=True, text=True)  # fmt: skip
    assert out.returncode == 2 and "vhfi: error:" in out.stderr and "Traceback" not in out.stderr, out.stderr


def recorded(path) -> tuple[list, ReadStatus]:
    """Every message of a recording, finalized or cut, read front to back, and what the reading found."""
    status = ReadStatus()
    with open(path, "rb") as fh:
        return list(iter_recorded_messages(fh, status)), status


def write_board_states(path, rounds: int) -> tuple[list[int], list[bytes]]:
    """A 3-board recording flushed after every message: the file's size once each message is complete, and the
    JSON of each message, in order."""
    rec = McapRecorder(path, metadata={"fleet": "cut", "run": {"kp": 1000.0}})
    ends, datas = [], []
    for seq in range(1, rounds + 1):
        for b in range(3):
            msg = rec.record(board_state_key("bolt", b), encode(board_state(b, seq, 40 * seq)), time.time_ns())
            rec.flush()
            ends.append(path.stat().st_size)
            datas.append(json.dumps(msg.fields).encode())
    rec.close()
    return ends, datas


class McapTail(NamedTuple):
    """Where a finalized MCAP file's summary section and footer record lie, read from its footer."""

    summary_start: int
    summary_offset_start: int
    footer_start: int


MCAP_MAGIC_LEN = 8
MCAP_FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode 0x02, record length, summary start, summary offset start, CRC


def mcap_tail(whole: bytes) -> McapTail:
    footer_start = len(whole) - MCAP_MAGIC_LEN - MCAP_FOOTER_LEN
    opcode, length, summary_start, summary_offset_start = struct.unpack_from("<BQQQ", whole, footer_start)
    assert (opcode, length) == (0x02, 20), (opcode, length)  # the footer record
    assert 0 < summary_start < summary_offset_start < footer_start, (summary_start, summary_offset_start)
    return McapTail(summary_start, summary_offset_start, footer_start)


def test_a_finalized_recording_holds_the_summary_a_seeking_reader_uses(tmp_path):
    """vhfi writes its MCAP records itself (nodes/monitor/mcap_file.py); mcap's own readers are the judges."""
    import zlib

    path = tmp_path / "r.mcap"
    rec = McapRecorder(path, metadata={"fleet": "t"})
    keys = [board_state_key("bolt", 0), board_state_key("bolt", 1), linearization_key("bolt")]
    log_ns = [1_000 + 7 * i for i in range(9)]
    for i, t in enumerate(log_ns):
        payload = encode(LINEARIZATION) if i % 3 == 2 else encode(board_state(i % 3, i + 1, 40 * i))
        rec.record(keys[i % 3], payload, t)
    rec.close()
    whole = path.read_bytes()
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        by_topic = {c.topic: summary.statistics.channel_message_counts[cid] for cid, c in summary.channels.items()}
        metadata = [m.name for m in reader.iter_metadata()]
        seeked = [(c.topic, m.log_time) for _, c, m in reader.iter_messages(starting_at=log_ns[3])]
    assert summary.statistics.message_count == 9 and by_topic == dict.fromkeys(keys, 3)
    assert (summary.statistics.message_start_time, summary.statistics.message_end_time) == (log_ns[0], log_ns[-1])
    assert sorted(s.name for s in summary.schemas.values()) == ["vhfi.board_state", "vhfi.linearization"]
    assert summary.statistics.channel_count == 3 and summary.statistics.metadata_count == 2
    assert metadata == ["vhfi.run", "vhfi.recording"]
    assert seeked == [(keys[i % 3], t) for i, t in enumerate(log_ns) if t >= log_ns[3]]
    tail = mcap_tail(whole)
    (crc,) = struct.unpack_from("<I", whole, tail.footer_start + 25)
    assert crc == zlib.crc32(whole[tail.summary_start:tail.footer_start + 25])  # the summary's CRC, as MCAP defines it


def test_a_recording_cut_anywhere_reads_every_message_complete_before_the_cut(tmp_path):
    path = tmp_path / "r.mcap"
    ends, datas = write_board_states(path, 40)
    whole = path.read_bytes()
    tail = mcap_tail(whole)
    assert tail.summary_start > ends[-1]  # after every message (and the vhfi.recording metadata)
    header_end = ends[0] - 1  # inside the first message (header, metadata, schema, channel before it)
    in_summary = (tail.summary_start + 1, (tail.summary_start + tail.summary_offset_start) // 2)
    in_footer = (tail.footer_start + 1, tail.footer_start + MCAP_FOOTER_LEN // 2)
    cuts = sorted({header_end, ends[0], ends[0] + 1, ends[7] - 1, ends[7], ends[7] + 5, (ends[30] + ends[31]) // 2,
                   ends[-1], ends[-1] + 1, *in_summary, *in_footer, len(whole) - 1})  # fmt: skip
    assert len(cuts) == 14  # all distinct
    cut_path = tmp_path / "cut.mcap"
    for cut in cuts:
        cut_path.write_bytes(whole[:cut])
        msgs, status = recorded(cut_path)
        n_complete = sum(end <= cut for end in ends)
        assert len(msgs) == n_complete == status.messages, cut
        assert [json.loads(m.data) for m in msgs] == [json.loads(d) for d in datas[:n_complete]], cut
        assert not status.complete, cut
        assert status.metadata["vhfi.run"]["fleet"] == "cut"  # written at the start: a cut file keeps it
        rec = read_recording(cut_path)
        assert rec.messages == n_complete and not rec.complete
        assert sum(len(s) for s in rec.states.values()) == n_complete and rec.config["run"] == {"kp": 1000.0}
    msgs, status = recorded(path)
    assert status.complete and len(msgs) == len(datas)
    for cut in (4, 8, 20):  # inside the magic or the header: not a recording at all
        cut_path.write_bytes(whole[:cut])
        with pytest.raises(PlotError, match="MCAP"):
            read_recording(cut_path)


def test_the_recorder_hands_idle_writes_to_the_os_once_the_flush_period_has_passed(tmp_path):
    clock = [0.0]  # [s] a fake monotonic clock, set (not stepped) so that the instants are exact
    path = tmp_path / "idle.mcap"
    rec = McapRecorder(path, metadata={"fleet": "idle"}, clock=lambda: clock[0])
    rec.flush()  # at 0
    on_disk = path.stat().st_size
    clock[0] = FLUSH_PERIOD_S / 2
    rec.record(board_state_key("bolt", 0), encode(board_state(0, 1, 40)), time.time_ns())
    assert path.stat().st_size == on_disk, "written, but still in the process's buffer"
    clock[0] = FLUSH_PERIOD_S * 0.99
    rec.flush_if_due()  # idle, just before the period: nothing handed over yet
    assert path.stat().st_size == on_disk
    clock[0] = FLUSH_PERIOD_S
    rec.flush_if_due()  # idle, the period since the last flush has passed: on disk without another message
    assert path.stat().st_size > on_disk
    msgs, status = recorded(path)
    assert status.messages == 1 and json.loads(msgs[0].data)["seq"] == 1
    on_disk = path.stat().st_size
    rec.record(board_state_key("bolt", 0), encode(board_state(0, 2, 80)), time.time_ns())
    clock[0] = FLUSH_PERIOD_S * 1.99
    rec.flush_if_due()  # the period counts from that flush, not from the first write
    assert path.stat().st_size == on_disk
    clock[0] = FLUSH_PERIOD_S * 2
    rec.flush_if_due()
    assert recorded(path)[1].messages == 2
    rec.close()


def test_vhfi_plot_draws_a_cut_recording_and_says_it_was_cut(tmp_path):
    path = tmp_path / "r.mcap"
    ends, _ = write_board_states(path, 300)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: (ends[449] + ends[450]) // 2])  # 150 complete rounds and a torn record
    out = subprocess.run([sys.executable, "-m", "vhfi.nodes.cli", "plot", str(cut), "--out", str(tmp_path / "o")],
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "cut short" in out.stderr and "450 messages" in out.stderr, out.stderr
    assert sorted(p.name for p in (tmp_path / "o").glob("*.png")) == [
        "board_states.png", "foot_trajectory.png", "joint_velocities.png", "torques.png", "tracking_error.png"]


@pytest.fixture
def fleet_run(tmp_path):
    """Fleet runs that are always cleaned up; the leftovers check is the test's, before this cleanup."""
    runs = []

    def start(**kw) -> FleetRun:
        extra = kw.pop("extra", ())
        run = FleetRun(write_fleet(tmp_path, **kw), tmp_path / f"run{len(runs)}", extra=extra)
        runs.append(run)
        return run

    yield start
    for run in runs:
        run.close()


def wait_for(condition, timeout_s: float, what: str, poll_s: float = 0.05):
    """Poll condition() until it returns something truthy; fail naming what did not happen."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} did not happen within {timeout_s} s")
        time.sleep(poll_s)


def states_per_board(path) -> collections.Counter:
    """BoardStates on disk per key, in a recording that is still being written."""
    if not path.is_file() or path.stat().st_size == 0:
        return collections.Counter()
    try:
        msgs, _ = recorded(path)
    except Exception:  # noqa: BLE001 - the header may not be on disk yet
        return collections.Counter()
    return collections.Counter(m.topic for m in msgs if m.kind == "board_state")


def test_a_late_monitor_records_the_fleet_at_full_rate(fleet_run, tmp_path):
    # Long enough never to end by itself: stopped once the monitor has recorded what the test needs.
    run = fleet_run(clock="realtime", duration=600.0, name="monitored")
    run.wait_started()
    # While the fleet runs, the leftovers check finds its nodes: it is able to fail.
    running = leftovers(run.run_dir, sessions={run.proc.pid})
    nodes = ("plant", "board0", "board1", "board2", "controller", "linearizer")
    # Nodes forked by the zygote carry its command line (which names the run dir); status.json names their pids.
    assert {run.pid(n) for n in nodes} <= {p.pid for p in running}, running
    endpoint = run.endpoint
    # An independent subscriber keeps the raw bytes the boards published, to compare with the file. It only
    # appends in its callback: a probe that decoded there fell behind the monitor on a loaded machine, and the
    # router dropped what it could not take (the states' QoS drops under congestion).
    arrived: list[tuple[str, bytes]] = []
    probe = zenoh.open(make_config("client", connect=[endpoint]))
    probe_sub = probe.declare_subscriber("vhfi/bolt/board/*/state",
                                         lambda s: arrived.append((str(s.key_expr), s.payload.to_bytes())))  # fmt: skip
    wait_for(lambda: {k for k, _ in list(arrived)} == {board_state_key("bolt", b) for b in range(3)}, 60,
             "the probe receiving every board's state")  # fmt: skip
    record = tmp_path / "late.mcap"
    report_path = tmp_path / "monitor.json"
    mon = subprocess.Popen([sys.executable, "-m", "vhfi.nodes.cli", "monitor", "--connect", endpoint, "--record",
                            str(record), "--json", str(report_path), "--no-dashboard"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        # the recording (flushed as it goes) holds 1000 states of every board: over 1 s of the fleet's 1 kHz
        wait_for(lambda: len(c := states_per_board(record)) == 3 and min(c.values()) >= 1000, 120,
                 "1000 recorded states per board", poll_s=0.5)  # fmt: skip
        mon.send_signal(signal.SIGTERM)  # the file must come out finalized
        _, err = mon.communicate(timeout=60)
    finally:
        if mon.poll() is None:
            mon.kill()
            mon.wait()
    assert mon.returncode == 0, err
    with open(record, "rb") as fh:
        assert make_reader(fh).get_summary() is not None, "SIGTERM left the recording without its summary"
    probe_sub.undeclare()
    probe.close()
    raw = {}
    for key, payload in arrived:
        raw.setdefault((key, decode(payload).seq), payload)
    run.stop()  # the launcher stops its nodes and exits; what it left is noted before any cleanup
    assert run.leftovers == [], run.leftovers
    report = json.loads(report_path.read_text())
    seq = report["recording"]["seq"]
    for b in range(3):
        s = seq[board_state_key("bolt", b)]
        assert s["span"] >= 1000 and s["restarts"] == 0, s
        assert s["received"] / s["span"] >= 0.999 and s["duplicate"] == 0, s
    last_time: dict[str, int] = {}
    compared = 0
    for _schema, channel, message in read_mcap(record):
        assert message.publish_time >= last_time.get(channel.topic, 0), channel.topic  # monotonic source time
        last_time[channel.topic] = message.publish_time
        obj = json.loads(message.data)
        payload = raw.get((channel.topic, obj["seq"]))
        if payload is not None:
            sent = decode(payload)
            assert obj["tick"] == sent.tick and obj["mode"] == sent.mode
            for name in ("q_rad", "v_rad_s", "tau_nm"):
                assert np.array_equal(np.asarray(obj[name]), getattr(sent, name))
            compared += 1
    assert compared > 1000, compared


class StatePublisher:
    """The test's own boards: BoardStates of 3 boards per round, each round's publish wall time noted."""

    def __init__(self, session):
        self.pubs = [session.declare_publisher(board_state_key("bolt", b)) for b in range(3)]
        self.sent: dict[int, list[bytes]] = {}
        self.wall_ns: dict[int, int] = {}

    def round(self) -> int:
        seq = len(self.sent) + 1
        self.wall_ns[seq] = time.time_ns()
        self.sent[seq] = [encode(board_state(b, seq, 40 * seq)) for b in range(3)]
        for pub, payload in zip(self.pubs, self.sent[seq]):
            pub.put(payload)
        return seq


def test_a_monitor_killed_mid_run_leaves_a_recording_read_up_to_the_kill(tmp_path):
    endpoint = f"tcp/127.0.0.1:{next_port()}"
    record = tmp_path / "killed.mcap"
    session = zenoh.open(make_config("peer", listen=[endpoint]))
    mon = None
    try:
        boards = StatePublisher(session)
        t_start_ns = time.time_ns()
        mon = subprocess.Popen([sys.executable, "-m", "vhfi.nodes.cli", "monitor", "--connect", endpoint, "--record",
                                str(record), "--no-dashboard"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)  # fmt: skip

        def publish_until(done, what, timeout_s):
            deadline = time.monotonic() + timeout_s
            while not done():
                for _ in range(50):
                    boards.round()
                    time.sleep(0.001)  # ~1 kHz per board, as a fleet's BoardStates (pacing, not a wait)
                assert mon.poll() is None, mon.stderr.read().decode()
                assert time.monotonic() < deadline, f"{what} did not happen within {timeout_s} s"

        publish_until(lambda: states_per_board(record), "the monitor recording a first state", 180)
        # Idle: a short burst, then nothing. The recording must reach the file on time with no traffic behind it.
        burst_end = [boards.round() for _ in range(3)][-1]
        wait_for(lambda: max((json.loads(m.data)["seq"] for m in recorded(record)[0]), default=0) >= burst_end, 30,
                 "the idle monitor flushing its last messages", poll_s=0.01)  # fmt: skip
        idle_flush_s = (time.time_ns() - boards.wall_ns[burst_end]) / 1e9
        # Then traffic again, until more than a second of it is on disk, and a SIGKILL in the middle of it.
        def one_second_on_disk():
            msgs, _ = recorded(record)
            return msgs and msgs[-1].log_time_ns - msgs[0].log_time_ns > 1_000_000_000 and len(msgs)

        on_disk = []
        publish_until(lambda: on_disk.append(one_second_on_disk()) or on_disk[-1], "a second on disk", 120)
        os.kill(mon.pid, signal.SIGKILL)
        t_kill_ns = time.time_ns()
        assert mon.wait(timeout=30) == -signal.SIGKILL
        published = len(boards.sent)
    finally:
        if mon is not None and mon.poll() is None:
            mon.kill()
            mon.wait()
        session.close()
    msgs, status = recorded(record)
    assert not status.complete, "the kill left a finalized file: the cut was not tested"
    assert len(msgs) >= on_disk[-1] > 0  # what was on disk before the kill stays readable
    by_board = collections.defaultdict(list)
    for m in msgs:
        obj = json.loads(m.data)
        by_board[m.topic].append(obj["seq"])
        assert decode(boards.sent[obj["seq"]][obj["board_id"]]).q_rad.tolist() == obj["q_rad"]  # whole, exact
        assert t_start_ns <= m.log_time_ns <= t_kill_ns
    assert set(by_board) == {board_state_key("bolt", b) for b in range(3)}
    for key, seqs in by_board.items():
        # the file is a prefix of what the monitor handled: every seq from its first to its last, once, in order
        assert seqs == list(range(seqs[0], seqs[-1] + 1)), key
        assert seqs[-1] <= published
    span_s = (msgs[-1].log_time_ns - msgs[0].log_time_ns) / 1e9
    ran_s = (t_kill_ns - t_start_ns) / 1e9
    assert 1.0 < span_s < ran_s
    # what the kill lost: the flush period, plus what the monitor had not yet handled (its queue, under load)
    last_seq = max(s[-1] for s in by_board.values())
    lost_s = (t_kill_ns - boards.wall_ns[last_seq]) / 1e9
    print(f"idle burst on disk after {idle_flush_s:.2f} s; killed after {ran_s:.1f} s: {len(msgs)} messages over "
          f"{span_s:.2f} s on disk; the last {published - last_seq} rounds ({lost_s:.2f} s) lost")  # fmt: skip
    assert lost_s < FLUSH_PERIOD_S + 2.0, lost_s


def test_fleet_up_record_runs_a_monitor_node_and_plot_draws_its_file(fleet_run, tmp_path):
    record = tmp_path / "fleet.mcap"
    run = fleet_run(clock="lockstep", duration=0.5, name="recorded", extra=("--record", str(record)))
    summary = run.wait()  # the launcher exits by itself; what it left is noted before any cleanup
    assert run.leftovers == [], run.leftovers
    assert summary["completed"], summary["events"]
    rec = summary["recording"]
    assert rec["missing_total"] == 0 and rec["messages"] > 1500, rec
    out = tmp_path / "plots"
    res = subprocess.run([sys.executable, "-m", "vhfi.nodes.cli", "plot", str(record), "--out", str(out)],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 0, res.stderr
    with open(record, "rb") as fh:
        assert make_reader(fh).get_summary() is not None, "the node's recording was not finalized"
    names = sorted(p.name for p in out.glob("*.png"))
    assert names == ["board_states.png", "foot_trajectory.png", "joint_velocities.png", "torques.png",
                     "tracking_error.png"], names  # fmt: skip
