"""Robot files (dynamics/robot_file.py): the built-in ones, a user's own, and every refusal naming file and field."""

from __future__ import annotations

import math
import re
import shutil

import numpy as np
import pytest

from vhfi.boards.config import JOINT_VELOCITY_LIMIT_RAD_S, SAFE_DAMPING_NMS_PER_RAD
from vhfi.dynamics.parameters import ActuatorParams, FrictionParams, TransmissionParams
from vhfi.dynamics.robot import DEFAULT_BOARD_MAP, JOINT_NAMES, LEFT_FOOT_FRAME, Q_HOME_RAD, RIGHT_FOOT_FRAME
from vhfi.dynamics.robot_file import BUILT_IN_DIR, PARAMETERS, RobotFileError, built_in_robots, load_robot


def test_bolts_file_holds_exactly_the_parameters_the_plant_and_firmware_use_today():
    """dynamics/robot.py takes Bolt's joints, boards, home and frames from the file (the golden trajectories pin
    those); the plant's and the firmware's parameters still have their defaults in code, and must agree to the bit."""
    bolt = load_robot("bolt")
    assert (bolt.joints, bolt.boards, bolt.task_frames) == (JOINT_NAMES, DEFAULT_BOARD_MAP, (RIGHT_FOOT_FRAME,))
    assert set(bolt.feet) == {LEFT_FOOT_FRAME, RIGHT_FOOT_FRAME} and np.array_equal(bolt.home_rad, Q_HOME_RAD)
    code = {"actuator": ActuatorParams(), "transmission": TransmissionParams(), "friction": FrictionParams()}
    for group, params in code.items():
        for name in PARAMETERS[group]:
            assert bolt.uniform(group, name) == getattr(params, name), (group, name)
    assert bolt.uniform("safety", "safe_damping_nms_per_rad") == SAFE_DAMPING_NMS_PER_RAD
    assert bolt.uniform("safety", "joint_velocity_limit_rad_s") == JOINT_VELOCITY_LIMIT_RAD_S


def test_solo12_is_twelve_joints_on_six_boards_with_odris_published_figures():
    solo = load_robot("solo12")  # checked against example-robot-data's solo12.urdf
    assert solo.n_joints == 12 and solo.n_boards == 6
    assert sorted(j for pair in solo.boards for j in pair) == sorted(solo.joints)
    assert [solo.uniform("actuator", n) for n in ("kt_nm_per_a", "gear_ratio", "current_limit_a")] == [0.025, 9.0, 8.0]
    assert solo.uniform("safety", "safe_damping_nms_per_rad") == 0.2
    assert solo.parameter("transmission", "belt_stiffness_nm_per_rad")[0].is_estimate  # belts: not published
    assert len(solo.task_frames) == 4


@pytest.mark.parametrize("name", built_in_robots())
def test_every_built_in_value_says_where_it_comes_from(name):
    robot = load_robot(name)
    assert bool(robot.boards_provenance.source) != bool(robot.boards_provenance.estimate)
    for group, params in robot.parameters.items():
        for param, per_joint in params.items():
            assert len(per_joint) == robot.n_joints
            for value in per_joint:
                assert bool(value.source) != bool(value.estimate), (group, param)
                assert math.isfinite(value.value)


def test_a_users_own_file_next_to_their_work_loads_like_the_built_in_one(tmp_path):
    built_in = load_robot("bolt")
    shutil.copy(built_in.urdf, tmp_path / "my_bolt.urdf")
    text = (BUILT_IN_DIR / "bolt.toml").read_text()
    own = tmp_path / "my_bolt.toml"
    own.write_text(text.replace('"example-robot-data/bolt_description/robots/bolt.urdf"', '"my_bolt.urdf"'))
    mine = load_robot(str(own))
    assert mine.urdf == tmp_path / "my_bolt.urdf" and mine.path == own
    for field in ("name", "joints", "home_rad", "boards", "stand", "feet", "task_frames", "parameters"):
        assert getattr(mine, field) == getattr(built_in, field), field


def test_a_per_joint_table_overrides_one_joints_value(tmp_path):
    path = tmp_path / "r.toml"
    path.write_text((BUILT_IN_DIR / "bolt.toml").read_text().replace(
        '"example-robot-data/', '"' + str(load_robot("bolt").urdf).rsplit("bolt_description", 1)[0]) +
        '\n[per_joint.FR_KFE]\ncoulomb_nm = { value = 0.05, estimate = "a stiffer knee" }\n')  # fmt: skip
    robot = load_robot(str(path))
    coulomb = [p.value for p in robot.parameter("friction", "coulomb_nm")]
    assert coulomb == [0.02] * 5 + [0.05]
    with pytest.raises(RobotFileError, match=r"friction\] coulomb_nm differs between joints"):
        robot.uniform("friction", "coulomb_nm")
    # A run takes one value per robot so far: refused before it starts, saying how to give it.
    from vhfi.dynamics.run_config import RunConfig

    with pytest.raises(RobotFileError, match=r"coulomb_nm differs between joints.*give it once, in \[friction\]"):
        RunConfig(robot=str(path))


BOLT_MAP = 'map = [["FL_HAA", "FR_HAA"], ["FL_HFE", "FL_KFE"], ["FR_HFE", "FR_KFE"]]'
BAD_EDITS = {  # case: (old text, replaced everywhere by new text, the field named, what the message says)
    "tilted stand": ("attitude_rpy_rad = [0.0, 0.0, 0.0]", "attitude_rpy_rad = [0.1, 0.0, 0.0]",
                     r"stand\.attitude_rpy_rad", "tilted stand is not modelled yet"),
    "unknown joint on a board": (BOLT_MAP, BOLT_MAP.replace('"FL_HAA", "FR_HAA"', '"FL_HAA", "XX_HAA"'),
                                 r"boards\.map\[0\]", "unknown joint 'XX_HAA'"),
    "a board with one joint": (BOLT_MAP, BOLT_MAP.replace('["FL_HAA", "FR_HAA"]', '["FL_HAA"]'),
                               r"boards\.map\[0\]", "drives 1 joints; a uOmodri drives exactly 2"),
    "a board with three joints": (BOLT_MAP, BOLT_MAP.replace('["FL_HAA", "FR_HAA"]', '["FL_HAA", "FR_HAA", "FL_HFE"]'),
                                  r"boards\.map\[0\]", "drives 3 joints"),
    "a joint on two boards": (BOLT_MAP, BOLT_MAP.replace('["FR_HFE", "FR_KFE"]', '["FR_HFE", "FL_KFE"]'),
                              r"boards\.map\[2\]", "'FL_KFE' is also on board 1"),
    "a joint on no board": (BOLT_MAP, BOLT_MAP.replace(', ["FR_HFE", "FR_KFE"]', ''),
                            r"boards\.map", r"joints on no board: \['FR_HFE', 'FR_KFE'\]"),
    "joints that do not match the URDF": ('"FR_KFE"', '"FR_KNEE"', "joints",  # renamed everywhere in the file
                                          "the URDF has \\['FR_KFE'\\] more, the file \\['FR_KNEE'\\] more"),
    "a task frame that does not exist": ('task = ["FR_FOOT"]', 'task = ["FR_TOE"]', r"frames\.task",
                                         "'FR_TOE' is no link or joint"),
    "a non-finite parameter": ("{ value = 0.025, source", "{ value = nan, source", r"actuator\.kt_nm_per_a",
                               "expected a finite number > 0, got nan"),
    "a negative parameter": ("{ value = 0.02, estimate", "{ value = -0.02, estimate", r"friction\.coulomb_nm",
                             "expected a finite number >= 0, got -0.02"),
    "a zero gear ratio": ("{ value = 9.0, source", "{ value = 0.0, source", r"actuator\.gear_ratio", "> 0, got 0.0"),
    "a fractional encoder": ("{ value = 20000,", "{ value = 20000.5,", r"actuator\.encoder_counts_per_motor_turn",
                             "expected an integer"),
    "a value without its provenance": ('{ value = 12.0, source = "ODRI uOmodri / Bolt configs" }', "{ value = 12.0 }",
                                       r"actuator\.current_limit_a", "exactly one of source"),
    "an unknown parameter": ("[friction]\n", "[friction]\nstiction_nm = { value = 1.0, estimate = \"x\" }\n",
                             r"friction\.stiction_nm", "unknown parameter"),
    "a home posture of the wrong length": ("home_rad = [0.0, 0.8, -1.6, 0.0, 0.8, -1.6]", "home_rad = [0.0, 0.8]",
                                           "home_rad", "expected 6 finite numbers"),
    "a floating base on a stand": ("fixed_base = true", "fixed_base = false", r"stand\.fixed_base", "instead of \\[stand\\]"),
    "an unknown top-level key": ('name = "bolt"', 'name = "bolt"\ncolour = "red"', "colour", "unknown key"),
    "a typo in the stand": ("height_m = 0.0", "heigth_m = 0.0", r"stand\.heigth_m", "unknown key"),
    "a foot listed twice": ('feet = ["FL_FOOT", "FR_FOOT"]', 'feet = ["FR_FOOT", "FR_FOOT"]', r"frames\.feet",
                            "listed twice"),
    "an integer too large to be a robot's": ("height_m = 0.0", "height_m = " + "9" * 400, r"stand\.height_m",
                                             "expected a finite number"),
    "joints out of the URDF's order": ('joints = ["FL_HAA", "FL_HFE"', 'joints = ["FL_HFE", "FL_HAA"', "joints",
                                       "the models built from bolt.urdf order them"),
    "an empty provenance": ('estimate = "Bolt\'s wiring is not published"', 'source = ""', "boards",
                            "exactly one of source"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(BAD_EDITS))
def test_a_bad_robot_file_is_one_error_naming_the_file_and_the_field(case, tmp_path):
    old, new, field, message = BAD_EDITS[case]
    text = (BUILT_IN_DIR / "bolt.toml").read_text()
    assert old in text, case  # the edit applies: the case tests what it says
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new))
    with pytest.raises(RobotFileError) as exc:
        load_robot(str(path))
    assert re.search(f"^{re.escape(str(path))}: {field}: .*{message}", str(exc.value)), str(exc.value)


def test_a_file_that_is_not_utf8_is_one_error_naming_it(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes((BUILT_IN_DIR / "bolt.toml").read_bytes().replace(b"# Bolt", b"# Bolt \xe9"))
    with pytest.raises(RobotFileError, match=f"^{re.escape(str(path))}: not a readable TOML file"):
        load_robot(str(path))


def test_solo12s_boards_are_odris_motor_pairs():
    """ODRI's Solo12 driver: joint i (URDF order) is motor motor_numbers[i]; board k drives motors 2k and 2k+1."""
    solo = load_robot("solo12")
    motor_numbers = [0, 3, 2, 1, 5, 4, 6, 9, 8, 7, 11, 10]
    by_motor = {m: solo.joints[i] for i, m in enumerate(motor_numbers)}
    assert solo.boards == tuple((by_motor[2 * k], by_motor[2 * k + 1]) for k in range(6))


def test_an_unknown_robot_name_lists_the_built_in_ones():
    with pytest.raises(RobotFileError, match="unknown robot 'bolt2'.*bolt, solo12"):
        load_robot("bolt2")
    with pytest.raises(RobotFileError, match="robot file nowhere.toml not found"):
        load_robot("nowhere.toml")


@pytest.mark.parametrize("profile", ["hardware", "nominal"])
def test_solo12s_plant_compiles_from_its_robot_file(profile):
    """The MuJoCo plant takes any robot file: Solo-12's 12 links (and 12 rotors on the hardware profile), in the
    file's joint order, at its home posture; gravity moves it when no torque holds it (it hangs on a stand)."""
    from vhfi.dynamics.plant import Plant
    from vhfi.dynamics.plant_model import PlantProfile

    solo = load_robot("solo12")
    plant = Plant(PlantProfile(profile), robot=solo)
    n_dof = 24 if profile == "hardware" else 12
    assert (plant.model.nq, plant.model.nu) == (n_dof, 12)
    np.testing.assert_array_equal(plant.q_link_rad, solo.home_rad)
    enc = np.zeros(12)
    plant.sense(enc)
    assert np.abs(enc - np.array(solo.home_rad)).max() < 1e-3  # the encoders read the home posture
    for _ in range(400):
        plant.step(np.zeros(12))
    assert 1e-4 < np.abs(plant.q_link_rad - np.array(solo.home_rad)).max() < 0.1
