"""The shared plant: one MuJoCo Bolt stepped at 40 kHz, sensed through encoders.

The plant knows nothing of boards: it turns motor torques into motion and
motion into encoder angles. Torque written at tick k drives the step k -> k+1.
"""

from __future__ import annotations

import ctypes
import glob
import os
import pathlib

import mujoco
import numba
import numpy as np
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

from vhfi.dynamics.plant_model import (ACCEL_SENSOR, GYRO_SENSOR, PlantProfile, base_qpos, base_qvel, build_model,
                                       home_qpos, motor_side_joint_slice)
from vhfi.dynamics.robot import BOLT
from vhfi.dynamics.robot_file import RobotFile

# The folder whose code compiled loops that sense the plant inline (boards/jit_cache.py's staleness guard).
DYNAMICS_FOLDER = pathlib.Path(__file__).resolve().parent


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

    def __init__(self, profile: PlantProfile | None = None, urdf_path=None, robot: RobotFile | None = None,
                 payload_kg: float = 0.0):  # fmt: skip
        """robot: a robot file's robot (dynamics/robot_file.py); None is Bolt. payload_kg: see build_model."""
        self.profile = profile or PlantProfile()
        self.robot = BOLT if robot is None else robot
        n = self.robot.n_joints
        self.model = build_model(self.profile, urdf_path, robot=self.robot, payload_kg=payload_kg)
        self.data = mujoco.MjData(self.model)
        b_q, b_v = base_qpos(self.robot), base_qvel(self.robot)
        motor = motor_side_joint_slice(self.profile, n, first=b_q)
        self.encoder_first = motor.start
        self.encoder_res_rad = self.profile.actuator.encoder_rad_per_count
        self.quantize = self.profile.quantized_encoders
        # Views into MjData stay valid for its lifetime: no per-tick allocation.
        self.qpos = self.data.qpos
        self.ctrl = self.data.ctrl
        self.q_link_rad = self.data.qpos[b_q:b_q + n]
        self.v_link_rad_s = self.data.qvel[b_v:b_v + n]
        if self.robot.floating:
            self.base_position_m = self.data.qpos[0:3]  # world frame
            self.base_quat_wxyz = self.data.qpos[3:7]  # world from base
            self.base_omega_rad_s = self.data.qvel[3:6]  # base frame
            self.gyro_rad_s = self._sensor(GYRO_SENSOR)  # base frame, true (the IMU adds noise and bias)
            self.accel_m_s2 = self._sensor(ACCEL_SENSOR)  # specific force, base frame, true
            self.foot_geoms = np.array([mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"{f}_ball")
                                        for f in self.robot.ground.contact_frames])  # fmt: skip
        self.reset()

    def _sensor(self, name: str) -> np.ndarray:
        sid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SENSOR, name)
        adr, dim = self.model.sensor_adr[sid], self.model.sensor_dim[sid]
        return self.data.sensordata[adr:adr + dim]

    @classmethod
    def of_run(cls, cfg) -> "Plant":
        """The plant a RunConfig runs on: its profile, URDF, robot and payload."""
        return cls(cfg.profile, cfg.urdf_path, robot=cfg.robot_file, payload_kg=cfg.payload_kg)

    def reset(self, q_rad: np.ndarray | None = None) -> None:
        """Links at q_rad (the robot's home posture when None), rotors aligned, at rest."""
        mujoco.mj_resetData(self.model, self.data)
        q = np.array(self.robot.home_rad) if q_rad is None else q_rad
        if not self.robot.floating:
            self.data.qpos[:] = home_qpos(self.profile, q)
        else:
            # Level, with the lowest foot ball just touching the ground: the robot then settles on its feet.
            self.data.qpos[:] = home_qpos(self.profile, q, np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
            mujoco.mj_kinematics(self.model, self.data)
            lowest = np.min(self.data.geom_xpos[self.foot_geoms, 2]) - self.robot.ground.foot_radius_m.value
            self.data.qpos[2] = -lowest
        mujoco.mj_forward(self.model, self.data)

    def foot_positions_m(self) -> np.ndarray:
        """(feet, 3) the contact balls' centres in the world [m] (a floating robot's)."""
        return self.data.geom_xpos[self.foot_geoms].copy()

    def foot_normal_forces_n(self) -> np.ndarray:
        """(feet,) the ground's normal force on each contact ball [N], 0 for a foot in the air."""
        forces = np.zeros(self.foot_geoms.size)
        wrench = np.zeros(6)
        for i in range(self.data.ncon):
            contact = self.data.contact[i]
            hit = np.flatnonzero((self.foot_geoms == contact.geom1) | (self.foot_geoms == contact.geom2))
            if hit.size:
                mujoco.mj_contactForce(self.model, self.data, i, wrench)
                forces[hit[0]] += wrench[0]
        return forces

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
    for path in _libmujoco_paths():
        try:
            fn = ctypes.CDLL(path).mj_step
        except OSError:
            continue
        fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        fn.restype = None
        return fn
    return None


def _libmujoco_paths() -> list[str]:
    return sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*")))


def _expose_mj_step_symbol() -> bool:
    """Make libmujoco's symbols visible to numba's linker, so compiled code can call mj_step by name.

    A ctypes function pointer is an address taken at run time, which numba cannot write to its disk cache;
    a call by symbol can be cached, and is resolved again each time a process loads the cached code.
    """
    from llvmlite import binding

    for path in _libmujoco_paths():
        try:
            binding.load_library_permanently(path)
            return True
        except RuntimeError:
            continue
    return False


MJ_STEP_BY_SYMBOL = _expose_mj_step_symbol()


@intrinsic
def mj_step_native(typingctx, m_addr, d_addr):
    """mj_step(mjModel*, mjData*) on raw addresses, called by symbol (needs MJ_STEP_BY_SYMBOL)."""

    def codegen(context, builder, signature, args):
        i64 = ir.IntType(64)  # the two pointers, passed as 64-bit integers (same registers on x86-64 and arm64)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [i64, i64]), "mj_step")
        builder.call(fn, [context.cast(builder, v, t, types.int64) for v, t in zip(args, signature.args)])
        return context.get_dummy_value()

    return types.void(m_addr, d_addr), codegen
