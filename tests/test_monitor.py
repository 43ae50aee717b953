"""The monitor: JSON wire form, MCAP recording, seq gaps, read-only session, plots, and a live late join."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from vhfi.nodes.monitor.jsonwire import WireRejected, json_schema, wire_to_json_dict
from vhfi.nodes.monitor.monitor import Monitor
from vhfi.nodes.monitor.readonly import ReadOnlySession, ReadOnlyViolation
from vhfi.nodes.monitor.recorder import McapRecorder
from vhfi.nodes.plot_cmd import PlotError, read_recording
from vhfi.schema import BoardState, FeedbackLaw, decode, encode
from vhfi.schema.messages import MESSAGE_TYPES

from .fleet_helpers import FleetRun, processes_mentioning, write_fleet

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
    for msg in (board_state(0, 5, 200), law):
        obj = json.loads(json.dumps(wire_to_json_dict(encode(msg))))
        for name in ("seq", "tick", "wall_ns", "sender"):
            assert obj[name] == getattr(msg, name)
        arrays = ("q_rad", "v_rad_s", "tau_nm") if isinstance(msg, BoardState) else ("A_rows", "b_nm")
        for name in arrays:
            assert np.array_equal(np.asarray(obj[name]), getattr(msg, name)), name  # bit-exact floats


def test_each_kind_has_a_json_schema_naming_every_field():
    for cls in MESSAGE_TYPES:
        schema = json.loads(json_schema(cls))
        fields = {"kind"} | {f.name for f in dataclasses.fields(cls)}
        assert set(schema["required"]) == fields and set(schema["properties"]) == fields, cls


@pytest.mark.parametrize("payload,reason", [
    (b"\xc1garbage", "malformed"),
    (b"\x93\x01\x02\x03", "malformed"),
    (None, "version"),
    ("kind", "unknown_kind"),
])  # fmt: skip
def test_bad_payloads_are_rejected_with_a_reason(payload, reason):
    import msgpack

    good = msgpack.unpackb(encode(board_state(0, 1, 40)), raw=False)
    if payload is None:
        payload = msgpack.packb({**good, "version": 99}, use_bin_type=True)
    elif payload == "kind":
        payload = msgpack.packb({**good, "kind": "nope"}, use_bin_type=True)
    with pytest.raises(WireRejected) as exc:
        wire_to_json_dict(payload)
    assert exc.value.reason == reason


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
    assert report["rejected"] == {"vhfi/bolt/board/0/state:malformed": 1}
    msgs = read_mcap(path)
    assert len(msgs) == 6
    for schema, channel, message in msgs:
        assert channel.topic == "vhfi/bolt/board/0/state" and channel.message_encoding == "json"
        assert schema.encoding == "jsonschema" and schema.name == "vhfi.board_state"
        obj = json.loads(message.data)
        assert message.publish_time == sent[obj["seq"]].wall_ns  # the source timestamp
        assert obj["q_rad"] == sent[obj["seq"]].q_rad.tolist()


class RecordingSession:
    """A stand-in Zenoh session that notes every call the monitor makes."""

    def __init__(self):
        self.calls = []

    def declare_subscriber(self, key, handler):
        self.calls.append(("declare_subscriber", key))
        return _Undeclarable()

    def liveliness(self):
        session = self

        class Liveliness:
            def declare_subscriber(self, key, handler, history=False):
                session.calls.append(("liveliness.declare_subscriber", key))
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


def test_the_monitor_cannot_command_anything(tmp_path):
    raw = RecordingSession()
    session = ReadOnlySession(raw)
    mon = Monitor(session, record=str(tmp_path / "x.mcap"))
    mon.close()
    kinds = {c[0] for c in raw.calls}
    assert kinds <= {"declare_subscriber", "liveliness.declare_subscriber", "get"}, raw.calls
    for write in ("declare_publisher", "put", "delete", "declare_queryable"):
        with pytest.raises(ReadOnlyViolation):
            getattr(session, write)("vhfi/bolt/board/0/law")
    with pytest.raises(ReadOnlyViolation):
        session.liveliness().declare_token("vhfi/bolt/monitor/0/alive")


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


def test_plot_of_a_truncated_recording_reads_up_to_the_cut_or_says_why(tmp_path):
    path = tmp_path / "r.mcap"
    rec = McapRecorder(path)
    for seq in range(1, 400):
        for b in range(3):
            rec.record(f"vhfi/bolt/board/{b}/state", encode(board_state(b, seq, 40 * seq)), time.time_ns())
    rec.close()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    try:
        states, _ = read_recording(cut)
    except PlotError as exc:
        assert "MCAP" in str(exc)
    else:
        assert 0 < len(states) < 399
    out = subprocess.run([sys.executable, "-m", "vhfi.nodes.cli", "plot", str(cut), "--out", str(tmp_path / "o")],
                         capture_output=True, text=True)  # fmt: skip
    assert "Traceback" not in out.stderr, out.stderr


@pytest.fixture
def fleet_run(tmp_path):
    runs = []

    def start(**kw) -> FleetRun:
        extra = kw.pop("extra", ())
        run = FleetRun(write_fleet(tmp_path, **kw), tmp_path / f"run{len(runs)}", extra=extra)
        runs.append(run)
        return run

    yield start
    for run in runs:
        run.close()
        time.sleep(0.2)
        assert not processes_mentioning(str(run.run_dir)), "processes left behind"


def test_a_late_monitor_records_the_fleet_at_full_rate(fleet_run, tmp_path):
    import zenoh

    from vhfi.nodes.zenoh_config import make_config

    run = fleet_run(clock="realtime", duration=9.0, name="monitored")
    run.wait_started()
    endpoint = run.endpoint
    # An independent subscriber keeps the raw bytes the boards published, to compare with the file.
    raw = {}
    probe = zenoh.open(make_config("client", connect=[endpoint]))
    probe_sub = probe.declare_subscriber("vhfi/bolt/board/*/state",
                                         lambda s: raw.setdefault((str(s.key_expr), decode(s.payload.to_bytes()).seq),
                                                                  s.payload.to_bytes()))  # fmt: skip
    time.sleep(1.0)
    record = tmp_path / "late.mcap"
    report_path = tmp_path / "monitor.json"
    mon = subprocess.Popen([sys.executable, "-m", "vhfi.nodes.cli", "monitor", "--connect", endpoint, "--record",
                            str(record), "--json", str(report_path), "--no-dashboard"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        time.sleep(6.5)  # its imports, then at least 5 s of recording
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
    run.wait()
    report = json.loads(report_path.read_text())
    seq = report["recording"]["seq"]
    for b in range(3):
        s = seq[f"vhfi/bolt/board/{b}/state"]
        published = s["last_seq"] - s["first_seq"] + 1
        assert published > 500, s  # about 5 s of 1 kHz states, however slow the fleet ran
        assert s["received"] / published >= 0.999, s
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


def test_fleet_up_record_runs_a_monitor_node_and_plot_draws_its_file(fleet_run, tmp_path):
    record = tmp_path / "fleet.mcap"
    run = fleet_run(clock="lockstep", duration=0.5, name="recorded", extra=("--record", str(record)))
    summary = run.wait()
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
