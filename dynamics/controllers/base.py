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


def torque_of(controller):
    """τ(t_s, x) of a controller: its torque when it has one (τ without A), else the τ of its evaluate."""
    torque = getattr(controller, "torque", None)
    if torque is not None:
        return torque
    return lambda t_s, x_probe: controller.evaluate(t_s, x_probe)[0]


def central_difference_in_time(torque, t_s: float, step_s: float) -> np.ndarray:
    """∂τ/∂t ≈ (τ(t + h) − τ(t − h)) / 2h for torque(t) -> τ (copied: a law may hand back its own buffer)."""
    later = np.array(torque(t_s + step_s), dtype=float)
    earlier = np.array(torque(t_s - step_s), dtype=float)
    return (later - earlier) / (2.0 * step_s)


def finite_difference_jacobian(
    controller: TorqueController, t_s: float, x: np.ndarray, eps: float = 1e-6
) -> np.ndarray:
    """A = ∂τ/∂x by central differences of τ (2·n_state evaluations).

    Uses ``controller.torque(t_s, x)`` when the controller has it (τ without A), else ``evaluate``. A floating
    robot's controller names its ``state_layout`` (boards/state_layout.py): its θ columns are then moved in
    the attitude's own chart, so that they are ∂τ/∂θ about the attitude of x.
    """
    from vhfi.boards.state_layout import layout_of

    if not (np.isfinite(eps) and eps > 0):
        raise ConfigError(f"eps must be a finite number > 0, got {eps!r}")
    x = np.array(x, dtype=float)
    if x.ndim != 1 or x.size == 0:
        raise ConfigError(f"x must have shape (2n,) = (q, v) for n joints, got {x.shape}")
    layout = layout_of(controller, x.size)
    torque = torque_of(controller)
    A = np.empty((layout.n_joints, x.size))
    for j in range(x.size):
        tau_plus = np.array(torque(t_s, layout.perturbed(x, j, eps)), dtype=float)  # copies: a law may hand back its own buffer
        tau_minus = np.array(torque(t_s, layout.perturbed(x, j, -eps)), dtype=float)
        A[:, j] = (tau_plus - tau_minus) / (2.0 * eps)
    return A
