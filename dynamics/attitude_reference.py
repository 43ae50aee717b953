"""A base attitude reference: a sinusoid about the base's roll or pitch axis, the feet staying put."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from vhfi.boards import so3
from vhfi.dynamics.errors import ConfigError

AXES = {"roll": 0, "pitch": 1}


@dataclasses.dataclass(frozen=True)
class AttitudeSample:
    """R*(t) and its rates, the rates in the reference's own (body) frame."""

    quat_wxyz: np.ndarray  # world from reference
    omega_rad_s: np.ndarray  # (3,)
    alpha_rad_s2: np.ndarray  # (3,)


@dataclasses.dataclass(frozen=True)
class AttitudeReference:
    """R*(t) = Exp(φ(t) e_axis), φ(t) = amplitude · sin(2π f t): level at t = 0."""

    axis: str = "roll"
    amplitude_rad: float = math.radians(10.0)
    frequency_hz: float = 0.5

    def __post_init__(self) -> None:
        if self.axis not in AXES:
            raise ConfigError(f"attitude axis must be one of {', '.join(AXES)}, got {self.axis!r}")
        if not (math.isfinite(self.amplitude_rad) and 0 <= self.amplitude_rad < math.pi / 2):
            raise ConfigError(f"attitude amplitude must be in [0, pi/2) rad, got {self.amplitude_rad!r}")
        if not (math.isfinite(self.frequency_hz) and self.frequency_hz >= 0):
            raise ConfigError(f"attitude frequency must be a finite number >= 0 [Hz], got {self.frequency_hz!r}")

    def angle_rad(self, t_s: float) -> float:
        return self.amplitude_rad * math.sin(2.0 * math.pi * self.frequency_hz * t_s)

    def sample(self, t_s: float) -> AttitudeSample:
        w = 2.0 * math.pi * self.frequency_hz
        phase = w * t_s
        e = np.zeros(3)
        e[AXES[self.axis]] = 1.0
        return AttitudeSample(quat_wxyz=so3.exp(self.amplitude_rad * math.sin(phase) * e),
                              omega_rad_s=self.amplitude_rad * w * math.cos(phase) * e,
                              alpha_rad_s2=-self.amplitude_rad * w * w * math.sin(phase) * e)  # fmt: skip
