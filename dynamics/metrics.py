"""Tracking and vibration metrics of a run, from its 1 kHz true-state log."""

from __future__ import annotations

import dataclasses

import numpy as np

from .reference import CircleReference
from .robot import RIGHT_FOOT_FRAME, pinocchio_model

VIBRATION_CUTOFF_HZ = 20.0


@dataclasses.dataclass(frozen=True)
class FootTrack:
    """Right-foot position and velocity, measured and desired, at the log's samples."""

    t_s: np.ndarray
    p_m: np.ndarray  # (T, 3) base frame
    p_ref_m: np.ndarray
    pdot_m_s: np.ndarray
    pdot_ref_m_s: np.ndarray

    @property
    def pos_err_m(self) -> np.ndarray:
        return np.linalg.norm(self.p_m - self.p_ref_m, axis=1)

    @property
    def vel_err_m_s(self) -> np.ndarray:
        return np.linalg.norm(self.pdot_m_s - self.pdot_ref_m_s, axis=1)


def foot_track(t_s: np.ndarray, q_rad: np.ndarray, v_rad_s: np.ndarray, reference: CircleReference) -> FootTrack:
    import pinocchio as pin

    model = pinocchio_model()
    data = model.createData()
    fid = model.getFrameId(RIGHT_FOOT_FRAME)
    T = len(t_s)
    p = np.zeros((T, 3))
    pdot = np.zeros((T, 3))
    p_ref = np.zeros((T, 3))
    pdot_ref = np.zeros((T, 3))
    for i in range(T):
        pin.forwardKinematics(model, data, q_rad[i], v_rad_s[i])
        pin.updateFramePlacement(model, data, fid)
        p[i] = data.oMf[fid].translation
        pdot[i] = pin.getFrameVelocity(model, data, fid, pin.LOCAL_WORLD_ALIGNED).linear
        p_ref[i] = reference.position_m(float(t_s[i]))
        pdot_ref[i] = reference.velocity_m_s(float(t_s[i]))
    return FootTrack(t_s, p, p_ref, pdot, pdot_ref)


def percentiles(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {"p5": float("nan"), "p50": float("nan"), "p95": float("nan")}
    p5, p50, p95 = np.percentile(values, [5, 50, 95])
    return {"p5": float(p5), "p50": float(p50), "p95": float(p95)}


def highpass_rms(v_rad_s: np.ndarray, sample_hz: float, cutoff_hz: float = VIBRATION_CUTOFF_HZ) -> float:
    """RMS over all joints of the velocity content above cutoff_hz (FFT brick-wall)."""
    if v_rad_s.shape[0] < 4:
        return float("nan")
    centred = v_rad_s - v_rad_s.mean(axis=0)
    spectrum = np.fft.rfft(centred, axis=0)
    freqs = np.fft.rfftfreq(v_rad_s.shape[0], d=1.0 / sample_hz)
    spectrum[freqs < cutoff_hz] = 0.0
    high = np.fft.irfft(spectrum, n=v_rad_s.shape[0], axis=0)
    return float(np.sqrt(np.mean(high**2)))
