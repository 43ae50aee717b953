"""The feedback state x, column by column: x = (q, v) on a stand, x = (θ, q, ω, v) on the ground.

A floating robot's base enters through its IMU: θ [rad] the base attitude, ω [rad/s] its angular velocity in
the base frame (what a gyroscope measures). The base's position and linear velocity are not measured (no
motion capture) and are not in x. θ is a rotation vector in a chart of SO(3):

- where a state is measured (the IMU, the ring, a controller's input) θ is Log(R), the chart at the identity;
- in a law, θ is Log(R_kᵀ R), the chart at the law's own linearization attitude R_k, so that A·x + b is a
  first-order expansion on SO(3) (the firmware moves θ into it, boards/so3.py); at x_k that θ is 0.

Finite differences of a controller move θ in the same chart (``perturbed``), so that A's θ columns are
∂τ/∂θ about R_k.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from vhfi.boards import so3
from vhfi.schema.errors import ConfigError

BASE_DOF = 3  # θ and ω: three each


@dataclasses.dataclass(frozen=True)
class StateLayout:
    """Where each quantity sits in x, for n_joints joints with or without the IMU's base columns."""

    n_joints: int
    floating: bool = False

    @classmethod
    def for_state(cls, n_state: int, floating: bool = False) -> "StateLayout":
        """The layout of an x of n_state entries; a ConfigError when none fits."""
        n_joints = n_state // 2 - (BASE_DOF if floating else 0)
        if n_state % 2 or n_joints < 1:
            kind = "(θ, q, ω, v)" if floating else "(q, v)"
            raise ConfigError(f"x must have shape (2n{' + 6' if floating else ''},) = {kind} for n joints, got "
                              f"({n_state},)")  # fmt: skip
        return cls(n_joints, floating)

    @property
    def n_base(self) -> int:
        return BASE_DOF if self.floating else 0

    @property
    def n_position(self) -> int:
        """Entries of the position half (θ, q)."""
        return self.n_base + self.n_joints

    @property
    def n_state(self) -> int:
        return 2 * self.n_position

    @property
    def theta(self) -> slice:
        return slice(0, self.n_base)

    @property
    def q(self) -> slice:
        return slice(self.n_base, self.n_position)

    @property
    def omega(self) -> slice:
        return slice(self.n_position, self.n_position + self.n_base)

    @property
    def v(self) -> slice:
        return slice(self.n_position + self.n_base, self.n_state)

    def q_column(self, joint: int) -> int:
        return self.n_base + joint

    def v_column(self, joint: int) -> int:
        return self.n_position + self.n_base + joint

    def imu_columns(self) -> np.ndarray:
        """The θ and ω columns (none on a stand)."""
        return np.r_[np.arange(self.theta.start, self.theta.stop), np.arange(self.omega.start, self.omega.stop)]

    def in_law_chart(self, x: np.ndarray) -> np.ndarray:
        """x as a law at x reads it: θ = 0 (its own chart), the rest unchanged."""
        chart = np.array(x, dtype=float)
        chart[self.theta] = 0.0
        return chart

    def perturbed(self, x: np.ndarray, column: int, step: float) -> np.ndarray:
        """x moved by step along one column: θ in its own body chart (R Exp(step e_i)), the rest additively."""
        probe = np.array(x, dtype=float)
        if column < self.n_base:
            delta = np.zeros(BASE_DOF)
            delta[column] = step
            probe[self.theta] = so3.retract(probe[self.theta], delta)
        else:
            probe[column] += step
        return probe


def layout_of(controller, n_state: int) -> StateLayout:
    """A controller's layout: its own state_layout when it has one (a floating robot's), else (q, v)."""
    layout = getattr(controller, "state_layout", None)
    return StateLayout.for_state(n_state) if layout is None else layout
