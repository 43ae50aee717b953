"""The fused 40 kHz loop: encoders, all boards and mj_step in one compiled call.

It runs the very same ``boards_tick`` as the fleet's board processes and the
same ``mj_step`` as the fleet's plant (called through ctypes, so no Python
runs between ticks). ``step_python`` is the reference it must equal bit for
bit; a test holds both to that.
"""

from __future__ import annotations

import functools

import numba
import numpy as np

from vhfi.boards.tick import boards_tick

from vhfi.dynamics.plant import Plant, load_mj_step, sense_encoders


@functools.cache
def _compiled_loop():
    mj_step = load_mj_step()
    if mj_step is None:
        return None

    @numba.njit
    def run(
        k0, n_ticks, m_addr, d_addr, qpos, ctrl, enc_first, enc_res, quantize,
        enc, tau_new, tau_hold, local,
        ip, fp, jidx, st, q_prev, v_est, known_x, known_tick, tau_cmd,
        law_A, law_b, pend_A, pend_b, link_x, link_tick, link_sent, pub_x,
    ):  # fmt: skip
        for k in range(k0, k0 + n_ticks):
            sense_encoders(qpos, enc_first, enc_res, quantize, enc)
            boards_tick(
                local, k, enc, tau_new,
                ip, fp, jidx, st, q_prev, v_est, known_x, known_tick, tau_cmd,
                law_A, law_b, pend_A, pend_b, link_x, link_tick, link_sent, pub_x,
            )  # fmt: skip
            # One-tick actuation delay: the step k -> k+1 uses τ from tick k-1.
            for j in range(ctrl.shape[0]):
                ctrl[j] = tau_hold[j]
            mj_step(m_addr, d_addr)
            for j in range(ctrl.shape[0]):
                tau_hold[j] = tau_new[j]

    return run


class FusedLoop:
    """Drives a Plant and a BoardBank holding every board, tick by tick."""

    def __init__(self, plant: Plant, bank, use_compiled: bool = True):
        self.plant = plant
        self.bank = bank
        n = plant.ctrl.shape[0]
        self.enc_rad = np.zeros(n)
        self.tau_new_nm = np.zeros(n)
        self.tau_hold_nm = np.zeros(n)  # what the plant applies during this tick
        self._run = _compiled_loop() if use_compiled else None

    @property
    def compiled(self) -> bool:
        return self._run is not None

    def run(self, k0: int, n_ticks: int) -> None:
        """Ticks k0 .. k0 + n_ticks - 1."""
        if self._run is None:
            self.step_python(k0, n_ticks)
            return
        p = self.plant
        m_addr, d_addr = p.addresses
        self._run(
            k0, n_ticks, m_addr, d_addr, p.qpos, p.ctrl, p.encoder_first, p.encoder_res_rad, p.quantize,
            self.enc_rad, self.tau_new_nm, self.tau_hold_nm, self.bank.local_ids, *self.bank.tick_args,
        )  # fmt: skip

    def step_python(self, k0: int, n_ticks: int) -> None:
        """The same tick with one Python call per part; the reference for tests."""
        p = self.plant
        for k in range(k0, k0 + n_ticks):
            p.sense(self.enc_rad)
            self.bank.tick(k, self.enc_rad, self.tau_new_nm)
            p.step(self.tau_hold_nm)
            self.tau_hold_nm[:] = self.tau_new_nm
