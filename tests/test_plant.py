"""The plant against DESIGN.md: encoder quantization, the profile parameters in the compiled MjModel,
and the law watchdog in virtual time through the fused loop (plant + boards, in-process).
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from vhfi.boards.bank import BoardBank
from vhfi.dynamics.inprocess.fused import FusedLoop
from vhfi.dynamics.parameters import ActuatorParams
from vhfi.dynamics.plant import Plant
from vhfi.dynamics.plant_model import PlantProfile, build_model
from vhfi.dynamics.robot import JOINT_NAMES, N_JOINTS, Q_HOME_RAD
from vhfi.dynamics.run_config import RunConfig

HARDWARE = PlantProfile(name="hardware")
NOMINAL = PlantProfile(name="nominal")
# DESIGN.md, "Plant fidelity", written out here rather than read from parameters.py.
DECLARED = {
    "rotor_armature_kgm2": 4.5e-6 * 9**2,
    "torque_limit_nm": 12 * 0.025 * 9,
    "encoder_quantum_rad": 2 * math.pi / (20_000 * 9),
}


def _id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, kind, name)
    assert i >= 0, f"no {kind.name} named {name!r} in the compiled model"
    return i


def rotor_dof(model: mujoco.MjModel, joint: str) -> int:
    return model.jnt_dofadr[_id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{joint}_rotor")]


def link_dof(model: mujoco.MjModel, joint: str) -> int:
    return model.jnt_dofadr[_id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)]


def belt(model: mujoco.MjModel, joint: str) -> int:
    return _id(model, mujoco.mjtObj.mjOBJ_TENDON, f"{joint}_belt")


def motor(model: mujoco.MjModel, joint: str) -> int:
    return _id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{joint}_motor")


# -- encoder quantization -----------------------------------------------------------
def test_encoder_reads_the_rotor_in_whole_counts_below_the_true_angle():
    plant = Plant(HARDWARE)
    quantum = plant.encoder_res_rad
    assert quantum == pytest.approx(DECLARED["encoder_quantum_rad"], rel=1e-15)
    rng = np.random.default_rng(11)
    n = rng.integers(-40_000, 40_000, N_JOINTS).astype(float)
    # rotor angle [rad, joint side] -> the count it must read (floor), or None: only the bounds apply
    cases = {
        "random": (rng.uniform(-3.0, 3.0, N_JOINTS), None),
        # (n * quantum itself is not a case: in floating point it may land a hair below count n.)
        "just_above": ((n + 1e-6) * quantum, n),
        "half_way": ((n + 0.5) * quantum, n),
        "just_below_the_next": ((n + 1 - 1e-6) * quantum, n),
    }
    enc_rad = np.zeros(N_JOINTS)
    for name, (theta_rad, expected_counts) in cases.items():
        plant.qpos[N_JOINTS:] = theta_rad  # rotor (motor side, joint units)
        plant.qpos[:N_JOINTS] = theta_rad + 0.3  # a stretched belt: the link is elsewhere
        plant.sense(enc_rad)
        counts = np.round(enc_rad / quantum)
        np.testing.assert_array_equal(enc_rad, counts * quantum, err_msg=name)  # a whole number of counts
        # floor convention: never above the true angle, less than one count below it.
        err_rad = theta_rad - enc_rad
        assert np.all(err_rad >= -1e-12 * quantum) and np.all(err_rad < quantum * (1 + 1e-9)), (name, err_rad / quantum)
        if expected_counts is not None:
            np.testing.assert_array_equal(counts, expected_counts, err_msg=name)


def test_encoder_quantum_follows_counts_and_gear():
    actuator = ActuatorParams(encoder_counts_per_motor_turn=4096, gear_ratio=6.0)
    plant = Plant(dataclasses.replace(HARDWARE, actuator=actuator))
    quantum = 2 * math.pi / (4096 * 6.0)
    assert plant.encoder_res_rad == pytest.approx(quantum, rel=1e-15)
    plant.qpos[N_JOINTS:] = 1000.4 * quantum
    enc_rad = np.zeros(N_JOINTS)
    plant.sense(enc_rad)
    np.testing.assert_allclose(enc_rad, 1000 * quantum, rtol=1e-12)


def test_nominal_encoders_read_the_link_unquantized():
    plant = Plant(NOMINAL)
    q_rad = np.random.default_rng(3).uniform(-2, 2, N_JOINTS)
    plant.qpos[:] = q_rad
    enc_rad = np.zeros(N_JOINTS)
    plant.sense(enc_rad)
    np.testing.assert_array_equal(enc_rad, q_rad)


@pytest.mark.parametrize("velocity_filter", ["diff", "lpf"])
def test_boards_see_quantized_angles_and_build_velocity_from_them(velocity_filter):
    """In the fused loop every sampled angle is a whole count of the true rotor angle, and v is the
    firmware's filter applied to those samples (not to the true angle)."""
    cfg = RunConfig(duration_s=1.0, velocity_filter=velocity_filter)
    fw = cfg.firmware_config()
    plant = Plant(cfg.profile)
    bank = BoardBank(fw)
    loop = FusedLoop(plant, bank, use_compiled=False)  # Python steps: the samples can be read tick by tick
    quantum = plant.encoder_res_rad
    n_ticks = 400
    theta_rad = np.empty((n_ticks, N_JOINTS))
    q_seen = np.empty((n_ticks, N_JOINTS))
    v_seen = np.empty((n_ticks, N_JOINTS))
    mem = bank.mem
    for k in range(n_ticks):
        theta_rad[k] = plant.qpos[N_JOINTS:]  # what the encoders sample at tick k
        loop.step_python(k, 1)
        for b in range(fw.n_boards):
            for r, j in enumerate(fw.joint_index[b]):
                q_seen[k, j] = mem.known_x[b, j]
                v_seen[k, j] = mem.v_est_rad_s[b, r]
    # Idle boards damp a robot hanging under gravity: every joint crosses counts, the knees many.
    travel_counts = np.ptp(q_seen, axis=0) / quantum
    assert travel_counts.min() >= 2 and travel_counts.max() > 20, travel_counts
    np.testing.assert_array_equal(q_seen, np.round(q_seen / quantum) * quantum)
    err = theta_rad - q_seen
    assert np.all(err >= -1e-12 * quantum) and np.all(err < quantum * (1 + 1e-9))
    diff_rad_s = np.vstack([np.zeros(N_JOINTS), np.diff(q_seen, axis=0)]) * fw.tick_hz
    v_expected = np.zeros(N_JOINTS)
    for k in range(n_ticks):
        v_expected = v_expected + fw.velocity_alpha * (diff_rad_s[k] - v_expected)
        np.testing.assert_allclose(v_seen[k], v_expected, rtol=1e-12, atol=1e-12)
    if velocity_filter == "diff":
        # A raw difference of whole counts: a whole number of counts per tick.
        steps = v_seen / (quantum * fw.tick_hz)
        np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)


# -- profile parameters in the compiled model ------------------------------------------
def test_hardware_model_holds_the_declared_parameters():
    p = HARDWARE
    a, t, f = p.actuator, p.transmission, p.friction
    assert a.reflected_inertia_kgm2 == pytest.approx(DECLARED["rotor_armature_kgm2"], rel=1e-15)
    assert a.torque_limit_nm == pytest.approx(DECLARED["torque_limit_nm"], rel=1e-15)
    m = build_model(p)
    assert (m.nq, m.nv, m.nu, m.ntendon) == (2 * N_JOINTS, 2 * N_JOINTS, N_JOINTS, N_JOINTS)
    for name in JOINT_NAMES:
        rd, ld = rotor_dof(m, name), link_dof(m, name)
        assert m.dof_armature[rd] == pytest.approx(a.rotor_inertia_kgm2 * a.gear_ratio**2, rel=1e-12)
        assert (m.dof_frictionloss[rd], m.dof_damping[rd]) == (f.coulomb_nm, f.viscous_nms_per_rad)
        # Friction sits on the rotor only, and the link carries no rotor inertia of its own.
        assert (m.dof_armature[ld], m.dof_frictionloss[ld], m.dof_damping[ld]) == (0.0, 0.0, 0.0)
        tb = belt(m, name)
        assert (m.tendon_stiffness[tb], m.tendon_damping[tb]) == (t.belt_stiffness_nm_per_rad, t.belt_damping_nms_per_rad)
        np.testing.assert_array_equal(m.tendon_lengthspring[tb], [0.0, 0.0])  # rest: rotor aligned with link
        wraps = range(m.tendon_adr[tb], m.tendon_adr[tb] + m.tendon_num[tb])
        joints_coef = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, m.wrap_objid[w]): m.wrap_prm[w] for w in wraps}
        assert joints_coef == {f"{name}_rotor": 1.0, name: -1.0}  # spring on (rotor - link)
        u = motor(m, name)
        assert m.actuator_trnid[u, 0] == _id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{name}_rotor")  # drives the rotor
        assert m.actuator_forcelimited[u] == 1
        np.testing.assert_array_equal(m.actuator_forcerange[u], [-a.torque_limit_nm, a.torque_limit_nm])


def test_nominal_model_is_rigid_bodies_only():
    m = build_model(NOMINAL)
    assert (m.nq, m.nv, m.nu, m.ntendon) == (N_JOINTS, N_JOINTS, N_JOINTS, 0)
    for name in JOINT_NAMES:
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{name}_rotor") == -1
        ld = link_dof(m, name)
        assert (m.dof_armature[ld], m.dof_frictionloss[ld], m.dof_damping[ld]) == (0.0, 0.0, 0.0)
        u = motor(m, name)
        assert m.actuator_trnid[u, 0] == _id(m, mujoco.mjtObj.mjOBJ_JOINT, name)  # motors on the links
        assert m.actuator_forcelimited[u] == 0


# (field to change, its new value, how to read it back from the model for one joint)
CHANGES = {
    "rotor_inertia": ("actuator", {"rotor_inertia_kgm2": 9e-6}, lambda m, j: m.dof_armature[rotor_dof(m, j)],
                      9e-6 * 81),
    "gear_ratio": ("actuator", {"gear_ratio": 6.0}, lambda m, j: m.dof_armature[rotor_dof(m, j)], 4.5e-6 * 36),
    "current_limit": ("actuator", {"current_limit_a": 8.0}, lambda m, j: m.actuator_forcerange[motor(m, j), 1],
                      8.0 * 0.025 * 9),
    "kt": ("actuator", {"kt_nm_per_a": 0.05}, lambda m, j: m.actuator_forcerange[motor(m, j), 0], -12 * 0.05 * 9),
    "belt_stiffness": ("transmission", {"belt_stiffness_nm_per_rad": 420.0},
                       lambda m, j: m.tendon_stiffness[belt(m, j)], 420.0),
    "belt_damping": ("transmission", {"belt_damping_nms_per_rad": 0.07}, lambda m, j: m.tendon_damping[belt(m, j)],
                     0.07),
    "coulomb": ("friction", {"coulomb_nm": 0.05}, lambda m, j: m.dof_frictionloss[rotor_dof(m, j)], 0.05),
    "viscous": ("friction", {"viscous_nms_per_rad": 0.011}, lambda m, j: m.dof_damping[rotor_dof(m, j)], 0.011),
}


@pytest.mark.parametrize("change", sorted(CHANGES))
def test_a_changed_parameter_reaches_the_compiled_model(change):
    group, fields, read_back, expected = CHANGES[change]
    changed = dataclasses.replace(HARDWARE, **{group: dataclasses.replace(getattr(HARDWARE, group), **fields)})
    m_default, m_changed = build_model(HARDWARE), build_model(changed)
    for name in JOINT_NAMES:
        assert read_back(m_changed, name) == pytest.approx(expected, rel=1e-12)
        assert read_back(m_default, name) != pytest.approx(expected, rel=1e-6)


def test_the_boards_clamp_at_the_plants_torque_limit():
    """One source: the firmware's current limit is the hardware actuator's force range."""
    actuator = ActuatorParams(current_limit_a=8.0)
    cfg = RunConfig(duration_s=1.0, profile=dataclasses.replace(HARDWARE, actuator=actuator))
    m = build_model(cfg.profile)
    assert cfg.firmware_config().torque_limit_nm == m.actuator_forcerange[motor(m, JOINT_NAMES[0]), 1] == 8 * 0.225


# -- the law watchdog in virtual time ---------------------------------------------------
KP_NM_PER_RAD, KD_NMS_PER_RAD = 5.0, 0.1


def _hold_home_law(fw, b: int) -> tuple[np.ndarray, np.ndarray]:
    """A joint PD around the home posture on board b's own joints: A_rows, b_nm."""
    A = np.zeros((2, fw.n_state))
    b_nm = np.zeros(2)
    for r, j in enumerate(fw.joint_index[b]):
        A[r, j] = -KP_NM_PER_RAD
        A[r, N_JOINTS + j] = -KD_NMS_PER_RAD
        b_nm[r] = KP_NM_PER_RAD * Q_HOME_RAD[j]
    return A, b_nm


@pytest.mark.parametrize("decimation", [1, 8])
@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "python"])
def test_law_timeout_latches_safe_at_the_tick_the_config_gives(decimation, compiled):
    """Laws arrive every controller period, L ticks after their state; the last one applies at a_last.
    The watchdog must latch SAFE 'law_timeout' at a_last + law_timeout_ticks + 1, whatever D."""
    cfg = RunConfig(duration_s=1.0, decimation=decimation)
    fw = cfg.firmware_config()
    period, L, T = cfg.controller_period_ticks, cfg.latency_ticks, fw.law_timeout_ticks
    assert (period, L, T) == (80, 40, 200)  # 500 Hz, 1 ms, 5 ms
    n_laws = 4
    apply_ticks = [n * period + L for n in range(n_laws)]  # 40, 120, 200, 280
    safe_tick = apply_ticks[-1] + T + 1  # 481
    assert safe_tick % decimation != 0 or decimation == 1  # off the D = 8 grid: SAFE does not wait for it
    plant = Plant(cfg.profile)
    bank = BoardBank(fw)
    loop = FusedLoop(plant, bank, use_compiled=compiled)
    if compiled:
        assert loop.compiled
    for b in range(fw.n_boards):
        bank.request_arm(b, at_tick=apply_ticks[0])
    chunk = fw.publish_every_ticks
    k = 0
    while k < safe_tick:
        # Lockstep delivery: a law reaches the pending buffer before the chunk holding its apply tick.
        for seq, a in enumerate(apply_ticks):
            if k <= a < k + chunk:
                for b in range(fw.n_boards):
                    assert bank.install_law(b, *_hold_home_law(fw, b), apply_tick=a, seq=seq, state_tick=a - L)
        n = min(chunk, safe_tick - k)
        loop.run(k, n)
        k += n
    assert k == safe_tick  # ticks 0 .. safe_tick - 1 have run
    for b in range(fw.n_boards):
        st = bank.status(b)
        assert (st.mode, st.laws_applied, st.law_seq, st.last_tick) == ("armed", n_laws, n_laws - 1, safe_tick - 1)
    tau_law_nm = bank.mem.tau_cmd_nm.copy()
    loop.run(safe_tick, 1)
    kd = fw.safe_damping_nms_per_rad
    for b in range(fw.n_boards):
        st = bank.status(b)
        assert (st.mode, st.safe_reason, st.safe_tick, st.safe_latches) == ("safe", "law_timeout", safe_tick, 1)
        # The safe law acts at the latch tick itself, even between two D-grid evaluations.
        np.testing.assert_allclose(bank.mem.tau_cmd_nm[b], -kd * bank.mem.v_est_rad_s[b], rtol=1e-12, atol=1e-15)
        assert not np.allclose(bank.mem.tau_cmd_nm[b], tau_law_nm[b])
    loop.run(safe_tick + 1, 400)
    assert [bank.status(b).safe_tick for b in range(fw.n_boards)] == [safe_tick] * fw.n_boards
    assert all(bank.status(b).safe_latches == 1 for b in range(fw.n_boards))
