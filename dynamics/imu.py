"""The master board's IMU, emulated: gyroscope and accelerometer with noise and bias, and an attitude filter.

Every sample period (1 kHz on Solo-12) it reads the plant's true angular velocity and specific force at the
IMU site (MuJoCo's gyro and accelerometer sensors), adds a constant bias drawn once per run and white noise,
and integrates the gyroscope into an attitude estimate. Every few samples (500 Hz) it corrects the estimate's
roll and pitch toward the accelerometer's gravity direction (a Mahony complementary filter, proportional
gain only, while the accelerometer reads about g) and publishes the estimate of that instant. Yaw is not observable from gravity: it drifts with the gyroscope's bias, as it
does on the robot.

A sample, measured at tick k, reaches the ring's IMU member latency later (ImuSample.arrival_tick). The
rates, noise, bias, latency and gain are the robot file's [imu] estimates (dynamics/robot_file.py).
Deterministic: one seeded generator per run, used in a fixed order.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from vhfi.boards import so3
from vhfi.boards.config import PUBLISH_EVERY_TICKS, PUBLISH_HZ, TICK_HZ
from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.robot_file import ImuSpec

GRAVITY_UP = np.array([0.0, 0.0, 1.0])  # the accelerometer at rest reads +g along the world's up
GRAVITY_M_S2 = 9.81
# The filter trusts the accelerometer's direction only while its magnitude is within this of g: in free fall or
# under an impact the specific force is not gravity (estimate; a usual gate of Mahony-type filters).
GRAVITY_GATE_M_S2 = 0.1 * GRAVITY_M_S2


@dataclasses.dataclass(frozen=True)
class ImuRunParams:
    """A run's choices for a floating robot's IMU ([run.imu], --imu): its noise's seed, and a dropout, a window in
    which its samples do not reach the ring (the IMU itself runs on; what a stale IMU does to the boards is
    imu_stale_action in [run.safety])."""

    seed: int = 0
    dropout_start_s: float = 0.0
    dropout_s: float = 0.0  # 0: no dropout

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"imu seed must be an integer >= 0, got {self.seed!r}", field="imu.seed",
                              value=self.seed, expected="an integer >= 0")  # fmt: skip
        for name in ("dropout_start_s", "dropout_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"imu {name} must be a finite number >= 0 [s], got {value!r}", field=f"imu.{name}",
                                  value=value, expected="a finite number >= 0 [s]")  # fmt: skip

    def sends_at(self, t_s: float) -> bool:
        """Whether the IMU sends the sample it measures at t_s (not within the dropout)."""
        return not (self.dropout_s > 0 and self.dropout_start_s <= t_s < self.dropout_start_s + self.dropout_s)


@dataclasses.dataclass(frozen=True)
class ImuSample:
    """What the IMU sends the ring: the attitude estimate (world from base) and the gyroscope, base frame."""

    stamp_tick: int  # when it was measured
    arrival_tick: int  # when it reaches the ring's IMU member
    quat_wxyz: np.ndarray  # (4,)
    gyro_rad_s: np.ndarray  # (3,)


@dataclasses.dataclass(frozen=True)
class ImuTiming:
    """The IMU's rates and latency in ticks of the 40 kHz firmware clock."""

    sample_every_ticks: int
    attitude_every_samples: int
    latency_ticks: int

    @classmethod
    def of(cls, spec: ImuSpec) -> "ImuTiming":
        period = TICK_HZ / spec.value("sample_rate_hz")
        if abs(period - round(period)) > 1e-9 or round(period) % PUBLISH_EVERY_TICKS:
            # The executors sample the IMU between their 1 ms chunks (the state publications).
            raise ConfigError(f"the IMU's sample rate {spec.value('sample_rate_hz'):g} Hz must divide {PUBLISH_HZ:g} Hz: "
                              "it is sampled between the 1 ms chunks of the state publications")  # fmt: skip
        every = spec.value("sample_rate_hz") / spec.value("attitude_rate_hz")
        return cls(int(round(period)), int(round(every)), int(round(spec.value("latency_s") * TICK_HZ)))


class ImuEmulator:
    """One IMU for one run: call sample() every sample_every_ticks, in tick order."""

    def __init__(self, spec: ImuSpec, seed: int, quat0_wxyz: np.ndarray):
        """quat0_wxyz: the true attitude at the start, where the filter starts (a robot at rest, level or not,
        is found by its accelerometer before it runs)."""
        self.spec = spec
        self.timing = ImuTiming.of(spec)
        self._rng = np.random.default_rng(seed)
        self.gyro_bias_rad_s = spec.value("gyro_bias_rad_s") * self._rng.standard_normal(3)
        self.accel_bias_m_s2 = spec.value("accel_bias_m_s2") * self._rng.standard_normal(3)
        self._dt_s = self.timing.sample_every_ticks / TICK_HZ
        self._estimate = np.array(quat0_wxyz, dtype=float)
        self._published = self._estimate.copy()
        self._samples = 0

    def sample(self, tick: int, gyro_true_rad_s: np.ndarray, accel_true_m_s2: np.ndarray) -> ImuSample:
        """The sample measured at tick from the plant's true readings; advances the filter by one period."""
        spec = self.spec
        gyro = gyro_true_rad_s + self.gyro_bias_rad_s + spec.value("gyro_noise_rad_s") * self._rng.standard_normal(3)
        accel = accel_true_m_s2 + self.accel_bias_m_s2 + spec.value("accel_noise_m_s2") * self._rng.standard_normal(3)
        self._samples += 1
        correct = self._samples % self.timing.attitude_every_samples == 0
        if correct:
            self._published = self._estimate.copy()  # the estimate at this sample's instant, before it integrates on
        omega = gyro
        norm = float(np.linalg.norm(accel))
        if correct and abs(norm - GRAVITY_M_S2) < GRAVITY_GATE_M_S2:
            # The gravity direction the estimate expects in the base frame, against the one measured; the
            # correction runs at the attitude rate, weighted by the samples it stands for: a gain per second.
            expected_up = so3.matrix(self._estimate).T @ GRAVITY_UP
            error = np.cross(accel / norm, expected_up)
            omega = gyro + spec.value("filter_gain_rad_s") * self.timing.attitude_every_samples * error
        self._estimate = so3.compose(self._estimate, so3.exp(omega * self._dt_s))
        self._estimate /= math.sqrt(float(self._estimate @ self._estimate))
        return ImuSample(int(tick), int(tick) + self.timing.latency_ticks, self._published.copy(), gyro)
