"""The fused 40 kHz loop: encoders, all boards and mj_step in one compiled call.

It runs the very same ``boards_tick`` as the fleet's board processes and the
same ``mj_step`` as the fleet's plant (called by symbol, so no Python runs
between ticks and the loop is cached on disk). ``step_python`` is the reference it must equal bit for
bit; a test holds both to that.
"""

from __future__ import annotations

import pathlib
from typing import NamedTuple

import numba
import numpy as np

from vhfi.boards.tick import boards_tick

from vhfi.boards.jit_cache import BOARDS_FOLDER, flush_stale_caches
from vhfi.dynamics.plant import DYNAMICS_FOLDER, MJ_STEP_BY_SYMBOL, Plant, mj_step_native, sense_encoders


class PlantHandles(NamedTuple):
    """What a compiled loop needs of a Plant: raw mjModel*/mjData* for mj_step, the encoder model, and a floating
    robot's IMU site readings (views of MjData's sensordata; empty on a stand)."""

    m_addr: int
    d_addr: int
    qpos: np.ndarray
    ctrl: np.ndarray
    encoder_first: int  # qpos index of the first motor-side joint
    encoder_res_rad: float
    quantize: bool
    gyro_rad_s: np.ndarray  # (3,) or (0,)
    accel_m_s2: np.ndarray  # (3,) or (0,)

    @classmethod
    def of(cls, plant: Plant) -> "PlantHandles":
        m_addr, d_addr = plant.addresses
        floating = plant.robot.floating
        return cls(m_addr=m_addr, d_addr=d_addr, qpos=plant.qpos, ctrl=plant.ctrl, encoder_first=plant.encoder_first,
                   encoder_res_rad=plant.encoder_res_rad, quantize=plant.quantize,
                   gyro_rad_s=plant.gyro_rad_s if floating else np.zeros(0),
                   accel_m_s2=plant.accel_m_s2 if floating else np.zeros(0))  # fmt: skip


class FusedBuffers(NamedTuple):
    """The fused loop's per-joint vectors, allocated once."""

    enc_rad: np.ndarray  # encoder angles of this tick
    tau_new_nm: np.ndarray  # torque the boards computed this tick
    tau_hold_nm: np.ndarray  # torque the plant applies during this tick


@numba.njit(cache=True)
def _run_segment(k0, n_ticks, p, io, local, mem):
    """Ticks k0..k0+n-1 of PlantHandles p and the boards ``local`` of FirmwareMemory mem."""
    ctrl, tau_hold = p.ctrl, io.tau_hold_nm
    for k in range(k0, k0 + n_ticks):
        sense_encoders(p.qpos, p.encoder_first, p.encoder_res_rad, p.quantize, io.enc_rad)
        boards_tick(local, k, io.enc_rad, io.tau_new_nm, mem)
        # One-tick actuation delay: the step k -> k+1 uses τ from tick k-1.
        for j in range(ctrl.shape[0]):
            ctrl[j] = tau_hold[j]
        mj_step_native(p.m_addr, p.d_addr)
        for j in range(ctrl.shape[0]):
            tau_hold[j] = io.tau_new_nm[j]


def _compiled_loop():
    """The segment loop, cached on disk (it calls mj_step by symbol); None: the Python reference only."""
    return _run_segment if MJ_STEP_BY_SYMBOL else None


class FusedLoop:
    """Drives a Plant and a BoardBank holding every board, tick by tick."""

    def __init__(self, plant: Plant, bank, use_compiled: bool = True):
        self.plant = plant
        self.bank = bank
        n = plant.ctrl.shape[0]
        self.io = FusedBuffers(enc_rad=np.zeros(n), tau_new_nm=np.zeros(n), tau_hold_nm=np.zeros(n))
        self.enc_rad, self.tau_new_nm, self.tau_hold_nm = self.io.enc_rad, self.io.tau_new_nm, self.io.tau_hold_nm
        self._handles = PlantHandles.of(plant)
        self._run = _compiled_loop() if use_compiled else None

    @property
    def compiled(self) -> bool:
        return self._run is not None

    def run(self, k0: int, n_ticks: int) -> None:
        """Ticks k0 .. k0 + n_ticks - 1."""
        if self._run is None:
            self.step_python(k0, n_ticks)
            return
        self._run(k0, n_ticks, self._handles, self.io, self.bank.local_ids, self.bank.mem)

    def step_python(self, k0: int, n_ticks: int) -> None:
        """The same tick with one Python call per part; the reference for tests."""
        p = self.plant
        for k in range(k0, k0 + n_ticks):
            p.sense(self.enc_rad)
            self.bank.tick(k, self.enc_rad, self.tau_new_nm)
            p.step(self.tau_hold_nm)
            self.tau_hold_nm[:] = self.tau_new_nm


flush_stale_caches(globals(), (BOARDS_FOLDER, DYNAMICS_FOLDER, pathlib.Path(__file__).resolve().parent))
