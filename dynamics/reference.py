"""A task frame's circular reference p*(t) and its first three time derivatives (Bolt's right foot by default)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from vhfi.dynamics.errors import ConfigError, ModelError
from vhfi.dynamics.robot import BOLT, RIGHT_FOOT_FRAME, pinocchio_model
from vhfi.dynamics.robot_file import RobotFile

# Each plane's in-plane axes (e1, e2) in the base frame; the circle starts at
# centre + radius * e1 and turns from e1 towards e2.
PLANE_AXES: dict[str, tuple[int, int]] = {"xz": (0, 2), "yz": (1, 2), "xy": (0, 1)}


@dataclasses.dataclass(frozen=True)
class CircleReference:
    """Circle p*(t) = c + r (cos ωt e1 + sin ωt e2), ω = 2π f, in the base (= world) frame."""

    radius_m: float = 0.04
    frequency_hz: float = 1.0
    plane: str = "xz"
    center_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not _is_real(self.radius_m) or not (math.isfinite(self.radius_m) and self.radius_m > 0):
            raise ConfigError(f"radius_m must be a finite number > 0 [m], got {self.radius_m!r}")
        if not _is_real(self.frequency_hz) or not (math.isfinite(self.frequency_hz) and self.frequency_hz >= 0):
            raise ConfigError(f"frequency_hz must be a finite number >= 0 [Hz], got {self.frequency_hz!r}")
        if not isinstance(self.plane, str) or self.plane not in PLANE_AXES:
            raise ConfigError(f"plane must be one of {', '.join(repr(p) for p in PLANE_AXES)}, got {self.plane!r}")
        try:
            center = np.asarray(self.center_m, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"center_m must be 3 finite numbers [m], got {self.center_m!r}") from exc
        if center.shape != (3,) or not np.all(np.isfinite(center)):
            raise ConfigError(f"center_m must be 3 finite numbers [m], got {self.center_m!r}")
        # Stored as a tuple of floats so the value stays hashable and immutable.
        object.__setattr__(self, "center_m", tuple(float(c) for c in center))
        object.__setattr__(self, "radius_m", float(self.radius_m))
        object.__setattr__(self, "frequency_hz", float(self.frequency_hz))
        i1, i2 = PLANE_AXES[self.plane]
        basis = np.zeros((2, 3))
        basis[0, i1] = 1.0
        basis[1, i2] = 1.0
        basis.setflags(write=False)
        object.__setattr__(self, "_basis", basis)

    @classmethod
    def through_home_foot(
        cls,
        radius_m: float = 0.04,
        frequency_hz: float = 1.0,
        plane: str = "xz",
        model=None,
    ) -> CircleReference:
        """Bolt's circle: its start p*(0) is the right foot at Q_HOME_RAD (centre = foot_home − r·e1)."""
        return cls.through_home_frame(RIGHT_FOOT_FRAME, BOLT, radius_m, frequency_hz, plane, model=model)

    @classmethod
    def through_home_frame(
        cls,
        frame: str,
        robot: RobotFile,
        radius_m: float = 0.04,
        frequency_hz: float = 1.0,
        plane: str = "xz",
        model=None,
    ) -> CircleReference:
        """Circle whose start p*(0) is robot's task frame at its home posture (centre = frame_home − r·e1)."""
        probe = cls(radius_m=radius_m, frequency_hz=frequency_hz, plane=plane)
        model = model if model is not None else pinocchio_model(robot=robot)
        if not model.existFrame(frame):
            raise ModelError(f"robot {robot.name}'s model has no frame {frame!r} to put a circle through")
        frame_home_m = _frame_position_m(model, frame, np.array(robot.home_rad))
        center_m = frame_home_m - probe.radius_m * probe.axis_e1
        return cls(radius_m=radius_m, frequency_hz=frequency_hz, plane=plane, center_m=tuple(center_m))

    @classmethod
    def for_task_frames(cls, robot: RobotFile, radius_m: float = 0.04, frequency_hz: float = 1.0,
                        plane: str = "xz", model=None) -> tuple["CircleReference", ...]:  # fmt: skip
        """A circle through each of robot's task frames at home, in the robot file's order."""
        model = model if model is not None else pinocchio_model(robot=robot)
        return tuple(cls.through_home_frame(f, robot, radius_m, frequency_hz, plane, model=model)
                     for f in robot.task_frames)  # fmt: skip

    @property
    def omega_rad_s(self) -> float:
        """Angular rate ω = 2π f [rad/s]."""
        return 2.0 * math.pi * self.frequency_hz

    @property
    def axis_e1(self) -> np.ndarray:
        """First in-plane unit axis (read-only): the direction of p*(0) − centre."""
        return self._basis[0]

    @property
    def axis_e2(self) -> np.ndarray:
        """Second in-plane unit axis (read-only): the direction of ṗ*(0)."""
        return self._basis[1]

    def sample(self, t_s: float) -> np.ndarray:
        """(3, 3) rows p* [m], ṗ* [m/s], p̈* [m/s^2] at time t_s; a new array each call."""
        i1, i2 = PLANE_AXES[self.plane]
        w = self.omega_rad_s
        r = self.radius_m
        c = math.cos(w * t_s)
        s = math.sin(w * t_s)
        # Plain floats and one array build: half the cost of the vector form at 500 Hz.
        rows = [list(self.center_m), [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
        rows[0][i1] += r * c
        rows[0][i2] += r * s
        rows[1][i1] = -r * w * s
        rows[1][i2] = r * w * c
        rows[2][i1] = -r * w * w * c
        rows[2][i2] = -r * w * w * s
        return np.array(rows)

    def position_m(self, t_s: float) -> np.ndarray:
        """p*(t) [m]."""
        return self.sample(t_s)[0]

    def positions_m(self, t_s: np.ndarray) -> np.ndarray:
        """(T, 3) p*(t) [m] at each of T times: an MPC's horizon at once."""
        phase = self.omega_rad_s * np.asarray(t_s, dtype=float)
        return (np.asarray(self.center_m) + self.radius_m * np.cos(phase)[:, None] * self._basis[0]
                + self.radius_m * np.sin(phase)[:, None] * self._basis[1])  # fmt: skip

    def velocity_m_s(self, t_s: float) -> np.ndarray:
        """ṗ*(t) [m/s]."""
        return self.sample(t_s)[1]

    def acceleration_m_s2(self, t_s: float) -> np.ndarray:
        """p̈*(t) [m/s^2]."""
        return self.sample(t_s)[2]

    def jerk_m_s3(self, t_s: float) -> np.ndarray:
        """p⃛*(t) [m/s^3]: what a law's time term needs of the reference (an ID's ∂τ/∂t)."""
        w = self.omega_rad_s
        phase = w * t_s
        return self.radius_m * w**3 * (math.sin(phase) * self._basis[0] - math.cos(phase) * self._basis[1])


def _is_real(value: object) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def _frame_position_m(model, frame_name: str, q: np.ndarray) -> np.ndarray:
    import pinocchio as pin

    data = model.createData()
    pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
    return np.array(data.oMf[model.getFrameId(frame_name)].translation)
