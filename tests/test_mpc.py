"""The MPC controller: crocoddyl against this Pinocchio, the Riccati law's sign, its modes, bad input, a failed
solve, and its fleet."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from vhfi.dynamics.controllers.factory import make_controller
from vhfi.dynamics.controllers.jacobian import check_rate_budget
from vhfi.dynamics.controllers.mpc import MpcController, SOURCE_RICCATI
from vhfi.dynamics.errors import ConfigError, ControllerStepFailed
from vhfi.dynamics.inprocess.executor import InProcessExecutor
from vhfi.dynamics.linearizer import Linearizer
from vhfi.dynamics.mpc_params import MpcParams
from vhfi.dynamics.run_config import RunConfig
from vhfi.dynamics.run_options import mpc_from

from .fleet_helpers import run_shipped_fleet

RATE_HZ = 100.0


def home_state(cfg: RunConfig) -> np.ndarray:
    return np.concatenate([cfg.robot_file.home_rad, np.zeros(cfg.n_joints)])


def test_crocoddyl_solves_a_frame_translation_problem_against_this_pinocchio():
    # libcrocoddyl follows the ABI of the libpinocchio it was built against: with pin 4.1 and crocoddyl 3.2.1 the
    # calc of a frame-translation residual crashed the process. A child process, so that a crash fails this test.
    script = textwrap.dedent("""
        import numpy as np, pinocchio as pin, crocoddyl
        from vhfi.dynamics.robot import pinocchio_model
        model = pinocchio_model()
        state = crocoddyl.StateMultibody(model)
        actuation = crocoddyl.ActuationModelFull(state)
        costs = crocoddyl.CostModelSum(state, actuation.nu)
        frame = crocoddyl.ResidualModelFrameTranslation(state, model.getFrameId("FR_FOOT"), np.zeros(3), actuation.nu)
        costs.addCost("foot", crocoddyl.CostModelResidual(state, frame), 1.0)
        costs.addCost("u", crocoddyl.CostModelResidual(state, crocoddyl.ResidualModelControl(state, actuation.nu)), 1e-3)
        dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, costs)
        node = crocoddyl.IntegratedActionModelEuler(dam, 0.01)
        problem = crocoddyl.ShootingProblem(np.zeros(12), [node] * 10, node)
        solver = crocoddyl.SolverFDDP(problem)
        solver.solve([], [], 20)
        print(solver.cost, np.array(solver.K[0]).shape)
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, f"crocoddyl crashed or failed (exit {done.returncode}): {done.stderr[-2000:]}"
    cost, shape = done.stdout.split(maxsplit=1)
    assert np.isfinite(float(cost)) and shape.strip() == "(6, 12)"


def test_the_riccati_law_has_crocoddyls_sign_checked_against_perturbed_converged_solves():
    cfg = RunConfig(controller="mpc", mode="riccati", controller_rate_hz=RATE_HZ, duration_s=1.0,
                    mpc=MpcParams(iterations=60))  # fmt: skip
    mpc = make_controller(cfg)
    x = home_state(cfg) + np.r_[0.02, -0.03, 0.05, 0.04, -0.02, 0.03, 0.1, -0.2, 0.1, 0.3, 0.0, -0.1]
    tau, A = mpc.evaluate(0.1, x)
    A_law, b = mpc.riccati_law()
    np.testing.assert_array_equal(A, A_law)
    np.testing.assert_allclose(A @ x + b, tau, atol=1e-9)  # the law is the policy, at the state it was built on
    # The solved problem, perturbed: a converged solve from x + δ moves u₀ by A δ (A = −K₀), not by −A δ.
    rng = np.random.default_rng(3)
    for _ in range(3):
        delta = rng.normal(scale=1e-4, size=x.size)
        warm = mpc._last
        result = mpc._solve(0.1, x + delta, warm.xs, warm.us, 60)  # not a call: the controller's state stays
        du = result.us[0] - warm.us[0]
        # Within 10 % (the solves stop short of exact convergence); the opposite sign would be 200 % off.
        assert np.linalg.norm(du - A @ delta) < 0.1 * np.linalg.norm(A @ delta), (du, A @ delta)


def test_interp_on_the_mpc_differentiates_its_torque_output_and_meets_the_riccati_gain():
    # One FDDP iteration with a full step makes u₀ affine in x with slope −K₀, so the re-solve derivative
    # (interp's A) and the Riccati gain agree to the finite-difference error.
    base = RunConfig(controller="mpc", controller_rate_hz=RATE_HZ, duration_s=1.0)
    riccati, interp = make_controller(base.replace(mode="riccati")), make_controller(base.replace(mode="interp"))
    assert riccati.jacobian_source == SOURCE_RICCATI and interp.jacobian_source == "finite_differences"
    assert make_controller(base.replace(mode="zoh")).jacobian_source == SOURCE_RICCATI
    x = home_state(base) + 0.01
    tau_r, A_r = riccati.evaluate(0.05, x)
    tau_i, A_i = interp.evaluate(0.05, x)
    np.testing.assert_allclose(A_i, A_r, atol=1e-4 * np.abs(A_r).max())
    assert np.abs(A_r).max() > 1.0  # [Nm/rad]: a gain, not zero
    # The probes leave no trace: the next call starts from the same warm start in both, and gives the same bits.
    for t_s in (0.06, 0.07):
        tau_r, _ = riccati.evaluate(t_s, x + t_s)
        tau_i, _ = interp.evaluate(t_s, x + t_s)
        np.testing.assert_array_equal(tau_r, tau_i)
        np.testing.assert_array_equal(riccati.riccati_law()[1], interp.riccati_law()[1])


def test_riccati_mode_sends_the_gain_as_it_is_and_zoh_holds_u0():
    cfg = RunConfig(controller="mpc", mode="riccati", controller_rate_hz=RATE_HZ, duration_s=1.0)
    mpc = make_controller(cfg)
    x = home_state(cfg)
    tau, A = mpc.evaluate(0.0, x)
    fw = cfg.firmware_config()
    laws = Linearizer(fw.joint_index, "riccati").build(x, tau, A, state_tick=0)
    A_law, b_law = mpc.riccati_law()
    for law, rows in zip(laws, fw.joint_index):
        np.testing.assert_array_equal(law.A_rows, A_law[list(rows)])
        np.testing.assert_allclose(law.b_nm, b_law[list(rows)], atol=1e-12)
        assert law.mode == "riccati"
    held = Linearizer(fw.joint_index, "zoh").build(x, tau, A, state_tick=0)
    assert all(not law.A_rows.any() for law in held)
    np.testing.assert_allclose(np.concatenate([law.b_nm for law in held]), tau[[j for r in fw.joint_index for j in r]])


@pytest.mark.parametrize("table, message", [
    ({"horizon_nodes": 0}, "horizon_nodes must be an integer >= 1"),
    ({"frame_weight": float("nan")}, "frame_weight must be a finite number >= 0"),
    ({"torque_weight": -1.0}, "torque_weight must be a finite number >= 0"),
    ({"node_dt_s": 0.0}, "node_dt_s must be a finite number > 0"),
    ({"frame_weight": 0.0}, "would not track"),
    ({"horizon": 20}, "unknown"),
])  # fmt: skip
def test_an_mpc_problem_that_cannot_work_is_refused_before_the_first_tick(table, message):
    with pytest.raises(ConfigError, match=message):
        RunConfig.from_table({"controller": "mpc", "mpc": table}, 1.0)


def test_the_mpc_flag_parses_and_mpc_parameters_or_riccati_need_the_mpc_controller():
    assert mpc_from("horizon_nodes=10,armature=false,frame_weight=2e3") == MpcParams(
        horizon_nodes=10, armature=False, frame_weight=2000.0)
    with pytest.raises(ConfigError, match="an integer"):
        mpc_from("horizon_nodes=ten")
    with pytest.raises(ConfigError, match="mode 'riccati' passes an MPC solver's own Riccati gains"):
        RunConfig(mode="riccati")
    with pytest.raises(ConfigError, match="are for controller 'mpc'"):
        RunConfig(mpc=MpcParams(horizon_nodes=5))


def test_a_realtime_fleet_refuses_an_mpc_rate_whose_period_is_shorter_than_its_solve():
    cfg = RunConfig(controller="mpc", mode="riccati", controller_rate_hz=1000.0, duration_s=1.0,
                    mpc=MpcParams(iterations=40))  # 40 iterations: tens of ms, far over 1 ms anywhere  # fmt: skip
    with pytest.raises(ConfigError, match=r"takes \d+ µs per evaluation .*1000 µs period at 1000 Hz"):
        check_rate_budget(make_controller(cfg), home_state(cfg), samples=3)


def test_a_failed_solve_is_counted_sends_no_law_and_the_previous_law_stays():
    cfg = RunConfig(controller="mpc", mode="riccati", controller_rate_hz=RATE_HZ, duration_s=0.3)
    executor = InProcessExecutor(cfg)
    mpc = executor.controller
    solve, calls = mpc._solve, []

    def failing_third_call(t_s, x, xs, us, iterations):
        calls.append(t_s)
        if len(calls) == 3:
            raise ControllerStepFailed(f"mpc solve at t = {t_s:.4f} s gave NaN or inf")
        return solve(t_s, x, xs, us, iterations)

    mpc._solve = failing_third_call
    traj = executor.run()
    assert traj.rejections.count == 1 and "mpc solve at t = 0.0200 s gave NaN" in traj.rejections.first_reason
    assert mpc.result()["mpc_failures"] == 1 and "gave NaN" in mpc.result()["mpc_first_failure"]
    # One law missing at 100 Hz is within the watchdog (two periods): the previous law carried the boards on.
    assert not traj.aborted, traj.abort_reason
    # Every call's law applied but the failed one's, and the last call's (due after the run's end).
    assert traj.laws_applied == 3 * (traj.controller_evaluations - 2)


def test_the_lockstep_mpc_fleet_equals_its_in_process_run(tmp_path):
    duration_s = 0.2
    summary, _ = run_shipped_fleet(tmp_path, "bolt-mpc", [("duration_s = 2.0", f"duration_s = {duration_s}")])
    assert summary["completed"], summary["events"]
    cfg = RunConfig(controller="mpc", controller_rate_hz=100.0, mode="riccati", latency_ticks=40, duration_s=duration_s)
    traj = InProcessExecutor(cfg).run()
    assert not traj.aborted and traj.laws_applied > 0
    assert summary["trajectory_sha256"] == traj.sha256()
    assert summary["mpc"]["mpc_solves"] == 21 and summary["mpc"]["mpc_failures"] == 0, summary["mpc"]


def test_experiment_mpc_reports_rates_modes_and_solve_times(tmp_path):
    from vhfi.nodes.cli.main import main

    out = tmp_path / "results.json"
    assert main(["experiment", "mpc", "--rate", "100", "--modes", "zoh,riccati", "--duration", "0.3",
                 "--id-kp", "1000", "--rl-policy", "", "--workers", "1", "--out", str(tmp_path),
                 "--json", str(out)]) == 0  # fmt: skip
    payload = json.loads(out.read_text())
    runs = {(r["controller"], r["mode"]): r for r in payload["runs"]}
    assert set(runs) == {("mpc", "zoh"), ("mpc", "riccati"), ("id", "zoh"), ("id", "interp")}
    mpc = runs[("mpc", "riccati")]
    # One call per 10 ms, at t = 0 and at the end too.
    assert mpc["controller_rate_hz"] == 100.0 and mpc["mpc_solves"] == 31 and mpc["mpc_solve_us_p50"] > 0
    assert mpc["mpc_jacobian"] == SOURCE_RICCATI and mpc["mpc_failures"] == 0
    assert set(payload["lowest_good_rate_hz"]) == {"mpc:zoh", "mpc:riccati", "id:zoh", "id:interp"}
    assert (tmp_path / "mpc_rate_sweep.png").stat().st_size > 10_000


def test_the_law_watchdog_covers_two_periods_of_a_slow_controller_and_a_set_timeout_wins():
    from vhfi.dynamics.parameters import SafetyParams

    ticks = {rate: RunConfig(controller_rate_hz=rate).firmware_config().law_timeout_ticks for rate in (1000, 500, 200, 50)}
    assert ticks == {1000: 200, 500: 200, 200: 400, 50: 1600}  # 5 ms (the uOmodri's) or two periods of 25 µs ticks
    given = RunConfig(controller_rate_hz=50.0, safety=SafetyParams(law_timeout_s=0.002))
    assert given.firmware_config().law_timeout_ticks == 80 and given.law_timeout_s == 0.002


def test_the_mpc_model_adds_the_rotors_reflected_inertia_once():
    import pinocchio as pin

    from vhfi.dynamics.robot_file import find_urdf

    cfg = RunConfig(controller="mpc", mode="riccati", controller_rate_hz=RATE_HZ)
    mpc = make_controller(cfg)
    J = cfg.profile.actuator.reflected_inertia_kgm2  # 4.5e-6 kg m^2 * 9^2 on Bolt
    np.testing.assert_array_equal(mpc.armature_kgm2, np.full(6, J))
    dynamics = mpc._solver.problem.runningModels[0].differential
    data = dynamics.createData()
    rng = np.random.default_rng(0)
    x, u = home_state(cfg) + rng.normal(scale=0.2, size=12), rng.normal(size=6)
    dynamics.calc(data, x, u)
    model = pin.buildModelFromUrdf(str(find_urdf(cfg.robot_file, None)))  # rigid bodies, built here
    pdata = model.createData()
    M = pin.crba(model, pdata, x[:6])
    M = np.triu(M) + np.triu(M, 1).T  # crba fills the upper triangle
    a = np.linalg.solve(M + J * np.eye(6), u - pin.nonLinearEffects(model, pdata, x[:6], x[6:]))
    np.testing.assert_allclose(data.xout, a, rtol=1e-9, atol=1e-9)
    assert not np.any(mpc._model.armature)  # in the model as well, Pinocchio's crba would count it a second time
