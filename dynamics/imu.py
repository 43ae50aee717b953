"""The master board's IMU, emulated: gyroscope and accelerometer with noise and bias, and an attitude filter.

Every sample period (1 kHz on Solo-12) it reads the plant's true angular velocity and specific force at the
IMU site (MuJoCo's gyro and accelerometer sensors), adds a constant bias drawn once per run and white noise,
and integrates the gyroscope into an attitude estimate. Every few samples (500 Hz) it corrects the estimate's
roll and pitch toward the accelerometer's gravity direction (a Mahony complementary filter, proportional
gain only, while the accelerometer reads about g) and publishes the estimate of that instant. Yaw is not observable from gravity: it drifts with the gyroscope's bias, as it
does on the robot.

A sample, measured at tick k, reaches the ring's IMU member latency later (ImuSample.arrival_tick). The
rates, noise, bias, latency and gain are the robot file's [imu] estimates (dynamics/robot_file.py).
Deterministic: one seeded generator per run, used in a fixed order (the biases, then six normals per sample).

The filter's step is compiled (``imu_measure``), as the master board's firmware is: the in-process executor
calls it through ImuEmulator, the fleet's IMU node from its 40 kHz loop, so both give the same bits.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
from typing import NamedTuple

import numba
import numpy as np

from vhfi.boards.config import PUBLISH_EVERY_TICKS, PUBLISH_HZ, TICK_HZ
from vhfi.boards.jit_cache import BOARDS_FOLDER, flush_stale_caches
from vhfi.boards.so3 import _exp
from vhfi.boards.state import IMU_SAMPLE
from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.robot_file import ImuSpec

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


# The constants of ImuFilter.params, by index: noise scales, the gain per correction [rad/s · samples], the samples
# per attitude correction, the sample period [s].
IF_GYRO_NOISE, IF_ACCEL_NOISE, IF_GAIN_PER_CORRECTION, IF_EVERY, IF_DT_S = range(5)


class ImuFilter(NamedTuple):
    """The emulator's state and constants, as the compiled step takes them."""

    estimate: np.ndarray  # (4,) world from base, integrated every sample
    published: np.ndarray  # (4,) the estimate at the last attitude instant: what the samples carry
    count: np.ndarray  # (1,) int64: samples measured so far
    bias: np.ndarray  # (6,) gyroscope [rad/s] (3), accelerometer [m/s²] (3), drawn once per run
    params: np.ndarray  # (5,) by the IF_* indices


@numba.njit(cache=True, nogil=True)
def imu_measure(f, noise, gyro_true, accel_true, out):
    """One sample from the true readings and six standard normals (gyroscope's, then accelerometer's): out
    (IMU_SAMPLE,) = the published attitude (w, x, y, z), then the measured ω [rad/s]. Advances the filter."""
    p = f.params
    gyro0 = gyro_true[0] + f.bias[0] + p[IF_GYRO_NOISE] * noise[0]
    gyro1 = gyro_true[1] + f.bias[1] + p[IF_GYRO_NOISE] * noise[1]
    gyro2 = gyro_true[2] + f.bias[2] + p[IF_GYRO_NOISE] * noise[2]
    a0 = accel_true[0] + f.bias[3] + p[IF_ACCEL_NOISE] * noise[3]
    a1 = accel_true[1] + f.bias[4] + p[IF_ACCEL_NOISE] * noise[4]
    a2 = accel_true[2] + f.bias[5] + p[IF_ACCEL_NOISE] * noise[5]
    f.count[0] += 1
    e = f.estimate
    correct = f.count[0] % int(p[IF_EVERY]) == 0
    if correct:
        for c in range(4):
            f.published[c] = e[c]  # the estimate at this sample's instant, before it integrates on
    w0, w1, w2 = gyro0, gyro1, gyro2
    norm = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if correct and abs(norm - GRAVITY_M_S2) < GRAVITY_GATE_M_S2:
        # The world's up seen in the base frame (Rᵀ e_z, the third row of R) against the measured gravity
        # direction; the correction runs at the attitude rate, weighted by the samples it stands for.
        ux = 2.0 * (e[1] * e[3] - e[0] * e[2])
        uy = 2.0 * (e[2] * e[3] + e[0] * e[1])
        uz = 1.0 - 2.0 * (e[1] * e[1] + e[2] * e[2])
        n0, n1, n2 = a0 / norm, a1 / norm, a2 / norm
        gain = p[IF_GAIN_PER_CORRECTION]
        w0 += gain * (n1 * uz - n2 * uy)
        w1 += gain * (n2 * ux - n0 * uz)
        w2 += gain * (n0 * uy - n1 * ux)
    dt = p[IF_DT_S]
    bw, bx, by, bz = _exp(w0 * dt, w1 * dt, w2 * dt)
    aw, ax, ay, az = e[0], e[1], e[2], e[3]
    qw = aw * bw - ax * bx - ay * by - az * bz
    qx = aw * bx + ax * bw + ay * bz - az * by
    qy = aw * by - ax * bz + ay * bw + az * bx
    qz = aw * bz + ax * by - ay * bx + az * bw
    scale = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    e[0], e[1], e[2], e[3] = qw * scale, qx * scale, qy * scale, qz * scale
    for c in range(4):
        out[c] = f.published[c]
    out[4], out[5], out[6] = gyro0, gyro1, gyro2


class ImuEmulator:
    """One IMU for one run: call sample() every sample_every_ticks, in tick order."""

    def __init__(self, spec: ImuSpec, seed: int, quat0_wxyz: np.ndarray):
        """quat0_wxyz: the true attitude at the start, where the filter starts (a robot at rest, level or not,
        is found by its accelerometer before it runs)."""
        self.spec = spec
        self.timing = ImuTiming.of(spec)
        self._rng = np.random.default_rng(seed)
        gyro_bias = spec.value("gyro_bias_rad_s") * self._rng.standard_normal(3)
        accel_bias = spec.value("accel_bias_m_s2") * self._rng.standard_normal(3)
        every = self.timing.attitude_every_samples
        params = np.zeros(5)
        params[IF_GYRO_NOISE] = spec.value("gyro_noise_rad_s")
        params[IF_ACCEL_NOISE] = spec.value("accel_noise_m_s2")
        params[IF_GAIN_PER_CORRECTION] = spec.value("filter_gain_rad_s") * every
        params[IF_EVERY] = every
        params[IF_DT_S] = self.timing.sample_every_ticks / TICK_HZ
        quat0 = np.array(quat0_wxyz, dtype=float)
        self.filter = ImuFilter(estimate=quat0.copy(), published=quat0.copy(), count=np.zeros(1, dtype=np.int64),
                                bias=np.concatenate([gyro_bias, accel_bias]), params=params)  # fmt: skip

    def noise(self, n_samples: int) -> np.ndarray:
        """The next n_samples samples' standard normals (n_samples, 6), as sample() would draw them: for a loop
        that runs the filter without Python (the fleet's IMU node)."""
        return self._rng.standard_normal((n_samples, 6))

    def sample(self, tick: int, gyro_true_rad_s: np.ndarray, accel_true_m_s2: np.ndarray) -> ImuSample:
        """The sample measured at tick from the plant's true readings; advances the filter by one period."""
        out = np.empty(IMU_SAMPLE)
        imu_measure(self.filter, self._rng.standard_normal(6), np.asarray(gyro_true_rad_s, dtype=float),
                    np.asarray(accel_true_m_s2, dtype=float), out)  # fmt: skip
        return ImuSample(int(tick), int(tick) + self.timing.latency_ticks, out[:4].copy(), out[4:].copy())


flush_stale_caches(globals(), (BOARDS_FOLDER, pathlib.Path(__file__).resolve().parent))
