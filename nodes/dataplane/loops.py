"""The plant's and a board's 40 kHz loops across processes, compiled, with the tick barrier.

Order per tick k (the one-tick actuation delay lets both sides run at once):

plant:  sense s(k) -> enc[k%2]; PLANT_TICK = k;
        wait DONE_b >= k-1 for every live board; ctrl = tau[(k-1)%2]; mj_step -> s(k+1)
board:  wait PLANT_TICK >= k and predecessor DONE >= k-H; take laws and arm commands
        from the mailbox; board_tick on enc[k%2]; write own columns of tau[k%2]; DONE_b = k

The same board_tick and mj_step as the in-process fused loop, so lockstep
trajectories are bit-identical to it. The plant's loop returns (ticks done,
status, board), the board's its status, so Python can tell a finished run
from a stop or a silent peer.
"""

from __future__ import annotations

import functools
import pathlib

import numba
import numpy as np

from vhfi.boards.jit_cache import BOARDS_FOLDER, flush_stale_caches
from vhfi.boards.state import F_LAW_SEQ, F_LAW_STATE_TICK, F_N_SWAPS, P_PUBLISH
from vhfi.boards.tick import board_tick
from vhfi.dynamics.plant import load_mj_step, sense_encoders

from vhfi.nodes.dataplane.atomics import WAIT_OK, WAIT_STOP, WAIT_TIMEOUT, load_acquire, publish, wait_at_least
from vhfi.nodes.dataplane.layout import DONE0, PLANT_TICK, STOP
from vhfi.nodes.dataplane.mailbox import HALT, LAW_WAITS_GIVEN_UP, READY_APPLY, log_swap, put_sample, take_arms, take_laws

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


# The firmware thread's loop state, kept between calls so a call can resume.
H_K, H_NEXT_DUE, H_WAITING, H_READY_AT_GIVE_UP, H_SWAPS_SEEN = range(5)
RUN_HALTED = 3  # besides WAIT_OK (done), WAIT_STOP (plant stopped), WAIT_TIMEOUT (plant silent)
LAW_WAIT_SLEEPS = 10_000  # lockstep: about 10 s for a due law before running on without it


@numba.njit(nogil=True, cache=True)
def board_run(
    b, k_last, realtime, period, hot, ctr, sleepers, enc, tau, hop,
    ip, fp, jidx, st, q_prev, v_est, known_x, known_tick, tau_cmd, law_A, law_b, pend_A, pend_b, pub_x,
    in_x, in_tick, in_sent, out_x, out_tick, out_sent,
    mb, mb_sleepers, q_meta, q_A, q_b, arm, sample_i, sample_f, swap,
):  # fmt: skip
    """Board b's ticks from hot[H_K] through k_last, on the firmware thread.

    Per tick: wait for the plant's encoders and the predecessor's frame; take
    arm commands and laws from the mailbox; board_tick; write own torque
    columns; DONE_b = k; then log a law swap and hand over the 1 kHz sample.
    Lockstep: before the tick a law is due at (every controller period, L
    ticks after its state), wait until the mailbox has it and an arm command.
    """
    n_boards = jidx.shape[0]
    pred = (b - 1 + n_boards) % n_boards
    j0 = jidx[b, 0]
    j1 = jidx[b, 1]
    publish_every = ip[P_PUBLISH]
    timespec = np.zeros(2, dtype=np.int64)
    k = hot[H_K]
    while k <= k_last:
        if load_acquire(mb, HALT) != 0:
            hot[H_K] = k
            return RUN_HALTED
        status = wait_at_least(ctr, sleepers, PLANT_TICK, k, ctr, STOP, MAX_SLEEPS, timespec)
        if status != WAIT_OK:
            hot[H_K] = k
            return status
        # A dead predecessor must not stall us: its frames go stale instead,
        # which is what the stale-peer watchdog is for.
        if n_boards > 1 and k - hop >= 0 and ctr[DONE0 + n_boards + pred] == 0:
            status = wait_at_least(ctr, sleepers, DONE0 + pred, k - hop, ctr, STOP, MAX_SLEEPS, timespec)
            if status == WAIT_STOP:
                hot[H_K] = k
                return status
        if not realtime and k == hot[H_NEXT_DUE]:
            if hot[H_WAITING]:
                status = wait_at_least(mb, mb_sleepers, READY_APPLY, k, mb, HALT, LAW_WAIT_SLEEPS, timespec)
                if status == WAIT_STOP:
                    hot[H_K] = k
                    return RUN_HALTED
                if status == WAIT_TIMEOUT:
                    # Its sender is gone: run on, and let the law watchdog decide, in
                    # virtual time. Wait again once laws come back.
                    mb[LAW_WAITS_GIVEN_UP] += 1
                    hot[H_WAITING] = 0
                    hot[H_READY_AT_GIVE_UP] = load_acquire(mb, READY_APPLY)
            elif load_acquire(mb, READY_APPLY) != hot[H_READY_AT_GIVE_UP]:
                hot[H_WAITING] = 1
            hot[H_NEXT_DUE] += period
        take_arms(b, k, mb, arm, st)
        take_laws(b, k, realtime, mb, q_meta, q_A, q_b, st, pend_A, pend_b)
        row = k % 2
        board_tick(
            b, k, enc[row], ip, fp, jidx, st, q_prev, v_est, known_x, known_tick, tau_cmd,
            law_A, law_b, pend_A, pend_b, pub_x, in_x, in_tick, in_sent, out_x, out_tick, out_sent,
        )  # fmt: skip
        tau[row, j0] = tau_cmd[b, 0]
        tau[row, j1] = tau_cmd[b, 1]
        publish(ctr, sleepers, DONE0 + b, k)
        if st[b, F_N_SWAPS] != hot[H_SWAPS_SEEN]:
            hot[H_SWAPS_SEEN] = st[b, F_N_SWAPS]
            log_swap(mb, swap, st[b, F_LAW_STATE_TICK], st[b, F_LAW_SEQ], k, timespec)
        if k % publish_every == 0:
            status = put_sample(b, realtime, mb, mb_sleepers, sample_i, sample_f, st, pub_x, tau_cmd, timespec,
                                LAW_WAIT_SLEEPS)  # fmt: skip
            if status != WAIT_OK:
                hot[H_K] = k + 1
                return RUN_HALTED
        k += 1
    hot[H_K] = k
    return WAIT_OK


flush_stale_caches(globals(), (BOARDS_FOLDER, pathlib.Path(__file__).resolve().parent))
