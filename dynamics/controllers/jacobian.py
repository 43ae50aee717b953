"""A = ∂τ/∂x for a controller that gives τ only: torch.func for a torch module, finite differences otherwise.

The executors and nodes run TorqueControllers: evaluate(t_s, x) -> (τ, A). A user's controller may instead
give only τ (a TorqueLaw). `with_jacobian` wraps it, choosing the derivative automatically; the chosen
source is the wrapper's `jacobian_source`, which the run's JSON records:

- "controller": the controller computes A itself (the built-in ID and RL controllers, analytically);
- "torch.func": the controller is a torch.nn.Module whose forward(t_s, x) is τ; A by torch.func.jacrev. The
  module is converted to float64 (`.double()`, in place), so tensors it makes inside forward must follow
  the input's dtype;
- "finite_differences": central differences with an absolute step of 1e-6 in x, so τ itself plus
  2·n_state probes per linearization (25 evaluations for Bolt's 6 joints, 49 for Solo-12's 12), which is
  what the rate budget pays (`evaluation_cost_us`).

A law with a time term (RunConfig.time_term) also needs ∂τ/∂t at fixed x, `torque_rate`: from the
controller's own torque_rate(t_s, x) when it has one (the ID controller, exactly; the MPC, by re-solves), else
by central differences of τ in t (TIME_STEP_S). `torque_rate_source` names which, for the run's JSON.
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

from vhfi.boards import so3
from vhfi.boards.state_layout import StateLayout
from vhfi.dynamics.controllers.base import (TorqueController, central_difference_in_time, finite_difference_jacobian,
                                            torque_of)  # fmt: skip
from vhfi.dynamics.errors import ConfigError, RejectedData

SOURCE_CONTROLLER, SOURCE_TORCH, SOURCE_FINITE_DIFFERENCES = "controller", "torch.func", "finite_differences"
TIME_STEP_S = 1e-5  # [s] central-difference step in t: far below any reference's period, far above rounding


def jacobian_source(controller) -> str:
    """Where a controller's A comes from (a plain TorqueController computes its own)."""
    return getattr(controller, "jacobian_source", SOURCE_CONTROLLER)


def torque_rate_source(controller) -> str:
    """Where a controller's ∂τ/∂t comes from: its own torque_rate, or finite differences in t."""
    return SOURCE_CONTROLLER if callable(getattr(controller, "torque_rate", None)) else SOURCE_FINITE_DIFFERENCES


def torque_rate(controller, t_s: float, x: np.ndarray) -> np.ndarray:
    """∂τ/∂t at fixed x [Nm/s], for a law's time term ḃ: the controller's torque_rate(t_s, x) when it has one,
    else central differences of τ in t (its torque(t_s, x), or the τ of evaluate for a controller without one,
    which must then not keep state between calls)."""
    own = getattr(controller, "torque_rate", None)
    if callable(own):
        return np.array(own(t_s, x), dtype=float)
    torque, x = torque_of(controller), np.array(x, dtype=float)
    return central_difference_in_time(lambda t: torque(t, x), t_s, TIME_STEP_S)


def controller_result(controller) -> dict:
    """What a controller reports of its own work for a run's JSON (an MPC's solve times), or {}."""
    result = getattr(controller, "result", None)
    return dict(result()) if callable(result) else {}


def with_jacobian(controller, layout: StateLayout | None = None) -> TorqueController:
    """The controller as a TorqueController, its A's source decided once here; layout: the run's state layout
    (a floating robot's x = (θ, q, ω, v)), None for (q, v).

    evaluate(t_s, x) -> (τ, A): taken as it is; on a floating robot its A's θ columns must already be ∂τ/∂θ in
    the body chart at x's attitude, R = R(x) Exp(θ) (boards/state_layout.py). Else a torch.nn.Module that
    overrides forward(t_s, x): A by torch.func, its θ columns moved into that chart. Else torque(t_s, x) -> τ: A
    by finite differences, θ moved on SO(3). Anything else is a ConfigError.
    """
    if callable(getattr(controller, "evaluate", None)):
        return controller
    own = getattr(controller, "state_layout", None)
    if layout is not None and own is not None and own != layout:
        raise ConfigError(f"{type(controller).__name__}.state_layout is {own}, but the run's state is {layout}")
    layout = own or layout
    if _overrides_torch_forward(controller):
        return TorchJacobian(controller, layout)
    if callable(getattr(controller, "torque", None)):
        return FiniteDifferenceJacobian(controller, layout)
    raise ConfigError(f"{type(controller).__name__} gives neither evaluate(t_s, x) -> (tau, A), nor torque(t_s, x) "
                      "-> tau, nor (a torch.nn.Module) forward(t_s, x) -> tau")  # fmt: skip


def _overrides_torch_forward(controller) -> bool:
    torch = sys.modules.get("torch")  # a controller that is a torch module has imported torch already
    return (torch is not None and isinstance(controller, torch.nn.Module)
            and type(controller).forward is not torch.nn.Module.forward)  # fmt: skip


class FiniteDifferenceJacobian:
    """τ from the controller's torque(t_s, x); A by central differences of it."""

    jacobian_source = SOURCE_FINITE_DIFFERENCES

    def __init__(self, law, layout: StateLayout | None = None):
        self.law = law
        self.name = law.name
        self.rate_hz = law.rate_hz
        if layout is not None:
            self.state_layout = layout  # a floating robot's: θ is differenced on SO(3)
        if callable(getattr(law, "result", None)):
            self.result = law.result  # what the law reports of its own work (controller_result)
        if callable(getattr(law, "torque_rate", None)):
            self.torque_rate = law.torque_rate  # the user's own ∂τ/∂t, not finite differences

    def torque(self, t_s: float, x: np.ndarray) -> np.ndarray:
        # A copy: a law that returns its own buffer would otherwise overwrite every probe with the next.
        return np.array(self.law.torque(t_s, x), dtype=float, copy=True)

    def evaluate(self, t_s: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.torque(t_s, x), finite_difference_jacobian(self, t_s, x)


class TorchJacobian:
    """A torch.nn.Module whose forward(t_s, x) is τ (float64 tensors); A by torch.func.jacrev."""

    jacobian_source = SOURCE_TORCH

    def __init__(self, module, layout: StateLayout | None = None):
        import torch

        self._torch = torch
        self.state_layout = layout
        self.module = module.double().eval()
        self.name = module.name
        self.rate_hz = module.rate_hz
        if callable(getattr(module, "torque_rate", None)):
            self.torque_rate = module.torque_rate  # the user's own ∂τ/∂t, not finite differences

    def torque(self, t_s: float, x: np.ndarray) -> np.ndarray:
        with self._torch.no_grad():
            tau = self.module(t_s, self._torch.as_tensor(np.asarray(x, dtype=float)))
        return tau.detach().numpy().astype(float, copy=True)

    def evaluate(self, t_s: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        def tau_twice(x_probe):
            tau = self.module(t_s, x_probe)
            return tau, tau.detach()  # the output, and τ itself as jacrev's aux: one forward pass for both

        A, tau = self._torch.func.jacrev(tau_twice, has_aux=True)(self._torch.as_tensor(np.asarray(x, dtype=float)))
        A = A.detach().numpy().astype(float, copy=True)
        layout = self.state_layout
        if layout is not None and layout.floating:
            # jacrev differentiates in x's own θ, Log(R); the law's θ is the body chart at R: ∂τ/∂r · J_r⁻¹(r).
            A[:, layout.theta] = A[:, layout.theta] @ so3.right_jacobian_inverse(np.asarray(x, dtype=float)[layout.theta])
        return tau.numpy().astype(float, copy=True), A


def evaluation_cost_us(controller: TorqueController, x: np.ndarray, samples: int = 20, time_term: bool = False) -> float:
    """The median wall time of one evaluate (τ and A, and ∂τ/∂t with time_term) at state x [µs], after one warm-up
    call, one period apart. The calls change a stateful controller (an MPC's warm start): time an instance of its
    own."""
    times = []
    try:
        controller.evaluate(0.0, x)
        for i in range(samples):
            t_s = (i + 1) / controller.rate_hz
            start = time.perf_counter()
            controller.evaluate(t_s, x)
            if time_term:
                torque_rate(controller, t_s, x)
            times.append(time.perf_counter() - start)
    except RejectedData as exc:  # e.g. an MPC solve that failed at home at rest: nothing to run with
        raise ConfigError(f"controller {controller.name!r} failed while its evaluation was timed at the home "
                          f"posture: {exc}") from None  # fmt: skip
    return statistics.median(times) * 1e6


def check_rate_budget(controller: TorqueController, x: np.ndarray, samples: int = 20, time_term: bool = False) -> float:
    """Refuse a controller whose one evaluation (τ and A) takes longer than its period: a realtime fleet could
    not keep its rate. Returns the measured cost [µs]. The error says where A comes from, since finite
    differences are the usual reason (2·n_state + 1 evaluations of τ per linearization)."""
    cost_us = evaluation_cost_us(controller, x, samples, time_term)
    period_us = 1e6 / controller.rate_hz
    if cost_us > period_us:
        raise ConfigError(f"controller {controller.name!r} takes {cost_us:.0f} µs per evaluation (A from "
                          f"{jacobian_source(controller)}), more than its {period_us:.0f} µs period at "
                          f"{controller.rate_hz:g} Hz: a realtime fleet cannot keep that rate. Lower "
                          "controller_rate_hz, or give the controller its own Jacobian (evaluate)")  # fmt: skip
    return cost_us
