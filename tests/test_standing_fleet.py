"""Solo-12 on the ground as a fleet: six boards and the IMU node on one ring, equal to the in-process run bit
for bit, and what the fleet refuses or counts on the way (a fleet without its IMU, a law without its attitude)."""

from __future__ import annotations

import dataclasses
import json
import tomllib

import numpy as np
import pytest
from rich.console import Console

from vhfi.dynamics.inprocess.executor import InProcessExecutor
from vhfi.dynamics.linearizer import Linearizer, feedback_law
from vhfi.nodes.context import run_config_from_table
from vhfi.nodes.fleet.spec import FleetSpecError, parse_fleet
from vhfi.nodes.monitor.dashboard import imu_table
from vhfi.nodes.monitor.jsonwire import wire_to_json_dict
from vhfi.nodes.monitor.view import FleetView
from vhfi.schema import REASON_INVALID, DecodeError, FeedbackLaw, ImuState, Inbox, decode, encode

from .fleet_helpers import run_shipped_fleet

FLEET = "solo12-stand"
SIM_S = 0.1  # 50 laws of the standing controller (about 50 ms each: its Jacobian is finite differences)


def in_process(shipped: str, duration_s: float, run_extra: dict | None = None):
    table = {**tomllib.loads(shipped)["run"], **(run_extra or {}), "robot": "solo12-ground"}
    return InProcessExecutor(run_config_from_table(table, duration_s)).run()


def test_the_lockstep_stand_fleet_equals_the_in_process_run_bit_for_bit(tmp_path):
    summary, shipped = run_shipped_fleet(tmp_path, FLEET, [("duration_s = 1.0", f"duration_s = {SIM_S}")])
    assert tomllib.loads(shipped)["fleet"]["clock"] == "lockstep"
    assert summary["completed"], summary["events"]
    reference = in_process(shipped, SIM_S)
    assert not reference.aborted, reference.abort_reason
    assert summary["trajectory_sha256"] == reference.sha256()  # joints and the base's attitude
    # The IMU member took every sample the in-process one did, refused none, and published θ, ω every 1 ms.
    imu = json.loads((tmp_path / "run" / "results" / "imu.json").read_text())
    assert imu["exit_reason"] == "finished", imu
    assert summary["imu"]["imu_samples_accepted"] == imu["imu_samples_accepted"]
    assert {k: imu[k] for k in reference.counts if k in imu} == {
        k: v for k, v in reference.counts.items() if k != "imu_fallback_evaluations"}
    assert imu["imu_samples_accepted"] > 90 and imu["imu_rejected_invalid"] == imu["imu_rejected_stale"] == 0
    assert imu["states_published"] == round(SIM_S * 1000) + 1
    assert all(b["mode"] == "armed" for b in summary["boards"].values()), summary["boards"]
    # Each board heard the IMU within its staleness bound; its ring delay counts the boards only.
    health = [b["health"] for b in summary["boards"].values()]
    assert all(0 <= h["imu_age_ticks"] <= 200 and h["ring_stale_ticks"] <= 10 for h in health), health
    # Judged as a standing robot is: the base attitude against the roll reference, not foot circles.
    assert set(summary["tracking"]) >= {"attitude_err_deg", "vibration_rad_s"}
    assert 0 < summary["tracking"]["attitude_err_deg"]["p50"] < 3.0


def test_an_imu_dropout_falls_back_to_the_joint_only_law_in_the_fleet_as_in_process_and_is_recorded(tmp_path):
    # The IMU's samples stop reaching the ring for 20 ms; the boards run their laws without its columns. A
    # monitor records the run, the IMU's states with it.
    extra = {"imu": {"dropout_start_s": 0.03, "dropout_s": 0.02}, "safety": {"imu_stale_action": "joint_only"}}
    lines = 'imu = { dropout_start_s = 0.03, dropout_s = 0.02 }\nsafety = { imu_stale_action = "joint_only" }\n'
    summary, shipped = run_shipped_fleet(tmp_path, FLEET, [("duration_s = 1.0", f"duration_s = {SIM_S}"),
                                                           ("latency_ticks = 40\n", "latency_ticks = 40\n" + lines)],
                                       extra=("--record", str(tmp_path / "stand.mcap")))  # fmt: skip
    assert summary["completed"], summary["events"]
    reference = in_process(shipped, SIM_S, extra)
    assert reference.counts["imu_fallback_evaluations"] > 0
    assert summary["trajectory_sha256"] == reference.sha256()
    fallbacks = sum(b["health"]["imu_fallback_evaluations"] for b in summary["boards"].values())
    assert fallbacks == reference.counts["imu_fallback_evaluations"]
    # The IMU member published through the dropout (what it holds goes stale, its states do not stop).
    stream = summary["recording"]["seq"]["vhfi/solo12-ground/imu/0/attitude"]
    assert stream["received"] == round(SIM_S * 1000) + 1 and stream["missing"] == 0, stream


# -- refusals and the wire ------------------------------------------------------------------------------------
def _fleet(robot: str, kinds: list[str]) -> dict:
    nodes = [{"id": "plant", "kind": "plant"}]
    n_boards = 6 if robot.startswith("solo12") else 3
    nodes += [{"id": f"board{b}", "kind": "board", "args": {"board_id": b}} for b in range(n_boards)]
    nodes += [{"id": kind, "kind": kind} for kind in kinds]
    return {"fleet": {"name": "t", "robot": robot, "clock": "lockstep", "duration_s": 0.1}, "node": nodes}


def test_a_floating_robot_fleet_needs_its_imu_node_and_a_stand_robot_refuses_one():
    parse_fleet(_fleet("solo12-ground", ["imu", "controller", "linearizer"]))
    with pytest.raises(FleetSpecError, match="exactly one imu node, found 2: imu, imu2"):
        fleet = _fleet("solo12-ground", ["imu", "controller", "linearizer"])
        fleet["node"].append({"id": "imu2", "kind": "imu"})
        parse_fleet(fleet)
    with pytest.raises(FleetSpecError, match="on a stand, whose ring has no IMU member"):
        parse_fleet(_fleet("bolt", ["imu", "controller", "linearizer"]))


def _floating_law(cfg) -> FeedbackLaw:
    fw = cfg.firmware_config()
    lin = Linearizer(fw.joint_index, "interp", 40, floating=True)
    x = np.zeros(fw.n_state)
    x[0] = 0.1  # a rolled base
    law = lin.build(x, np.ones(fw.n_joints), np.full((fw.n_joints, fw.n_state), 0.5), 0)[0]
    return feedback_law(law, sender="linearizer", seq=1)


def test_a_floating_law_carries_its_attitude_on_the_wire_and_one_without_it_is_refused_and_counted():
    cfg = run_config_from_table({"robot": "solo12-ground", "controller": "stand"}, 0.1)
    msg = _floating_law(cfg)
    back = decode(encode(msg), FeedbackLaw, n_joints=12, floating=True)
    assert np.array_equal(back.base_quat_wxyz, msg.base_quat_wxyz) and back.base_quat_wxyz[1] > 0.04
    assert np.array_equal(back.b_no_imu_nm, msg.b_no_imu_nm)
    inbox = Inbox(FeedbackLaw, board_id=0, n_joints=12, floating=True)
    bare = dataclasses.replace(msg, base_quat_wxyz=None, b_no_imu_nm=None, seq=2)
    assert inbox.accept(encode(bare)) is None and inbox.rejected[REASON_INVALID] == 1
    with pytest.raises(DecodeError, match="base_quat_wxyz and b_no_imu_nm together"):
        dataclasses.replace(msg, b_no_imu_nm=None)
    with pytest.raises(DecodeError, match="expected a unit quaternion"):
        dataclasses.replace(msg, base_quat_wxyz=np.array([1.0, 0.1, 0.0, 0.0]))
    with pytest.raises(DecodeError, match="A_rows"):  # a stand robot's receiver: 24 columns, not 30
        decode(encode(msg), FeedbackLaw, n_joints=12)


def test_an_imu_state_from_the_future_is_refused_and_the_monitor_shows_the_ring_attitude():
    with pytest.raises(DecodeError, match="stamp_tick"):
        ImuState(sender="imu", seq=0, tick=40, theta_rad=[0.0] * 3, omega_rad_s=[0.0] * 3, stamp_tick=41)
    view = FleetView(robot=None)
    state = ImuState(sender="imu", seq=0, tick=4000, theta_rad=[np.radians(5.0), 0.0, 0.0], omega_rad_s=[0.1, 0, 0],
                     stamp_tick=3980)  # fmt: skip
    view.add("vhfi/solo12-ground/imu/0/attitude", wire_to_json_dict(encode(state)), 1)
    view.add("vhfi/solo12-ground/imu/0/health", {"kind": "health", "node": "imu", "counters": {
        "imu_samples_accepted": 200, "imu_rejected_stale": 2}}, 2)  # fmt: skip
    console = Console(width=120, record=True)
    console.print(imu_table(view))
    text = console.export_text()
    assert "roll / pitch / yaw [°]  │ +5.00 /" in text and "ω (rad/s)" in text and "20 ticks" in text and "200 / 2" in text
