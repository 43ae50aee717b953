"""The shared plant: one MuJoCo Bolt stepped at 40 kHz, sensed through encoders.

The plant knows nothing of boards: it turns motor torques into motion and
motion into encoder angles. Torque written at tick k drives the step k -> k+1.
"""

from __future__ import annotations

import ctypes
import glob
import os

import mujoco
import numba
import numpy as np

from vhfi.dynamics.plant_model import PlantProfile, build_model, home_qpos, motor_side_joint_slice
from vhfi.dynamics.robot import N_JOINTS, Q_HOME_RAD


@numba.njit(cache=True)
def sense_encoders(qpos, first, res_rad, quantize, enc_out):
    """Encoder angles, joint side: floor(θ / resolution) counts, as an incremental encoder."""
    for j in range(enc_out.shape[0]):
        theta = qpos[first + j]
        if quantize:
            enc_out[j] = np.floor(theta / res_rad) * res_rad
        else:
            enc_out[j] = theta


class Plant:
    """MuJoCo model + data of one profile, with views fixed at construction."""

    def __init__(self, profile: PlantProfile | None = None, urdf_path=None):
        self.profile = profile or PlantProfile()
        self.model = build_model(self.profile, urdf_path)
        self.data = mujoco.MjData(self.model)
        motor = motor_side_joint_slice(self.profile)
        self.encoder_first = motor.start
        self.encoder_res_rad = self.profile.actuator.encoder_rad_per_count
        self.quantize = self.profile.quantized_encoders
        # Views into MjData stay valid for its lifetime: no per-tick allocation.
        self.qpos = self.data.qpos
        self.ctrl = self.data.ctrl
        self.q_link_rad = self.data.qpos[:N_JOINTS]
        self.v_link_rad_s = self.data.qvel[:N_JOINTS]
        self.reset()

    def reset(self, q_rad: np.ndarray = Q_HOME_RAD) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = home_qpos(self.profile, q_rad)
        mujoco.mj_forward(self.model, self.data)

    def sense(self, enc_out_rad: np.ndarray) -> None:
        sense_encoders(self.qpos, self.encoder_first, self.encoder_res_rad, self.quantize, enc_out_rad)

    def step(self, tau_nm: np.ndarray) -> None:
        """Apply motor torques for one tick and advance."""
        self.ctrl[:] = tau_nm
        mujoco.mj_step(self.model, self.data)

    @property
    def addresses(self) -> tuple[int, int]:
        """Raw mjModel*/mjData* for the compiled loop."""
        return self.model._address, self.data._address


def load_mj_step():
    """mj_step from libmujoco through ctypes, callable from compiled code, or None."""
    here = os.path.dirname(mujoco.__file__)
    for path in sorted(glob.glob(os.path.join(here, "libmujoco.so*"))):
        try:
            fn = ctypes.CDLL(path).mj_step
        except OSError:
            continue
        fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        fn.restype = None
        return fn
    return None
