"""Every physical parameter of the emulated Bolt, in one place, with its source.

Values marked ``estimate`` are not published for Bolt; the sensitivity sweep
(``vhfi experiment sensitivity``) shows how much the paper's effect depends on
each of them. All torques, angles and inertias are joint-side (after the 9:1
transmission) unless a name says ``motor``.
"""

from __future__ import annotations

import dataclasses
import math

from vhfi.boards.config import (
    CURRENT_LIMIT_A,
    GEAR_RATIO,
    IMU_STALE_ACTIONS,
    IMU_STALE_S,
    IMU_STALE_SAFE,
    KT_NM_PER_A,
    LAW_TIMEOUT_S,
    SAFE_DAMPING,
    SAFE_MODES,
)

from vhfi.dynamics.errors import ConfigError
from vhfi.schema.rules import is_finite_non_negative, is_finite_positive

# The firmware's numbers (tick, actuator constants behind the torque clamp, watchdog) live in
# boards/config.py with their sources; this module holds the plant's physics and the host link.
HOST_LINK_LATENCY_TICKS = 40  # estimate: 1 ms Pi <-> board link (DESIGN.md default)


@dataclasses.dataclass(frozen=True)
class ActuatorParams:
    """ODRI actuator module (T-Motor Antigravity 4004 + 9:1 belt drive); defaults from boards/config.py."""

    kt_nm_per_a: float = KT_NM_PER_A
    gear_ratio: float = GEAR_RATIO
    current_limit_a: float = CURRENT_LIMIT_A
    rotor_inertia_kgm2: float = 4.5e-6  # motor side; source: ODRI actuator docs
    encoder_counts_per_motor_turn: int = 20_000  # 5000-line quadrature x4; source: ODRI

    def __post_init__(self) -> None:
        for name in ("kt_nm_per_a", "gear_ratio", "current_limit_a", "rotor_inertia_kgm2"):
            _require_positive(self, name)
        if self.encoder_counts_per_motor_turn <= 0:
            raise ConfigError(
                f"encoder_counts_per_motor_turn must be a positive integer, got {self.encoder_counts_per_motor_turn}"
            )

    @property
    def torque_limit_nm(self) -> float:
        """Joint-side torque limit: 12 A * 0.025 Nm/A * 9 = 2.7 Nm."""
        return self.current_limit_a * self.kt_nm_per_a * self.gear_ratio

    @property
    def reflected_inertia_kgm2(self) -> float:
        """Rotor inertia seen at the joint: J_rotor * N^2."""
        return self.rotor_inertia_kgm2 * self.gear_ratio**2

    @property
    def encoder_rad_per_count(self) -> float:
        """Joint-side angle of one motor encoder count."""
        return 2.0 * math.pi / (self.encoder_counts_per_motor_turn * self.gear_ratio)


@dataclasses.dataclass(frozen=True)
class TransmissionParams:
    """Belt between rotor and link, modelled as a spring-damper (joint side)."""

    # estimate: gives a rotor-against-belt mode near 100 Hz, typical of
    # small timing-belt drives; Bolt's belts have no published stiffness.
    belt_stiffness_nm_per_rad: float = 150.0
    # estimate: about 5 % damping ratio on that mode.
    belt_damping_nms_per_rad: float = 0.025

    def __post_init__(self) -> None:
        _require_positive(self, "belt_stiffness_nm_per_rad")
        _require_non_negative(self, "belt_damping_nms_per_rad")


@dataclasses.dataclass(frozen=True)
class FrictionParams:
    """Joint friction, applied on the motor side of the belt (joint units)."""

    coulomb_nm: float = 0.02  # estimate: ~1 % of the torque limit
    viscous_nms_per_rad: float = 0.002  # estimate

    def __post_init__(self) -> None:
        _require_non_negative(self, "coulomb_nm")
        _require_non_negative(self, "viscous_nms_per_rad")


@dataclasses.dataclass(frozen=True)
class SafetyParams:
    """Board watchdog thresholds and the SAFE law, in seconds; the defaults and their sources are
    the firmware's (boards/config.py). RunConfig.firmware_config() turns them into ticks."""

    # None: default_law_timeout_s(the run's controller rate): the uOmodri's 5 ms, or two controller periods.
    law_timeout_s: float | None = None
    # None: PEER_STALE_S, or twice the ring's own delay on a ring long enough to reach it (boards/ring.py).
    peer_stale_s: float | None = None
    # None: the robot file's [safety] value (Bolt's SAFE_DAMPING_NMS_PER_RAD, Solo-12's 0.2), set by RunConfig.
    safe_damping_nms_per_rad: float | None = None
    safe_mode: str = SAFE_DAMPING  # one of boards.config.SAFE_MODES
    # None: the robot file's [safety] value (Bolt's JOINT_VELOCITY_LIMIT_RAD_S), set by RunConfig.
    joint_velocity_limit_rad_s: float | None = None
    # A floating robot's IMU: how old its part of the state may grow, and what a board then does (boards/config.py).
    imu_stale_s: float = IMU_STALE_S
    imu_stale_action: str = IMU_STALE_SAFE  # one of boards.config.IMU_STALE_ACTIONS

    def __post_init__(self) -> None:
        if self.law_timeout_s is not None:
            _require_positive(self, "law_timeout_s")
        if self.joint_velocity_limit_rad_s is not None:
            _require_positive(self, "joint_velocity_limit_rad_s")
        if self.peer_stale_s is not None:
            _require_positive(self, "peer_stale_s")
        if self.safe_damping_nms_per_rad is not None:
            _require_non_negative(self, "safe_damping_nms_per_rad")
        if self.safe_mode not in SAFE_MODES:
            raise ConfigError(f"safe_mode must be one of {', '.join(SAFE_MODES)}, got {self.safe_mode!r}")
        _require_positive(self, "imu_stale_s")
        if self.imu_stale_action not in IMU_STALE_ACTIONS:
            raise ConfigError(f"imu_stale_action must be one of {', '.join(IMU_STALE_ACTIONS)}, got "
                              f"{self.imu_stale_action!r}")  # fmt: skip


def default_law_timeout_s(controller_rate_hz: float) -> float:
    """The boards' law watchdog [s] when a run sets none: the uOmodri's SPI timeout (5 ms), or two controller
    periods for a controller slower than 400 Hz, whose laws are further apart than that (an MPC at 25-200 Hz).
    One late law is tolerated; a second is a lapse."""
    if not is_finite_positive(controller_rate_hz):  # RunConfig refuses such a rate; this must not fail first
        return LAW_TIMEOUT_S
    return max(LAW_TIMEOUT_S, 2.0 / controller_rate_hz)


def _require_positive(obj: object, name: str) -> None:
    value = getattr(obj, name)
    if not is_finite_positive(value):
        raise ConfigError(f"{type(obj).__name__}.{name} must be a finite positive number, got {value!r}")


def _require_non_negative(obj: object, name: str) -> None:
    value = getattr(obj, name)
    if not is_finite_non_negative(value):
        raise ConfigError(f"{type(obj).__name__}.{name} must be a finite number >= 0, got {value!r}")
