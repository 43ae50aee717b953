"""The controller interface, and the finite-difference Jacobian used as its slow reference."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from vhfi.dynamics.errors import ConfigError


@runtime_checkable
class TorqueController(Protocol):
    """τ(x; t) with its Jacobian A = ∂τ/∂x; x = (q [rad], v [rad/s]) in the robot file's joint order, n joints."""

    name: str
    rate_hz: float

    def evaluate(self, t_s: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return (τ (n,) [Nm], A (n, 2n)), both new arrays, A full incl. off-diagonal terms."""
        ...


@runtime_checkable
class TorqueLaw(Protocol):
    """The least a user's controller gives: τ(x; t). The linearizer derives A (controllers/jacobian.py)."""

    name: str
    rate_hz: float

    def torque(self, t_s: float, x: np.ndarray) -> np.ndarray:
        """Return τ (n,) [Nm] at time t_s [s] and state x = (q [rad], v [rad/s])."""
        ...


def finite_difference_jacobian(
    controller: TorqueController, t_s: float, x: np.ndarray, eps: float = 1e-6
) -> np.ndarray:
    """A = ∂τ/∂x by central differences of τ (2·2n evaluations for n joints).

    Uses ``controller.torque(t_s, x)`` when the controller has it (τ without A), else ``evaluate``.
    """
    if not (np.isfinite(eps) and eps > 0):
        raise ConfigError(f"eps must be a finite number > 0, got {eps!r}")
    x = np.array(x, dtype=float)
    if x.ndim != 1 or x.size == 0 or x.size % 2:
        raise ConfigError(f"x must have shape (2n,) = (q, v) for n joints, got {x.shape}")
    n_state = x.size
    torque = getattr(controller, "torque", None)
    if torque is None:

        def torque(t: float, x_probe: np.ndarray) -> np.ndarray:
            return controller.evaluate(t, x_probe)[0]

    A = np.empty((n_state // 2, n_state))
    x_probe = x.copy()
    for j in range(n_state):
        x_probe[j] = x[j] + eps
        tau_plus = np.array(torque(t_s, x_probe), dtype=float)  # copies: a law may hand back its own buffer
        x_probe[j] = x[j] - eps
        tau_minus = np.array(torque(t_s, x_probe), dtype=float)
        x_probe[j] = x[j]
        A[:, j] = (tau_plus - tau_minus) / (2.0 * eps)
    return A
