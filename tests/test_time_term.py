"""The law's time term: τ = A x + b + ḃ (t − t_k), with ḃ = ∂τ/∂t from the controller (RunConfig.time_term).

From the controller's ∂τ/∂t, through the linearizer, the wire and the firmware, to the lag it removes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from vhfi.boards.bank import BoardBank
from vhfi.boards.config import TICK_S
from vhfi.boards.limits import LIMIT_APPLY_TICK, LIMIT_NON_FINITE, LIMIT_SHAPE
from vhfi.dynamics.controllers.factory import make_controller
from vhfi.dynamics.controllers.inverse_dynamics import InverseDynamicsController
from vhfi.dynamics.disturbance import PushParams
from vhfi.dynamics.controllers.jacobian import (SOURCE_CONTROLLER, SOURCE_FINITE_DIFFERENCES, torque_rate,
                                                torque_rate_source, with_jacobian)  # fmt: skip
from vhfi.dynamics.inprocess.executor import InProcessExecutor
from vhfi.dynamics.inprocess.experiment import run_one
from vhfi.dynamics.linearizer import LinearizationRejected, Linearizer, feedback_law
from vhfi.dynamics.reference import CircleReference
from vhfi.dynamics.robot import BOLT
from vhfi.dynamics.run_config import RunConfig
from vhfi.schema.codec import decode, encode
from vhfi.schema.errors import DecodeError
from vhfi.schema.messages import FeedbackLaw, Linearization

from .fleet_helpers import FleetRun, write_fleet

N = BOLT.n_joints


def state(offset: float = 0.02) -> np.ndarray:
    return np.concatenate([np.array(BOLT.home_rad) + offset, np.full(N, 0.1)])


def central_in_t(controller, t_s: float, x: np.ndarray, step_s: float = 1e-5) -> np.ndarray:
    return (controller.torque(t_s + step_s, x) - controller.torque(t_s - step_s, x)) / (2 * step_s)


@pytest.mark.parametrize("robot", ["bolt", "solo12"])
def test_the_id_controllers_exact_torque_rate_is_the_derivative_of_its_torque_in_time(robot):
    controller = make_controller(RunConfig(robot=robot, kp=1000.0))
    n = controller.robot.n_joints
    x = np.concatenate([np.array(controller.robot.home_rad) + 0.02, np.full(n, 0.1)])
    for t_s in (0.13, 0.71):
        exact = controller.torque_rate(t_s, x)
        assert np.max(np.abs(exact)) > 0.1  # the reference moves: τ does too
        np.testing.assert_allclose(exact, central_in_t(controller, t_s, x), atol=1e-6)
    assert torque_rate_source(controller) == SOURCE_CONTROLLER


def test_a_still_reference_gives_no_torque_rate():
    controller = InverseDynamicsController(kp=1000.0, reference=CircleReference.through_home_foot(frequency_hz=0.0))
    assert np.array_equal(controller.torque_rate(0.3, state()), np.zeros(N))


def test_a_torque_only_controller_gets_its_torque_rate_by_central_differences_in_time():
    class Swinging:
        name, rate_hz = "swinging", 500.0

        def torque(self, t_s, x):
            return np.sin(3.0 * t_s) * np.ones(N) + 0.0 * x[:N]

    controller = with_jacobian(Swinging())
    assert torque_rate_source(controller) == SOURCE_FINITE_DIFFERENCES
    np.testing.assert_allclose(torque_rate(controller, 0.4, state()), 3.0 * math.cos(1.2) * np.ones(N), rtol=1e-8)


def test_the_linearizer_puts_the_torque_rate_in_each_boards_rows_in_any_mode():
    joint_index = RunConfig().firmware_config().joint_index
    tau_dot = np.arange(1.0, N + 1)
    x, tau, A = state(), np.ones(N), np.ones((N, 2 * N))
    for mode in ("interp", "zoh", "diag", "local"):
        laws = Linearizer(joint_index, mode, time_term=True).build(x, tau, A, 80, tau_dot)
        for law, rows in zip(laws, joint_index):
            assert np.array_equal(law.b_dot_nm_s, tau_dot[list(rows)])
            assert feedback_law(law, sender="linearizer", seq=1).b_dot_nm_s is not None
    plain = Linearizer(joint_index, "interp").build(x, tau, A, 80, tau_dot)  # off: ḃ is not sent, even if given
    assert all(law.b_dot_nm_s is None for law in plain)
    lin = Linearizer(joint_index, "interp", time_term=True)
    with pytest.raises(LinearizationRejected, match="no dtau/dt"):
        lin.build(x, tau, A, 80)
    assert lin.rejected == 1


def law_message(**changes) -> FeedbackLaw:
    fields = dict(sender="linearizer", seq=1, tick=80, board_id=0, A_rows=np.zeros((2, 2 * N)), b_nm=np.ones(2),
                  apply_tick=120, state_tick=80, mode="zoh")  # fmt: skip
    return FeedbackLaw(**{**fields, **changes})


def test_the_wire_carries_the_time_term_only_when_there_is_one():
    plain, timed = law_message(), law_message(b_dot_nm_s=[0.5, -0.25])
    assert b"b_dot_nm_s" not in encode(plain)  # a law without the term keeps its bytes
    assert decode(encode(plain)).b_dot_nm_s is None
    assert decode(encode(timed)) == timed and np.array_equal(decode(encode(timed)).b_dot_nm_s, [0.5, -0.25])
    lin = Linearization(sender="controller", seq=1, tick=80, state_tick=80, x=state(), tau_nm=np.ones(N),
                        A=np.zeros((N, 2 * N)), controller="id", compute_us=1.0, tau_dot_nm_s=np.ones(N))  # fmt: skip
    assert np.array_equal(decode(encode(lin)).tau_dot_nm_s, np.ones(N))


@pytest.mark.parametrize("bad, match", [
    (dict(b_dot_nm_s=[math.nan, 0.0]), "finite"),
    (dict(b_dot_nm_s=[1.0, 2.0, 3.0]), "b_dot_nm_s"),
    (dict(b_dot_nm_s=[1.0, 2.0], mode="withheld", b_nm=np.zeros(2)), "withheld"),
])  # fmt: skip
def test_a_bad_time_term_is_refused_with_its_field_named(bad, match):
    with pytest.raises(DecodeError, match=match):
        law_message(**bad)


def test_the_firmware_refuses_a_bad_time_term_and_counts_it():
    bank = BoardBank(RunConfig().firmware_config())
    A, b = np.zeros((2, 2 * N)), np.zeros(2)
    assert not bank.install_law(0, A, b, 120, 1, 80, b_dot_nm_s=[math.inf, 0.0])
    assert not bank.install_law(0, A, b, 120, 2, 80, b_dot_nm_s=[1.0])
    assert not bank.install_law(0, A, b, 120, 3, -1, b_dot_nm_s=[1.0, 0.0])  # no state tick to count t - t_k from
    assert bank.status(0).rejected == {LIMIT_NON_FINITE: 1, LIMIT_SHAPE: 1, LIMIT_APPLY_TICK: 1}
    assert bank.status(0).law_seq == -1  # nothing was applied


def test_the_firmware_applies_b_plus_b_dot_times_the_time_since_the_state_tick():
    cfg = RunConfig(profile="nominal")
    bank = BoardBank(cfg.firmware_config())
    enc, tau = np.array(BOLT.home_rad), np.zeros(N)
    state_tick, apply_tick = 80, 120
    b_dot = np.array([100.0, -40.0])  # [Nm/s]: 2.5 mNm and -1 mNm per tick
    for board in range(3):
        bank.request_arm(board, at_tick=apply_tick)
        assert bank.install_law(board, np.zeros((2, 2 * N)), np.array([0.1, 0.2]), apply_tick, 1, state_tick,
                                b_dot_nm_s=b_dot)  # fmt: skip
    for k in range(apply_tick + 5):
        bank.tick(k, enc, tau)
    since_s = (apply_tick + 4 - state_tick) * TICK_S
    np.testing.assert_allclose(bank.torque_nm(0), [0.1 + 100.0 * since_s, 0.2 - 40.0 * since_s], rtol=1e-12)


def test_the_time_term_removes_the_lag_of_the_frozen_reference():
    """On the rigid plant, interp tracks late by the foot speed x (L + T/2): between evaluations its law pulls
    the state back to x_k while the reference moves on. With ḃ the lag is gone."""
    base = RunConfig(kp=1000.0, profile="nominal", duration_s=1.5, settle_s=0.5)
    interp = run_one(base).record
    timed = run_one(base.replace(time_term=True)).record
    foot_speed_m_s = 2 * math.pi * base.radius_m * base.frequency_hz
    lag_s = base.latency_ticks * TICK_S + 0.5 / base.controller_rate_hz
    predicted_mm = foot_speed_m_s * lag_s * 1e3
    assert interp["pos_err_mm"]["p50"] == pytest.approx(predicted_mm, rel=0.1)
    assert timed["pos_err_mm"]["p50"] < 0.1 * predicted_mm
    assert timed["time_term"] and timed["torque_rate_source"] == SOURCE_CONTROLLER
    assert not interp["time_term"] and "torque_rate_source" not in interp


def test_the_lockstep_fleet_with_the_time_term_and_a_push_equals_the_in_process_run(tmp_path):
    """One fleet for two features that touch both executors: the time term (controller, wire, boards) and a push
    (set by the plant between the same 1 ms chunks in both)."""
    push = "push = { fx_n = 5.0, start_s = 0.1, duration_s = 0.01 }"
    run = FleetRun(write_fleet(tmp_path, duration=0.3, run_extra=f"time_term = true\n{push}"), tmp_path / "run")
    try:
        summary = run.wait(timeout_s=600)
        assert run.leftovers == [], run.leftovers
        assert summary["completed"], summary["events"]
        assert run.result("controller")["torque_rate_source"] == SOURCE_CONTROLLER
    finally:
        run.close()
    cfg = RunConfig(kp=1000.0, mode="interp", duration_s=0.3, time_term=True,
                    push=PushParams(fx_n=5.0, start_s=0.1, duration_s=0.01))  # fmt: skip
    assert summary["trajectory_sha256"] == InProcessExecutor(cfg).run().sha256()
    others = {InProcessExecutor(cfg.replace(**change)).run().sha256()
              for change in ({"time_term": False}, {"push": PushParams()})}  # fmt: skip
    assert summary["trajectory_sha256"] not in others and len(others) == 2  # each of the two changes the bits
