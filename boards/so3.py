"""Rotations for the base attitude, compiled: unit quaternions (w, x, y, z) and rotation vectors.

The firmware evaluates a floating robot's law in the chart of its linearization point: θ = Log(q_kᵀ ⊗ q), the
rotation from the law's attitude q_k to the attitude the ring now carries, as a rotation vector [rad]. The
same functions serve Python (the IMU emulator, the linearizer, the controllers' finite differences), so that
every executor computes θ with the same bits.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from vhfi.boards.jit_cache import BOARDS_FOLDER, flush_stale_caches

SMALL_ANGLE_RAD = 1e-8  # below this, exp and log use their series (sin x / x -> 1): no 0 / 0


@numba.njit(cache=True, nogil=True, inline="always")
def _exp(r0, r1, r2):
    """Exp of a rotation vector as the quaternion's (w, x, y, z), scalars in and out: nothing allocated."""
    angle = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    if angle < SMALL_ANGLE_RAD:
        half_sinc = 0.5 - angle * angle / 48.0
    else:
        half_sinc = math.sin(0.5 * angle) / angle
    return math.cos(0.5 * angle), half_sinc * r0, half_sinc * r1, half_sinc * r2


@numba.njit(cache=True, nogil=True, inline="always")
def _log(w, x, y, z):
    """Log of a unit quaternion as a rotation vector, its angle in [0, π] (q and −q are one rotation)."""
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < SMALL_ANGLE_RAD:
        scale = 2.0 / w
    else:
        scale = 2.0 * math.atan2(s, w) / s
    return scale * x, scale * y, scale * z


@numba.njit(cache=True, nogil=True)
def quat_exp(r, out):
    """out = Exp(r): the unit quaternion of the rotation vector r (3,) [rad]."""
    out[0], out[1], out[2], out[3] = _exp(r[0], r[1], r[2])


@numba.njit(cache=True, nogil=True)
def quat_log(q, out):
    """out = Log(q) [rad], the rotation vector of the unit quaternion q, its angle in [0, π]."""
    out[0], out[1], out[2] = _log(q[0], q[1], q[2], q[3])


@numba.njit(cache=True, nogil=True, inline="always")
def relative_rotation(q_k, r):
    """θ = Log(q_k⁻¹ ⊗ Exp(r)) as three scalars: the attitude r (a rotation vector) in the chart at q_k, body frame."""
    bw, bx, by, bz = _exp(r[0], r[1], r[2])
    aw, ax, ay, az = q_k[0], -q_k[1], -q_k[2], -q_k[3]  # q_k⁻¹ of a unit quaternion
    return _log(aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)  # fmt: skip


@numba.njit(cache=True, nogil=True)
def quat_multiply(a, b, out):
    """out = a ⊗ b (Hamilton product, w first); out may not alias a or b."""
    out[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    out[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    out[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    out[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]


def exp(r) -> np.ndarray:
    """Exp(r) as a new quaternion (w, x, y, z)."""
    out = np.empty(4)
    quat_exp(np.asarray(r, dtype=float), out)
    return out


def log(q) -> np.ndarray:
    """Log(q) as a new rotation vector [rad]."""
    out = np.empty(3)
    quat_log(np.asarray(q, dtype=float), out)
    return out


def compose(a, b) -> np.ndarray:
    """a ⊗ b as a new quaternion."""
    out = np.empty(4)
    quat_multiply(np.asarray(a, dtype=float), np.asarray(b, dtype=float), out)
    return out


def inverse(q) -> np.ndarray:
    """q⁻¹ of a unit quaternion (its conjugate)."""
    return np.asarray(q, dtype=float) * np.array([1.0, -1.0, -1.0, -1.0])


def angle_between(a, b) -> float:
    """The angle [rad] of the rotation from a to b, |Log(a⁻¹ ⊗ b)|."""
    return float(np.linalg.norm(log(compose(inverse(a), b))))


def retract(r, theta) -> np.ndarray:
    """The rotation vector of Exp(r) ⊗ Exp(θ): r moved by θ in its own (body) chart."""
    return log(compose(exp(r), exp(theta)))


def right_jacobian_inverse(r) -> np.ndarray:
    """J_r⁻¹(r) (3, 3): Log(Exp(r) Exp(δ)) ≈ r + J_r⁻¹(r) δ, so ∂f/∂δ = ∂f/∂r · J_r⁻¹(r) for a function of r."""
    r = np.asarray(r, dtype=float)
    angle = float(np.linalg.norm(r))
    hat = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    if angle < 1e-6:
        return np.eye(3) + 0.5 * hat + hat @ hat / 12.0
    coefficient = 1.0 / angle**2 - (1.0 + math.cos(angle)) / (2.0 * angle * math.sin(angle))
    return np.eye(3) + 0.5 * hat + coefficient * hat @ hat


def matrix(q) -> np.ndarray:
    """The rotation matrix (world from body) of the unit quaternion q (w, x, y, z)."""
    w, x, y, z = (float(v) for v in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def roll_pitch_yaw(q) -> np.ndarray:
    """(roll, pitch, yaw) [rad] of q, as R = Rz(yaw) Ry(pitch) Rx(roll)."""
    R = matrix(q)
    return np.array([math.atan2(R[2, 1], R[2, 2]), math.asin(max(-1.0, min(1.0, -R[2, 0]))),
                     math.atan2(R[1, 0], R[0, 0])])  # fmt: skip


flush_stale_caches(globals(), (BOARDS_FOLDER,))
