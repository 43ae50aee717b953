"""A = ∂τ/∂x for a controller that gives τ only: torch.func for a torch module, finite differences otherwise.

The executors and nodes run TorqueControllers: evaluate(t_s, x) -> (τ, A). A user's controller may instead
give only τ (a TorqueLaw). `with_jacobian` wraps it, choosing the derivative automatically; the chosen
source is the wrapper's `jacobian_source`, which the run's JSON records:

- "controller": the controller computes A itself (the built-in ID and RL controllers, analytically);
- "torch.func": the controller is a torch.nn.Module whose forward(t_s, x) is τ; A by torch.func.jacrev;
- "finite_differences": central differences, 2·n_state evaluations of τ per linearization (24 for Bolt's
  6 joints, 48 for Solo-12's 12), which is what the rate budget pays (`evaluation_cost_us`).
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np

from vhfi.dynamics.controllers.base import TorqueController, finite_difference_jacobian

SOURCE_CONTROLLER, SOURCE_TORCH, SOURCE_FINITE_DIFFERENCES = "controller", "torch.func", "finite_differences"


def jacobian_source(controller) -> str:
    """Where a controller's A comes from (a plain TorqueController computes its own)."""
    return getattr(controller, "jacobian_source", SOURCE_CONTROLLER)


def with_jacobian(controller) -> TorqueController:
    """The controller as a TorqueController: itself if it has evaluate, else wrapped (torch.func or differences)."""
    if callable(getattr(controller, "evaluate", None)):
        return controller
    if _is_torch_module(controller):
        return TorchJacobian(controller)
    return FiniteDifferenceJacobian(controller)


def _is_torch_module(controller) -> bool:
    torch = sys.modules.get("torch")  # a controller that is a torch module has imported torch already
    return torch is not None and isinstance(controller, torch.nn.Module)


class FiniteDifferenceJacobian:
    """τ from the controller's torque(t_s, x); A by central differences of it."""

    jacobian_source = SOURCE_FINITE_DIFFERENCES

    def __init__(self, law):
        self.law = law
        self.name = law.name
        self.rate_hz = law.rate_hz

    def torque(self, t_s: float, x: np.ndarray) -> np.ndarray:
        return np.asarray(self.law.torque(t_s, x), dtype=float)

    def evaluate(self, t_s: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.torque(t_s, x), finite_difference_jacobian(self, t_s, x)


class TorchJacobian:
    """A torch.nn.Module whose forward(t_s, x) is τ (float64 tensors); A by torch.func.jacrev."""

    jacobian_source = SOURCE_TORCH

    def __init__(self, module):
        import torch

        self._torch = torch
        self.module = module.double().eval()
        self.name = module.name
        self.rate_hz = module.rate_hz

    def torque(self, t_s: float, x: np.ndarray) -> np.ndarray:
        with self._torch.no_grad():
            return self.module(t_s, self._torch.as_tensor(np.asarray(x, dtype=float))).numpy().copy()

    def evaluate(self, t_s: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x_t = self._torch.as_tensor(np.asarray(x, dtype=float))
        with self._torch.no_grad():
            tau = self.module(t_s, x_t)
        A = self._torch.func.jacrev(lambda x_probe: self.module(t_s, x_probe))(x_t)
        return tau.numpy().copy(), A.detach().numpy().copy()


def evaluation_cost_us(controller: TorqueController, x: np.ndarray, samples: int = 20) -> float:
    """The median wall time of one evaluate (τ and A) at state x [µs], after one warm-up call."""
    controller.evaluate(0.0, x)
    times = []
    for i in range(samples):
        start = time.perf_counter()
        controller.evaluate(i / controller.rate_hz, x)
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e6
