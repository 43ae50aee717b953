"""The MPC controller's problem: horizon, node step, iterations per call and cost weights ([run.mpc], --mpc).

Kept apart from the controller (controllers/mpc.py) so that reading a RunConfig never imports crocoddyl.
"""

from __future__ import annotations

import dataclasses

from vhfi.dynamics.errors import ConfigError
from vhfi.schema.rules import is_finite_non_negative, is_finite_positive, is_int_at_least


@dataclasses.dataclass(frozen=True)
class MpcParams:
    """A receding-horizon foot-circle problem, solved by crocoddyl's FDDP from a warm start at every call.

    Each of the horizon's nodes costs, per task frame, the squared distance of the frame to its circle's point
    at that node's time; the state's distance to the home posture at rest; and the torque's distance to
    gravity compensation. The terminal node has the first two.
    """

    horizon_nodes: int = 20  # running nodes; the horizon spans horizon_nodes * node_dt_s
    node_dt_s: float = 0.01  # [s] one node's integration step (semi-implicit Euler)
    iterations: int = 1  # FDDP iterations per call, from the previous solution shifted in time
    first_iterations: int = 100  # at construction, at home at rest: the first warm start
    frame_weight: float = 1e3  # [1/m^2] per task frame: squared position error
    posture_weight: float = 1.0  # [1/rad^2] q − q_home
    velocity_weight: float = 0.1  # [s^2/rad^2] v
    torque_weight: float = 1.0  # [1/Nm^2] τ − g(q)
    terminal_factor: float = 10.0  # the terminal node's weights are the running ones times this
    armature: bool = True  # the model knows the rotors' reflected inertia (the robot file's actuator)

    def __post_init__(self) -> None:
        for name in ("horizon_nodes", "iterations", "first_iterations"):
            if not is_int_at_least(getattr(self, name), 1):
                raise ConfigError(f"mpc {name} must be an integer >= 1, got {getattr(self, name)!r}",
                                  field=f"mpc.{name}", value=getattr(self, name), expected="an integer >= 1")  # fmt: skip
        if not is_finite_positive(self.node_dt_s):
            raise ConfigError(f"mpc node_dt_s must be a finite number > 0 [s], got {self.node_dt_s!r}",
                              field="mpc.node_dt_s", value=self.node_dt_s, expected="a finite number > 0 [s]")  # fmt: skip
        for name in ("frame_weight", "posture_weight", "velocity_weight", "torque_weight", "terminal_factor"):
            value = getattr(self, name)
            if not is_finite_non_negative(value):
                raise ConfigError(f"mpc {name} must be a finite number >= 0, got {value!r}",
                                  field=f"mpc.{name}", value=value, expected="a finite number >= 0")  # fmt: skip
        if self.frame_weight == 0:
            raise ConfigError("mpc frame_weight is 0: the MPC would not track its circles",
                              field="mpc.frame_weight", value=0, expected="a finite number > 0")  # fmt: skip
        if not isinstance(self.armature, bool):
            raise ConfigError(f"mpc armature must be true or false, got {self.armature!r}",
                              field="mpc.armature", value=self.armature, expected="true or false")  # fmt: skip

    @property
    def horizon_s(self) -> float:
        return self.horizon_nodes * self.node_dt_s
