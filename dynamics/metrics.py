"""Tracking and vibration metrics of a run, from its 1 kHz true-state log."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.reference import CircleReference
from vhfi.dynamics.robot import BOLT, pinocchio_model
from vhfi.dynamics.robot_file import RobotFile

# Vibration is what the joints do above 20 Hz: the 1 Hz circle and its first harmonics lie below
# 10 Hz, the rotor–belt mode (~100 Hz) and a held law's chatter (200–500 Hz controller, aliased
# in the 1 kHz log) above. 20 Hz sits a decade above the task, a factor of 5 below the belt mode.
VIBRATION_CUTOFF_HZ = 20.0


@dataclasses.dataclass(frozen=True)
class FootTrack:
    """Each task frame's position and velocity, measured and desired, at the log's samples (F frames)."""

    t_s: np.ndarray
    p_m: np.ndarray  # (T, F, 3) base frame
    p_ref_m: np.ndarray
    pdot_m_s: np.ndarray
    pdot_ref_m_s: np.ndarray

    @property
    def pos_err_m(self) -> np.ndarray:
        """(T,) the task frames' mean position error (Bolt: its one foot's)."""
        return np.linalg.norm(self.p_m - self.p_ref_m, axis=2).mean(axis=1)

    @property
    def vel_err_m_s(self) -> np.ndarray:
        """(T,) the task frames' mean velocity error."""
        return np.linalg.norm(self.pdot_m_s - self.pdot_ref_m_s, axis=2).mean(axis=1)

    @property
    def speed_m_s(self) -> np.ndarray:
        """(T,) the task frames' mean speed."""
        return np.linalg.norm(self.pdot_m_s, axis=2).mean(axis=1)


def foot_track(t_s: np.ndarray, q_rad: np.ndarray, v_rad_s: np.ndarray,
               references: CircleReference | tuple[CircleReference, ...], robot: RobotFile | None = None,
               urdf_path=None) -> FootTrack:  # fmt: skip
    """The task frames' track (robot: Bolt when None); references: one per task frame (one for Bolt)."""
    import pinocchio as pin

    robot = BOLT if robot is None else robot
    references = (references,) if isinstance(references, CircleReference) else tuple(references)
    if len(references) != len(robot.task_frames):
        raise ConfigError(f"robot {robot.name} has task frames {robot.task_frames}; got {len(references)} references")
    model = pinocchio_model(urdf_path, robot=robot)
    data = model.createData()
    fids = [model.getFrameId(f) for f in robot.task_frames]
    T, F = len(t_s), len(fids)
    p = np.zeros((T, F, 3))
    pdot = np.zeros((T, F, 3))
    p_ref = np.zeros((T, F, 3))
    pdot_ref = np.zeros((T, F, 3))
    for i in range(T):
        pin.forwardKinematics(model, data, q_rad[i], v_rad_s[i])
        for k, (fid, reference) in enumerate(zip(fids, references)):
            pin.updateFramePlacement(model, data, fid)
            p[i, k] = data.oMf[fid].translation
            pdot[i, k] = pin.getFrameVelocity(model, data, fid, pin.LOCAL_WORLD_ALIGNED).linear
            p_ref[i, k] = reference.position_m(float(t_s[i]))
            pdot_ref[i, k] = reference.velocity_m_s(float(t_s[i]))
    return FootTrack(t_s, p, p_ref, pdot, pdot_ref)


def run_track(cfg, t_s: np.ndarray, q_rad: np.ndarray, v_rad_s: np.ndarray) -> FootTrack:
    """foot_track for a RunConfig's robot and circles."""
    robot = cfg.robot_file
    model = pinocchio_model(cfg.urdf_path, robot=robot)
    references = CircleReference.for_task_frames(robot, cfg.radius_m, cfg.frequency_hz, cfg.plane, model=model)
    return foot_track(t_s, q_rad, v_rad_s, references, robot, cfg.urdf_path)


PUSH_BASELINE_S = 0.5  # [s] before a push: the error it is measured against
RECOVERY_HOLD_S = 0.1  # [s] recovered: back within the baseline's p95 for this long


def push_response(t_s: np.ndarray, pos_err_m: np.ndarray, start_s: float, end_s: float, scale: float = 1e3,
                  unit: str = "mm") -> dict:  # fmt: skip
    """How a push moved the task frame and how long it took to come back.

    push_baseline_p95_mm: the error's p95 over the PUSH_BASELINE_S before the push; push_peak_err_mm: its
    largest from the push's start to the run's end; push_recovery_s: from the push's end until the error is
    back within the baseline p95 for RECOVERY_HOLD_S (None: never, within the run). Another error (a base
    attitude's [rad]) is reported times scale in its unit: push_peak_err_deg.
    """
    before = pos_err_m[(t_s >= start_s - PUSH_BASELINE_S) & (t_s < start_s)]
    baseline_m = float(np.percentile(before, 95)) if before.size else float("nan")
    after = t_s >= start_s
    peak_m = float(pos_err_m[after].max()) if after.any() else float("nan")
    recovery_s = None
    inside = (pos_err_m <= baseline_m) & (t_s >= end_s)
    hold = int(round(RECOVERY_HOLD_S / np.median(np.diff(t_s)))) if t_s.size > 1 else 1
    for i in np.flatnonzero(inside):
        if i + hold <= inside.size and inside[i:i + hold].all():
            recovery_s = float(t_s[i] - end_s)
            break
    return {f"push_baseline_p95_{unit}": baseline_m * scale, f"push_peak_err_{unit}": peak_m * scale,
            "push_recovery_s": recovery_s}  # fmt: skip


def percentiles(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {"p5": float("nan"), "p50": float("nan"), "p95": float("nan")}
    p5, p50, p95 = np.percentile(values, [5, 50, 95])
    return {"p5": float(p5), "p50": float(p50), "p95": float(p95)}


class _Biquad(NamedTuple):
    """One second-order section, y = (b0 + b1 z⁻¹ + b2 z⁻²) / (1 + a1 z⁻¹ + a2 z⁻²) · x."""

    b0: float
    b1: float
    b2: float
    a1: float
    a2: float


def _butterworth_highpass_sections(sample_hz: float, cutoff_hz: float) -> tuple[_Biquad, ...]:
    """4th-order Butterworth high-pass as two biquads (bilinear transform, prewarped: −3 dB at cutoff_hz)."""
    if not 0.0 < cutoff_hz < sample_hz / 2:
        raise ConfigError(f"cutoff {cutoff_hz} Hz must lie between 0 and the Nyquist rate {sample_hz / 2} Hz")
    K = np.tan(np.pi * cutoff_hz / sample_hz)
    sections = []
    for k in (1, 2):  # the analog prototype's pole pairs: Q = 1 / (2 cos((2k − 1) π / 8))
        inv_q = 2.0 * np.cos((2 * k - 1) * np.pi / 8)
        norm = 1.0 / (1.0 + K * inv_q + K * K)
        sections.append(_Biquad(norm, -2.0 * norm, norm, 2.0 * (K * K - 1.0) * norm, (1.0 - K * inv_q + K * K) * norm))
    return tuple(sections)


def butterworth_highpass(x: np.ndarray, sample_hz: float, cutoff_hz: float = VIBRATION_CUTOFF_HZ) -> np.ndarray:
    """x (T, ...) through a causal 4th-order Butterworth high-pass, column by column.

    The segment is first extended into the past by the parabola fitted to its first 1/cutoff_hz
    seconds, long enough for the filter to settle: a segment cut out of a smooth trajectory then
    starts without a step, and the filter (four zeros at DC) passes no offset, ramp or parabola.
    Only the jerk change where the parabola meets the data leaks through, about
    |x⃛|/(2π f_c)³ for a few ms. Because of the fit, the output is causal only after those first
    1/cutoff_hz seconds: before then, each output depends on every sample of the fit window.
    """
    x = np.asarray(x, dtype=float)
    flat = x.reshape(len(x), -1)
    n_fit = min(len(x), max(3, int(round(sample_hz / cutoff_hz))))
    # 8/f_c ≈ 19 time constants of the slowest pole (1/(2π f_c cos 3π/8) = 21 ms at 20 Hz): start-up residue < 1e-8.
    n_pad = 8 * int(round(sample_hz / cutoff_hz))
    degree = min(2, n_fit - 1)
    coeffs = np.polyfit(np.arange(n_fit, dtype=float), flat[:n_fit], degree) if degree > 0 else flat[:1]
    t_pad = np.arange(-n_pad, 0, dtype=float)
    prefix = sum(c[None, :] * t_pad[:, None] ** (degree - i) for i, c in enumerate(coeffs))
    y = np.vstack([prefix, flat])
    for s in _butterworth_highpass_sections(sample_hz, cutoff_hz):
        y = _biquad(y, s)
    return y[n_pad:].reshape(x.shape)


def _biquad(x: np.ndarray, s: _Biquad) -> np.ndarray:
    # Transposed direct form II, vectorized over the columns.
    y = np.empty_like(x)
    z1 = np.zeros(x.shape[1])
    z2 = np.zeros(x.shape[1])
    for i in range(len(x)):
        xi = x[i]
        yi = s.b0 * xi + z1
        z1 = s.b1 * xi - s.a1 * yi + z2
        z2 = s.b2 * xi - s.a2 * yi
        y[i] = yi
    return y


def vibration_rms(v_rad_s: np.ndarray, sample_hz: float, cutoff_hz: float = VIBRATION_CUTOFF_HZ) -> float:
    """Vibration [rad/s]: RMS of the joint velocities through butterworth_highpass at cutoff_hz.

    Causal after the first 1/cutoff_hz seconds (50 ms at 20 Hz): the past is extended with a parabola
    fitted to those samples, so the outputs before then depend on later samples of that window.
    RMS over samples and joints alike, sqrt(mean over (t, j) of y²): a sine of amplitude a on
    every joint reads a/√2, on one joint of n it reads a/√(2n). NaN under 4 samples.
    """
    v_rad_s = np.asarray(v_rad_s, dtype=float)
    if v_rad_s.shape[0] < 4:
        return float("nan")
    return float(np.sqrt(np.mean(butterworth_highpass(v_rad_s, sample_hz, cutoff_hz) ** 2)))
