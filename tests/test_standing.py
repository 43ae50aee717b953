"""Solo-12 on the ground: its robot file, the standing controller, and short in-process runs with the IMU."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from vhfi.boards import so3
from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.inprocess.experiment import run_one
from vhfi.dynamics.robot_file import BUILT_IN_DIR, RobotFileError, load_robot
from vhfi.dynamics.run_config import RunConfig

# Short runs at 200 Hz: the standing controller's A comes from finite differences (61 evaluations a call).
SHORT = {"robot": "solo12-ground", "controller": "stand", "duration_s": 0.2, "controller_rate_hz": 200.0,
         "settle_s": 0.05}  # fmt: skip


def test_the_ground_robot_file_declares_its_base_feet_and_imu():
    robot = load_robot("solo12-ground")
    assert robot.floating and robot.stand is None
    assert robot.ground.contact_frames == robot.feet
    assert robot.imu.value("sample_rate_hz") == 1000.0 and robot.imu.value("attitude_rate_hz") == 500.0
    assert all(getattr(robot.imu, name).is_estimate for name in ("latency_s", "gyro_bias_rad_s", "filter_gain_rad_s"))
    assert not load_robot("solo12").floating


def _without_imu(text: str) -> str:
    start, end = text.index("[imu]\n"), text.index("[actuator]\n")
    return text[:start] + text[end:]


BAD_GROUND = {
    "no IMU": (None, _without_imu, r"imu", "missing"),
    "a stand as well": ("[ground]\n", "[stand]\nfixed_base = true\nheight_m = 0.2\nattitude_rpy_rad = [0.0, 0.0, 0.0]\n\n[ground]\n",
                        r"stand", "exactly one of \\[stand\\]"),
    "an attitude rate that does not divide the sample rate": ('attitude_rate_hz = { value = 500.0', 'attitude_rate_hz = { value = 300.0',
                                                              r"imu\.attitude_rate_hz", "whole divisor"),
    "a foot of no radius": ("foot_radius_m = { value = 0.0175", "foot_radius_m = { value = 0.0", r"ground\.foot_radius_m", "> 0"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(BAD_GROUND))
def test_a_bad_ground_robot_file_is_one_error_naming_its_field(case, tmp_path):
    old, new, field, message = BAD_GROUND[case]
    text = (BUILT_IN_DIR / "solo12-ground.toml").read_text()
    path = tmp_path / "bad.toml"
    if old is None:
        path.write_text(new(text))
    else:
        assert old in text, case
        path.write_text(text.replace(old, new, 1))
    with pytest.raises(RobotFileError) as exc:
        load_robot(str(path))
    assert re.search(f"^{re.escape(str(path))}: {field}.*: .*({message})", str(exc.value)), str(exc.value)


@pytest.mark.parametrize("changes, field, words", [
    ({"robot": "bolt", "controller": "stand"}, "controller", "stands a floating robot"),
    ({"robot": "solo12-ground", "controller": "id"}, "controller", "stands on the ground"),
    ({"robot": "bolt", "mode": "interp-no-imu"}, "mode", "has none"),
    ({"robot": "bolt", "imu": "seed=3"}, "imu", "for a floating robot"),
    ({"robot": "solo12", "attitude": "axis=pitch"}, "attitude", "for controller 'stand'"),
    ({"robot": "solo12-ground", "controller": "stand", "safety": "imu_stale_s=0.001"}, "safety", "own delay"),
])  # fmt: skip
def test_a_config_refuses_what_a_floating_or_standing_robot_cannot_take(changes, field, words):
    from vhfi.dynamics.run_options import attitude_from, imu_from

    from vhfi.dynamics.run_options import safety_from

    parse = {"attitude": attitude_from, "imu": imu_from, "safety": safety_from}
    parsed = {k: parse[k](v) if k in parse else v for k, v in changes.items()}
    with pytest.raises(ConfigError) as exc:
        RunConfig(**parsed)
    assert exc.value.field == field and words in str(exc.value)


def test_solo12_stands_and_tracks_a_roll_with_the_imu_in_its_law():
    result = run_one(RunConfig(**SHORT, mode="interp"))
    rec = result.record
    assert not rec["aborted"], rec["abort_reason"]
    assert rec["jacobian_source"] == "finite_differences"  # the controller API's fallback, named
    assert rec["att_err_deg"]["p95"] < 2.0  # ±10° of roll at 0.5 Hz, tracked within two degrees
    assert rec["feet_lifted"] == 0 and rec["feet_slipped"] == 0
    assert rec["imu_samples_accepted"] == 200 and rec["imu_fallback_evaluations"] == 0  # 1 kHz for 0.2 s
    assert 0.0 < rec["imu_att_err_deg"]["p50"] < 1.0  # the estimate is late (latency, 500 Hz) and noisy, not by much
    assert rec["stand_cone_violations"] == 0
    base = result.trajectory.base
    roll = np.array([so3.roll_pitch_yaw(q)[0] for q in base.quat_wxyz])
    assert roll[-1] > np.radians(4.0)  # it did roll: sin(2π·0.5·0.2) · 10° = 5.9°
    assert json.loads(json.dumps(rec, allow_nan=True))["trajectory_sha256"] == result.trajectory.sha256()


def test_a_stand_run_is_deterministic_and_the_imu_seed_reaches_the_bits():
    from vhfi.dynamics.run_options import imu_from

    short = {**SHORT, "duration_s": 0.06, "mode": "interp-no-imu"}
    a, b = (run_one(RunConfig(**short)).record for _ in range(2))
    assert a["trajectory_sha256"] == b["trajectory_sha256"]
    other = run_one(RunConfig(**short, imu=imu_from("seed=5"))).record
    assert other["trajectory_sha256"] != a["trajectory_sha256"]


@pytest.mark.parametrize("action", ["safe", "joint_only"])
def test_an_imu_dropout_latches_safe_or_runs_the_joint_only_law_as_configured(action):
    from vhfi.dynamics.run_options import imu_from, safety_from

    cfg = RunConfig(**SHORT, mode="interp", imu=imu_from("dropout_start_s=0.05,dropout_s=0.02"),
                    safety=safety_from(f"imu_stale_action={action}"))  # fmt: skip
    rec = run_one(cfg).record
    if action == "safe":
        assert rec["aborted"] and "stale_imu" in rec["abort_reason"]
        assert 0.05 + 0.005 <= rec["abort_time_s"] <= 0.05 + 0.005 + 0.002  # the bound past the last sample
    else:
        assert not rec["aborted"], rec["abort_reason"]
        assert rec["imu_fallback_evaluations"] > 0
        assert rec["feet_lifted"] == 0  # it stands on, on a frozen attitude (the controller's too: it reads the IMU)


def test_a_stand_robots_fleet_file_pointed_at_the_ground_robot_says_it_lacks_the_imu_node(tmp_path):
    from vhfi.nodes.fleet.spec import FleetSpecError, load_fleet

    shipped = (BUILT_IN_DIR.parents[1] / "deploy" / "bolt-id.toml").read_text()
    ground = tmp_path / "ground.toml"
    ground.write_text(shipped.replace('robot = "bolt"', 'robot = "solo12-ground"'))
    with pytest.raises(FleetSpecError, match="its IMU is a member of the ring: the fleet needs exactly one imu node"):
        load_fleet(ground)
