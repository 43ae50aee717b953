"""Model predictive control of the foot circles with crocoddyl, and the law its Riccati gains give.

At each call the MPC solves, from the measured state x and the previous solution shifted in time, the
problem of mpc_params.MpcParams, and its feedback policy at the first node is

    τ(x') = u₀ − K₀ (x' − x₀)    (crocoddyl's sign: K₀ multiplies the state error with a minus)

so the law the boards run is A = −K₀, b = u₀ + K₀ x₀: the linearizer's mode ``riccati``.

Its A comes from one of two places (``jacobian``):

- "riccati": −K₀, free with the solve (modes riccati and zoh, where A is zeroed anyway);
- "resolve": ∂τ/∂x by central differences, each probe a solve from the same warm start as the call's own
  (modes interp, diag and local: the MPC's torque output linearized like any controller's). It costs 2·2n more
  solves per call. A lockstep or in-process run pays it in wall time only; a realtime fleet refuses a rate
  that it cannot keep (check_rate_budget), as for any controller.

A call the solver cannot finish (a non-finite result, or no step accepted by the line search) raises
ControllerStepFailed: counted, no law is sent, and the previous law stays until the law watchdog decides.
"""

from __future__ import annotations

import dataclasses
import math
import time
import types

import crocoddyl
import numpy as np
import pinocchio as pin

from vhfi.dynamics.controllers.base import central_difference_in_time, finite_difference_jacobian
from vhfi.dynamics.controllers.jacobian import SOURCE_FINITE_DIFFERENCES, TIME_STEP_S
from vhfi.dynamics.errors import ConfigError, ControllerStepFailed, ModelError
from vhfi.dynamics.mpc_params import MpcParams
from vhfi.dynamics.reference import CircleReference
from vhfi.dynamics.robot_file import RobotFile
from vhfi.schema.modes import LAW_DIAG, LAW_INTERP, LAW_LOCAL

SOURCE_RICCATI = "riccati"
JACOBIANS = {"riccati": SOURCE_RICCATI, "resolve": SOURCE_FINITE_DIFFERENCES}
PROBE_STEP = 1e-6  # [rad | rad/s] the central differences of interp's A, in q and v alike
# The linearizer modes that use the MPC's A as the derivative of its torque output; the others take −K₀.
RESOLVE_MODES = (LAW_INTERP, LAW_DIAG, LAW_LOCAL)
REG_INIT = 1e-9  # [-] FDDP's initial regularization: every solve starts from the same regularization: a call's result depends on its inputs only


class SolveStats:
    """Per call: the solve's wall time [µs] (warm start, references, FDDP) and the whole call's (with interp's
    re-solves); overruns of the controller period by the whole call; failed calls, and the first reason."""

    def __init__(self, period_us: float):
        self.period_us = period_us
        self.solve_us: list[float] = []
        self.call_us: list[float] = []
        self.overruns = 0
        self.failures = 0
        self.first_failure = ""

    def add(self, solve_us: float, call_us: float) -> None:
        self.solve_us.append(solve_us)
        self.call_us.append(call_us)
        self.overruns += call_us > self.period_us

    def fail(self, reason: str) -> None:
        self.failures += 1
        self.first_failure = self.first_failure or reason

    def as_dict(self) -> dict:
        def pct(values, q):
            return float(np.percentile(values, q)) if values else math.nan

        return {"mpc_solves": len(self.solve_us), "mpc_solve_us_p50": pct(self.solve_us, 50),
                "mpc_solve_us_p99": pct(self.solve_us, 99), "mpc_call_us_p50": pct(self.call_us, 50),
                "mpc_call_us_p99": pct(self.call_us, 99), "mpc_overruns": self.overruns,
                "mpc_failures": self.failures, "mpc_first_failure": self.first_failure}  # fmt: skip


def jacobian_for_mode(mode: str) -> str:
    """"resolve" for the modes that linearize the torque output (interp, diag), else "riccati"."""
    return "resolve" if mode in RESOLVE_MODES else "riccati"


def _resampled(rows: np.ndarray, shift_nodes: float) -> np.ndarray:
    """rows (N, m) at nodes 0..N-1, sampled at nodes i + shift_nodes (linear, held at the last row)."""
    at = np.minimum(np.arange(len(rows)) + shift_nodes, len(rows) - 1)
    i0 = np.floor(at).astype(np.int64)
    i1 = np.minimum(i0 + 1, len(rows) - 1)
    w = (at - i0)[:, None]
    return rows[i0] * (1.0 - w) + rows[i1] * w


@dataclasses.dataclass(frozen=True)
class Solution:
    """One solve: the state and torque trajectories (H + 1, 2n), (H, n), and the first node's gain K₀ (n, 2n)."""

    xs: np.ndarray
    us: np.ndarray
    K0: np.ndarray

    def policy(self, x: np.ndarray) -> np.ndarray:
        """τ = u₀ − K₀ (x − x₀)."""
        return self.us[0] - self.K0 @ (x - self.xs[0])

    def riccati_law(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, b) = (−K₀, u₀ + K₀ x₀): τ = A x + b is the policy."""
        return -self.K0, self.us[0] + self.K0 @ self.xs[0]


class MpcController:
    """τ(x; t) from a receding-horizon FDDP solve; A = −K₀ or by re-solves (module docstring).

    One instance owns its solver and warm start: call it from one thread, in time order.
    """

    name = "mpc"

    def __init__(self, params: MpcParams, references: tuple[CircleReference, ...], model, robot: RobotFile,
                 rate_hz: float, armature_kgm2: float = 0.0, jacobian: str = "riccati"):  # fmt: skip
        if jacobian not in JACOBIANS:
            raise ConfigError(f"mpc jacobian must be one of {', '.join(JACOBIANS)}, got {jacobian!r}")
        if len(references) != len(robot.task_frames):
            raise ConfigError(f"robot {robot.name} has {len(robot.task_frames)} task frames; got "
                              f"{len(references)} references")  # fmt: skip
        self.params = params
        self.rate_hz = float(rate_hz)
        self.robot = robot
        self.references = tuple(references)
        self.jacobian_source = JACOBIANS[jacobian]
        self._n = n = robot.n_joints
        self._model = model  # rigid bodies only: the rotors enter through crocoddyl's armature, once
        if self._model.nv != n:
            raise ConfigError(f"model must have nv = {n} (fixed-base {robot.name}), got nv = {self._model.nv}")
        # [kg m^2] joint side, added to the mass matrix's diagonal by crocoddyl (not also in the model, which
        # Pinocchio's crba would count a second time).
        self.armature_kgm2 = np.full(n, float(armature_kgm2)) if params.armature else np.zeros(n)
        self._x_home = np.concatenate([np.array(robot.home_rad, dtype=float), np.zeros(n)])
        self._node_offsets_s = params.node_dt_s * np.arange(params.horizon_nodes + 1)
        self._frame_residuals: list[list] = []  # [node][task frame]: the residuals whose reference moves
        self._solver = self._build_solver()
        self.stats = SolveStats(1e6 / self.rate_hz)
        self._t_warm_s = 0.0  # the time of the warm start's first node
        self._last = self._first_warm_start()
        self._call_warm = None  # (t_s, xs, us) of the last evaluate: what torque_rate re-solves from

    # -- the problem -----------------------------------------------------------------------------------------
    def _build_solver(self) -> crocoddyl.SolverFDDP:
        p = self.params
        state = crocoddyl.StateMultibody(self._model)
        actuation = crocoddyl.ActuationModelFull(state)
        nodes = [self._node(state, actuation, p.node_dt_s, 1.0) for _ in range(p.horizon_nodes)]
        terminal = self._node(state, actuation, 0.0, p.terminal_factor)
        problem = crocoddyl.ShootingProblem(self._x_home.copy(), nodes, terminal)
        # One thread: crocoddyl's default (OpenMP, one per core) contends with the boards and the plant for the
        # same cores, and its spinning threads made a solve 5x slower beside a second run on this 2-core machine.
        problem.nthreads = 1
        solver = crocoddyl.SolverFDDP(problem)
        solver.th_stop = 1e-300  # a call runs its iterations: "converged" is no reason to skip the step
        return solver

    def _node(self, state, actuation, dt_s: float, factor: float) -> crocoddyl.IntegratedActionModelEuler:
        p, n, nu = self.params, self._n, actuation.nu
        costs = crocoddyl.CostModelSum(state, nu)
        residuals = []
        for frame in self.robot.task_frames:
            if not self._model.existFrame(frame):
                raise ModelError(f"model has no frame {frame!r}; the MPC tracks that frame")
            residual = crocoddyl.ResidualModelFrameTranslation(state, self._model.getFrameId(frame), np.zeros(3), nu)
            costs.addCost(f"frame_{frame}", crocoddyl.CostModelResidual(state, residual), factor * p.frame_weight)
            residuals.append(residual)
        self._frame_residuals.append(residuals)
        state_weights = np.concatenate([np.full(n, p.posture_weight), np.full(n, p.velocity_weight)])
        posture = crocoddyl.CostModelResidual(state, crocoddyl.ActivationModelWeightedQuad(state_weights),
                                              crocoddyl.ResidualModelState(state, self._x_home.copy(), nu))  # fmt: skip
        costs.addCost("state", posture, factor)
        if dt_s > 0:  # a running node pays for its torque; the terminal node has none
            torque = crocoddyl.CostModelResidual(state, crocoddyl.ResidualModelControlGrav(state, nu))
            costs.addCost("torque", torque, p.torque_weight)
        dynamics = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, costs)
        dynamics.armature = self.armature_kgm2.copy()
        return crocoddyl.IntegratedActionModelEuler(dynamics, dt_s)

    def _first_warm_start(self) -> "Solution":
        """At home, at rest, at t = 0: gravity compensation held, solved first_iterations times."""
        data = self._model.createData()
        q_home = self._x_home[: self._n]
        u_grav = pin.computeGeneralizedGravity(self._model, data, q_home)
        H = self.params.horizon_nodes
        xs, us = np.tile(self._x_home, (H + 1, 1)), np.tile(u_grav, (H, 1))
        try:
            return self._solve(0.0, self._x_home, xs, us, self.params.first_iterations)
        except ControllerStepFailed as exc:
            raise ConfigError(f"mpc: the first solve, at home at rest, failed ({exc}); check the weights and the "
                              "horizon") from None  # fmt: skip

    # -- a call ----------------------------------------------------------------------------------------------
    def _set_references(self, t_s: float) -> None:
        targets = [reference.positions_m(t_s + self._node_offsets_s) for reference in self.references]
        for node, residuals in enumerate(self._frame_residuals):
            for residual, positions in zip(residuals, targets):
                residual.reference = positions[node]

    def _shifted_warm_start(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The previous solution resampled at this call's node times, linearly, held past its end."""
        shift_nodes = (t_s - self._t_warm_s) / self.params.node_dt_s
        if shift_nodes < 0:
            raise ValueError(f"mpc called at t = {t_s} s, before its previous call at {self._t_warm_s} s: calls "
                             "must come in time order (build a new controller to start again)")  # fmt: skip
        return _resampled(self._last.xs, shift_nodes), _resampled(self._last.us, shift_nodes)

    def _solve(self, t_s: float, x: np.ndarray, xs: np.ndarray, us: np.ndarray, iterations: int) -> Solution:
        """The solution from x at t_s and the warm start (xs, us); ControllerStepFailed when there is none."""
        solver = self._solver
        self._set_references(t_s)
        solver.problem.x0 = x
        try:
            solver.solve(list(xs), list(us), iterations, False, REG_INIT)
        except Exception as exc:  # noqa: BLE001 - crocoddyl raises plain RuntimeErrors
            raise ControllerStepFailed(f"mpc solve at t = {t_s:.4f} s raised {type(exc).__name__}: {exc}") from exc
        xs_out, us_out = np.array(solver.xs), np.array(solver.us)
        if not (np.all(np.isfinite(xs_out)) and np.all(np.isfinite(us_out)) and np.all(np.isfinite(solver.K[0]))):
            raise ControllerStepFailed(f"mpc solve at t = {t_s:.4f} s gave NaN or inf")
        if np.array_equal(us_out, us):
            # The line search accepted no step: the result is the warm start, planned from another state.
            raise ControllerStepFailed(f"mpc solve at t = {t_s:.4f} s: the line search accepted no step")
        return Solution(xs_out, us_out, np.array(solver.K[0]))

    def evaluate(self, t_s: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(τ (n,) [Nm], A (n, 2n)) at state x and time t_s; ControllerStepFailed (counted) when the solver
        could not give them. A failed call keeps the previous solution as the next warm start."""
        x = np.array(x, dtype=float)
        start = time.perf_counter()
        try:
            xs_warm, us_warm = self._shifted_warm_start(t_s)
            result = self._solve(t_s, x, xs_warm, us_warm, self.params.iterations)
            solve_us = (time.perf_counter() - start) * 1e6
            if self.jacobian_source == SOURCE_RICCATI:
                A = -result.K0
            else:
                A = self._resolve_jacobian(t_s, x, xs_warm, us_warm)
        except ControllerStepFailed as exc:
            self.stats.fail(str(exc))
            raise
        self.stats.add(solve_us, (time.perf_counter() - start) * 1e6)
        self._t_warm_s, self._last = t_s, result
        self._call_warm = (t_s, xs_warm, us_warm)
        return result.policy(x), A

    def torque_rate(self, t_s: float, x: np.ndarray) -> np.ndarray:
        """∂τ/∂t at fixed x [Nm/s] for the call just made at t_s: central differences in t, each probe a re-solve
        from that call's own warm start, like the interp A's probes (they leave no trace on later calls)."""
        if self._call_warm is None or self._call_warm[0] != t_s:
            raise ValueError(f"mpc torque_rate at t = {t_s} s follows no evaluate at that time: call evaluate first")
        _, xs_warm, us_warm = self._call_warm
        x = np.array(x, dtype=float)

        def torque(t: float) -> np.ndarray:
            return self._solve(t, x, xs_warm, us_warm, self.params.iterations).policy(x)

        try:
            return central_difference_in_time(torque, t_s, TIME_STEP_S)
        except ControllerStepFailed as exc:  # the call's law is rejected: count it as the failure it is
            self.stats.fail(str(exc))
            raise

    def riccati_law(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, b) = (−K₀, u₀ + K₀ x₀) of the last call's solve."""
        return self._last.riccati_law()

    def _resolve_jacobian(self, t_s: float, x: np.ndarray, xs_warm: np.ndarray, us_warm: np.ndarray) -> np.ndarray:
        """∂τ/∂x by the project's central differences, each probe solved from the call's own warm start."""

        def torque(t: float, probe: np.ndarray) -> np.ndarray:
            return self._solve(t, probe, xs_warm, us_warm, self.params.iterations).policy(probe)

        return finite_difference_jacobian(types.SimpleNamespace(torque=torque), t_s, x, eps=PROBE_STEP)

    def result(self) -> dict:
        """What a run's JSON records of the solves."""
        return {**self.stats.as_dict(), "mpc_jacobian": self.jacobian_source}
