"""The plant's and a board's 40 kHz loops across processes, compiled, with the tick barrier.

Order per tick k (the one-tick actuation delay lets both sides run at once):

plant:  sense s(k) -> enc[k%2]; PLANT_TICK = k;
        wait DONE_b >= k-1 for every live board; ctrl = tau[(k-1)%2]; mj_step -> s(k+1)
board:  wait PLANT_TICK >= k and predecessor DONE >= k-H;
        board_tick on enc[k%2]; write own columns of tau[k%2]; DONE_b = k

The same board_tick and mj_step as the in-process fused loop, so lockstep
trajectories are bit-identical to it. Each loop returns (ticks done, status)
so Python can tell a finished chunk from a stop or a silent peer.
"""

from __future__ import annotations

import functools

import numba
import numpy as np

from vhfi.boards.tick import board_tick
from vhfi.dynamics.plant import load_mj_step, sense_encoders

from .atomics import WAIT_OK, publish, wait_at_least
from .layout import DONE0, PLANT_TICK, STOP

MAX_SLEEPS = 1000  # about a second of sleeping before reporting a silent peer


@functools.cache
def plant_loop():
    mj_step = load_mj_step()

    @numba.njit(nogil=True)
    def run(k0, n_ticks, m_addr, d_addr, qpos, ctrl, enc_first, enc_res, quantize, ctr, sleepers, enc, tau, live):
        """Ticks k0..k0+n-1 with the boards whose live[b] is 1."""
        timespec = np.zeros(2, dtype=np.int64)
        for k in range(k0, k0 + n_ticks):
            row = k % 2
            sense_encoders(qpos, enc_first, enc_res, quantize, enc[row])
            publish(ctr, sleepers, PLANT_TICK, k)
            if k > 0:
                for b in range(live.shape[0]):
                    if live[b]:
                        status = wait_at_least(ctr, sleepers, DONE0 + b, k - 1, ctr, STOP, MAX_SLEEPS, timespec)
                        if status != WAIT_OK:
                            return k - k0, status, b
                prev = (k - 1) % 2
                for j in range(ctrl.shape[0]):
                    ctrl[j] = tau[prev, j]
            else:
                for j in range(ctrl.shape[0]):
                    ctrl[j] = 0.0
            mj_step(m_addr, d_addr)
        return n_ticks, WAIT_OK, -1

    return run


@numba.njit(nogil=True)
def board_loop(
    b, k0, n_ticks, ctr, sleepers, enc, tau, hop,
    ip, fp, jidx, st, q_prev, v_est, known_x, known_tick, tau_cmd, law_A, law_b, pend_A, pend_b, pub_x,
    in_x, in_tick, in_sent, out_x, out_tick, out_sent,
):  # fmt: skip
    """Board b's ticks k0..k0+n-1; returns (ticks done, wait status)."""
    n_boards = jidx.shape[0]
    pred = (b - 1 + n_boards) % n_boards
    j0 = jidx[b, 0]
    j1 = jidx[b, 1]
    timespec = np.zeros(2, dtype=np.int64)
    for k in range(k0, k0 + n_ticks):
        status = wait_at_least(ctr, sleepers, PLANT_TICK, k, ctr, STOP, MAX_SLEEPS, timespec)
        if status != WAIT_OK:
            return k - k0, status
        # A dead predecessor must not stall us: its frames go stale instead,
        # which is what the stale-peer watchdog is for.
        if n_boards > 1 and k - hop >= 0 and ctr[DONE0 + n_boards + pred] == 0:
            status = wait_at_least(ctr, sleepers, DONE0 + pred, k - hop, ctr, STOP, MAX_SLEEPS, timespec)
            if status == 1:
                return k - k0, status
        row = k % 2
        board_tick(
            b, k, enc[row], ip, fp, jidx, st, q_prev, v_est, known_x, known_tick, tau_cmd,
            law_A, law_b, pend_A, pend_b, pub_x, in_x, in_tick, in_sent, out_x, out_tick, out_sent,
        )  # fmt: skip
        tau[row, j0] = tau_cmd[b, 0]
        tau[row, j1] = tau_cmd[b, 1]
        publish(ctr, sleepers, DONE0 + b, k)
    return n_ticks, WAIT_OK
