"""A robot is a parameter: Solo-12 on six boards, in-process and in the lockstep fleet, and a robot file of
a user's own loads as a built-in one does (issue 14)."""

from __future__ import annotations

import pathlib
import tomllib

import numpy as np
import pytest

from vhfi.dynamics.controllers.base import finite_difference_jacobian
from vhfi.dynamics.controllers.factory import make_controller
from vhfi.dynamics.controllers.timing import random_states_near_home
from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.inprocess.executor import InProcessExecutor
from vhfi.dynamics.inprocess.experiment import run_one
from vhfi.dynamics.run_config import RunConfig

from .fleet_helpers import run_shipped_fleet

REPO = pathlib.Path(__file__).resolve().parents[1]
TWIN = REPO / "tests" / "robots" / "bolt_twin.toml"


def test_solo12_config_is_sized_and_parametrised_by_its_robot_file():
    cfg = RunConfig(robot="solo12", duration_s=0.1)
    fw = cfg.firmware_config()
    assert (cfg.n_joints, fw.n_joints, fw.n_state, fw.n_boards) == (12, 12, 24, 6)
    # Each board drives the two motors solo12.toml wires to it, as joint indices in its joint order.
    assert fw.joint_index == ((0, 3), (2, 1), (5, 4), (6, 9), (8, 7), (11, 10))
    # ODRI's Solo-12 figures: 8 A * 0.025 Nm/A * 9 = 1.8 Nm at the joint, SAFE damping 0.2 Nm.s/rad.
    assert fw.torque_limit_nm == pytest.approx(1.8)
    assert fw.safe_damping_nms_per_rad == 0.2
    bolt = RunConfig(duration_s=0.1).firmware_config()
    assert (bolt.n_joints, bolt.n_boards, bolt.torque_limit_nm, bolt.safe_damping_nms_per_rad) == (6, 3, 2.7, 0.3)
    # The ring is longer: its own delay (5 hops) stays under the stale-peer threshold.
    assert fw.peer_stale_ticks > fw.hop_ticks * (fw.n_boards - 1) == 5


def test_a_robot_config_refuses_what_does_not_fit_the_robot():
    with pytest.raises(ConfigError, match=r"missing \['HL_HAA'"):  # Bolt's map: Solo-12's hind legs on no board
        RunConfig.from_table({"robot": "solo12", "board_map": "FL_HAA,FR_HAA;FL_HFE,FL_KFE;FR_HFE,FR_KFE"}, 1.0)
    with pytest.raises(ConfigError, match="unknown joint 'XX_HAA'"):
        RunConfig.from_table({"board_map": "XX_HAA,FR_HAA;FL_HFE,FL_KFE;FR_HFE,FR_KFE"}, 1.0)
    with pytest.raises(ConfigError, match="drives Bolt only"):
        RunConfig(robot="solo12", controller="rl:" + str(REPO / "policies" / "circle"))
    with pytest.raises(ConfigError, match="unknown robot 'solo13'"):
        RunConfig(robot="solo13")


def test_the_id_controller_on_solo12_tracks_four_feet_with_an_exact_jacobian():
    cfg = RunConfig(robot="solo12", kp=1000.0, duration_s=0.1)
    controller = make_controller(cfg)
    assert [r.center_m for r in controller.references] != [controller.references[0].center_m] * 4
    assert controller.q_posture.shape == (12,)
    for i, x in enumerate(random_states_near_home(5, seed=3, q_home_rad=np.array(cfg.robot_file.home_rad))):
        tau, A = controller.evaluate(0.1 * i, x)
        assert tau.shape == (12,) and A.shape == (12, 24)
        A_fd = finite_difference_jacobian(controller, 0.1 * i, x)
        assert np.allclose(A, A_fd, rtol=1e-5, atol=1e-4), np.abs(A - A_fd).max()
        # Four decoupled legs on a fixed base: a leg's torque depends on its own three joints' q and v only.
        for leg in range(4):
            rows, own = slice(3 * leg, 3 * leg + 3), [3 * leg + k for k in range(3)]
            others = [c for c in range(24) if c % 12 not in own]
            assert np.allclose(A[rows][:, others], 0.0, atol=1e-9), leg


def test_solo12_shows_the_papers_effect_at_high_gain():
    """Kp 5000: a held law latches SAFE or shakes within half a second, the interpolated one tracks smoothly."""
    base = RunConfig(robot="solo12", kp=5000.0, duration_s=0.5)
    zoh, interp = (run_one(base.replace(mode=m)).record for m in ("zoh", "interp"))
    assert zoh["aborted"] or zoh["vibration"] > 0.05, zoh
    assert not interp["aborted"] and interp["vibration"] < 0.01, interp
    assert interp["robot"] == "solo12"


def test_a_users_robot_file_runs_as_the_built_in_one():
    """Bolt's numbers under another name, from a path: the same bits as Bolt itself."""
    twin = InProcessExecutor(RunConfig(robot=str(TWIN), kp=1000.0, duration_s=0.3)).run()
    bolt = InProcessExecutor(RunConfig(kp=1000.0, duration_s=0.3)).run()
    assert not bolt.aborted
    assert twin.sha256() == bolt.sha256()


def test_the_lockstep_solo12_fleet_equals_its_in_process_run(tmp_path):
    duration_s = 0.2
    summary, shipped = run_shipped_fleet(tmp_path, "solo12-id", [("duration_s = 2.0", f"duration_s = {duration_s}")])
    spec = tomllib.loads(shipped)
    assert sorted(n["args"]["board_id"] for n in spec["node"] if n["kind"] == "board") == list(range(6))
    assert summary["completed"], summary["events"]
    cfg = RunConfig(robot="solo12", kp=1000.0, mode="interp", kd_rule="paper", latency_ticks=40,
                    duration_s=duration_s)  # fmt: skip
    assert summary["trajectory_sha256"] == InProcessExecutor(cfg).run().sha256()
    assert len(summary["boards"]) == 6, summary["boards"]


def test_a_fleet_names_its_robot_once_and_gives_it_a_board_node_per_board(tmp_path):
    from vhfi.nodes.fleet.errors import FleetRunError
    from vhfi.nodes.fleet.preflight import preflight
    from vhfi.nodes.fleet.spec import FleetSpecError, load_fleet

    shipped = (REPO / "deploy" / "bolt-id.toml").read_text()
    # A robot file next to the fleet file, named by a relative path: the namespace is the file's name.
    (tmp_path / "robots").mkdir()
    (tmp_path / "robots" / "twin.toml").write_text(TWIN.read_text())
    own = tmp_path / "own.toml"
    own.write_text(shipped.replace('robot = "bolt"', 'robot = "robots/twin.toml"'))
    spec = load_fleet(own)
    assert spec.robot == "bolt-twin"
    assert spec.run["robot"] == str((tmp_path / "robots" / "twin.toml").resolve())
    preflight(spec, None, None, quiet=True)
    # The robot in [run] as well: refused, once is enough.
    twice = tmp_path / "twice.toml"
    twice.write_text(shipped.replace("[run]", '[run]\nrobot = "bolt"'))
    with pytest.raises(FleetSpecError, match="set once, by \\[fleet\\] robot"):
        load_fleet(twice)
    missing = tmp_path / "missing.toml"
    missing.write_text(shipped.replace('robot = "bolt"', 'robot = "robots/none.toml"'))
    with pytest.raises(FleetSpecError, match="field 'robot'.*not found"):
        load_fleet(missing)
    # Bolt's three board nodes for Solo-12's six boards: refused before anything starts.
    short = tmp_path / "short.toml"
    short.write_text(shipped.replace('robot = "bolt"', 'robot = "solo12"'))
    with pytest.raises(FleetRunError, match="3 board nodes, but robot solo12's board map has 6 boards"):
        preflight(load_fleet(short), None, None, quiet=True)


def test_the_monitor_view_assembles_a_six_board_state():
    from vhfi.dynamics.robot import robot_of
    from vhfi.nodes.monitor.view import FleetView

    robot = robot_of("solo12")
    view = FleetView(robot=robot)
    fw = RunConfig(robot="solo12", duration_s=0.1).firmware_config()
    for b, joints in enumerate(fw.joint_index):
        assert view.newest_full is None
        view._board_state({"board_id": b, "tick": 40, "joint_index": list(joints), "mode": "ARMED", "safe_reason": "",
                           "law_seq": 1, "tau_nm": [0.0, 0.0], "q_rad": [float(j) for j in joints],
                           "v_rad_s": [10.0 + j for j in joints]})  # fmt: skip
    tick, x = view.newest_full
    assert tick == 40 and np.array_equal(x, np.concatenate([np.arange(12.0), 10.0 + np.arange(12.0)]))


def test_the_stale_peer_threshold_grows_with_a_long_ring_unless_set():
    # Bolt's and Solo-12's rings at one tick per hop: 40 ticks of silence (1 ms), far above their 2 and 5.
    assert RunConfig(duration_s=0.1).firmware_config().peer_stale_ticks == 40
    assert RunConfig(robot="solo12", duration_s=0.1).firmware_config().peer_stale_ticks == 40
    # Six boards at 10 ticks per hop: the ring's own delay is 50 ticks, so the default doubles it.
    assert RunConfig(robot="solo12", hop_ticks=10, duration_s=0.1).firmware_config().peer_stale_ticks == 100
    # Set explicitly, it is checked against that delay as before.
    with pytest.raises(ConfigError, match=r"peer_stale_ticks=40 must exceed .* = 50"):
        RunConfig.from_table({"robot": "solo12", "hop_ticks": 10, "safety": {"peer_stale_s": 0.001}}, 0.1)


def test_a_users_robot_file_with_other_numbers_reaches_the_run(tmp_path):
    """A twin with stiffer belts and a lower current limit: its profile, its torque limit, other bits."""
    text = TWIN.read_text()
    for old, new in (("value = 150.0", "value = 300.0"), ("value = 12.0", "value = 10.0"), ("value = 30.0", "value = 20.0")):
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "stiff.toml"
    path.write_text(text)
    cfg = RunConfig(robot=str(path), kp=1000.0, duration_s=0.3)
    assert cfg.profile.transmission.belt_stiffness_nm_per_rad == 300.0
    assert cfg.firmware_config().torque_limit_nm == pytest.approx(10.0 * 0.025 * 9.0)
    assert cfg.firmware_config().joint_velocity_limit_rad_s == 20.0
    assert cfg.replace(robot="bolt").firmware_config().joint_velocity_limit_rad_s == 30.0
    bolt = RunConfig(kp=1000.0, duration_s=0.3)
    assert InProcessExecutor(cfg).run().sha256() != InProcessExecutor(bolt).run().sha256()


def test_a_robot_path_is_one_spelling_and_replace_takes_the_new_robots_defaults(tmp_path, monkeypatch):
    monkeypatch.chdir(TWIN.parent)
    relative = RunConfig(robot="bolt_twin.toml", duration_s=0.1)
    assert relative.robot == str(TWIN) == RunConfig(robot=TWIN, duration_s=0.1).robot  # absolute; PathLike too
    assert relative == RunConfig(robot=str(TWIN), duration_s=0.1)
    solo = RunConfig(duration_s=0.1).replace(robot="solo12")
    assert solo == RunConfig(robot="solo12", duration_s=0.1)  # Solo-12's profile, damping and map, not Bolt's
    assert solo.firmware_config().torque_limit_nm == pytest.approx(1.8)
    # What was set explicitly stays: here the SAFE damping.
    kept = RunConfig.from_table({"safety": {"safe_damping_nms_per_rad": 0.5}}, 0.1).replace(robot="solo12")
    assert kept.safety.safe_damping_nms_per_rad == 0.5
    with pytest.raises(ConfigError, match="safety must be a SafetyParams"):
        RunConfig(safety={"law_timeout_s": 0.01})


def test_a_monitor_that_cannot_read_the_robot_sizes_its_view_from_the_boards():
    from vhfi.nodes.monitor.view import FleetView

    view = FleetView(robot=None)
    joint_index = RunConfig(robot="solo12", duration_s=0.1).firmware_config().joint_index
    for b, joints in enumerate(joint_index):
        view._board_state({"board_id": b, "tick": 40, "joint_index": list(joints), "mode": "ARMED", "safe_reason": "",
                           "law_seq": 1, "tau_nm": [0.5, -0.5], "q_rad": [0.0, 0.0], "v_rad_s": [0.0, 0.0]})  # fmt: skip
    view._board_state({"board_id": 0, "tick": 80, "joint_index": [0, 3], "mode": "ARMED", "safe_reason": "",
                       "law_seq": 2, "tau_nm": [0.5, -0.5], "q_rad": [0.0, 0.0], "v_rad_s": [0.0, 0.0]})  # fmt: skip
    view.sample_for_display()
    assert (view.n_joints, view.n_boards) == (12, 6)
    assert sorted(view.torque_history) == list(range(12)) and view.joint_name(11) == "joint 11"
