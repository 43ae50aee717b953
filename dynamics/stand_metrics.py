"""A floating robot's run, judged: base attitude tracking, feet that lift or slip, and laws whose contact state
changed before the next one came. From the executors' 1 kHz log of the true base and feet (BaseLog)."""

from __future__ import annotations

import math

import numpy as np

from vhfi.boards import so3
from vhfi.boards.config import PUBLISH_EVERY_TICKS
from vhfi.dynamics.attitude_reference import AttitudeReference
from vhfi.dynamics.metrics import percentiles

SLIP_M = 1e-3  # [m] a foot that moved this far on the ground from where it stood has slipped
CONTACT_N = 1e-6  # [N] a foot pressed by less has lifted


def attitude_error_rad(t_s: np.ndarray, quat_wxyz: np.ndarray, reference: AttitudeReference) -> np.ndarray:
    """(T,) the angle of the rotation from the reference R*(t) to the true attitude [rad]."""
    return np.array([so3.angle_between(reference.sample(float(t)).quat_wxyz, q) for t, q in zip(t_s, quat_wxyz)])


def contact_of(foot_force_n: np.ndarray) -> np.ndarray:
    """(T, feet) True where a foot presses on the ground."""
    return foot_force_n > CONTACT_N


def feet_record(foot_m: np.ndarray, foot_force_n: np.ndarray, window: np.ndarray) -> dict:
    """Feet that lifted (lost contact at least once) or slipped (moved SLIP_M on the ground) within window."""
    contact = contact_of(foot_force_n[window])
    start = foot_m[window][0, :, :2]
    slip_m = np.linalg.norm(foot_m[window][:, :, :2] - start, axis=2).max(axis=0)
    return {"feet_lifted": int(np.sum(~contact.all(axis=0))), "foot_lift_samples": int(np.sum(~contact)),
            "feet_slipped": int(np.sum(slip_m > SLIP_M)), "max_slip_mm": float(slip_m.max() * 1e3)}  # fmt: skip


def contact_mismatch(foot_force_n: np.ndarray, period_ticks: int, latency_ticks: int, window: np.ndarray) -> dict:
    """How many laws saw the contact state change between their linearization point and the next law's arrival:
    a law built at state tick t_k is active from t_k + L to t_k + T + L; its point's contact set is the one at
    t_k. Counted over the laws whose lives lie within window (1 kHz samples)."""
    contact = contact_of(foot_force_n)
    every = period_ticks // PUBLISH_EVERY_TICKS  # log samples per controller period
    reach = max(1, math.ceil((period_ticks + latency_ticks) / PUBLISH_EVERY_TICKS))
    laws, changed = 0, 0
    for i in range(0, contact.shape[0] - reach, every):
        if not window[i]:
            continue
        laws += 1
        changed += int(np.any(contact[i + 1:i + reach + 1] != contact[i]))
    return {"laws_judged": laws, "laws_contact_changed": changed,
            "laws_contact_changed_share": changed / laws if laws else float("nan")}  # fmt: skip


def stand_record(t_s: np.ndarray, base, reference: AttitudeReference, window: np.ndarray, period_ticks: int,
                 latency_ticks: int) -> dict:  # fmt: skip
    """The record's floating-robot part: attitude error [deg] percentiles, feet, contact changes, IMU error."""
    err = attitude_error_rad(t_s, base.quat_wxyz, reference)
    imu_err = np.array([so3.angle_between(so3.exp(theta), q) for theta, q in zip(base.imu_theta_rad, base.quat_wxyz)])
    return {
        "att_err_deg": percentiles(np.degrees(err[window])),
        "imu_att_err_deg": percentiles(np.degrees(imu_err[window])),
        "base_height_m": percentiles(base.position_m[window, 2]),
        **feet_record(base.foot_m, base.foot_force_n, window),
        **contact_mismatch(base.foot_force_n, period_ticks, latency_ticks, window),
    }
