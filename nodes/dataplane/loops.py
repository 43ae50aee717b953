"""The plant's and a board's 40 kHz loops across processes, compiled, with the tick barrier.

Order per tick k (the one-tick actuation delay lets both sides run at once):

plant:  sense s(k) -> enc[k%2]; PLANT_TICK = k;
        wait DONE_m >= k-1 for every live member; ctrl = tau[(k-1)%2]; mj_step -> s(k+1);
        a floating robot's IMU site readings -> imu_raw[(k+1)%2]
board:  wait PLANT_TICK >= k and predecessor DONE >= k-H; hand the mailbox's laws and arm
        commands to the stager; board_tick on enc[k%2]; write own columns of tau[k%2]; DONE_b = k
imu:    (a floating robot's last ring member, dataplane/imu_loop.py) wait as a board does; measure and
        stage its samples; imu_tick; DONE_M-1 = k

The same board_tick and mj_step as the in-process fused loop, so lockstep
trajectories are bit-identical to it. The plant's loop returns (ticks done,
status, board), the board's its status, so Python can tell a finished run
from a stop or a silent peer.
"""

from __future__ import annotations

import pathlib

import numba
import numpy as np

from vhfi.boards.jit_cache import BOARDS_FOLDER, flush_stale_caches
from vhfi.boards.state import (
    F_LAW_SEQ,
    F_LAW_STATE_TICK,
    F_MODE,
    F_N_SWAPS,
    F_PUB_TICK,
    F_REASON,
    P_HOP,
    P_N_MEMBERS,
    P_PUBLISH,
)
from vhfi.boards.tick import board_tick
from vhfi.dynamics.errors import ModelError
from vhfi.dynamics.plant import DYNAMICS_FOLDER, MJ_STEP_BY_SYMBOL, mj_step_native, sense_encoders

from vhfi.nodes.dataplane.atomics import WAIT_OK, WAIT_STOP, WAIT_TIMEOUT, load_acquire, publish, wait_at_least
from vhfi.nodes.dataplane.layout import DONE0, PLANT_TICK, STOP
from vhfi.nodes.dataplane.mailbox import HALT, LAW_WAITS_GIVEN_UP, READY_APPLY, log_swap, put_sample, take_arms, take_laws

MAX_SLEEPS = 1000  # about a second of sleeping before reporting a silent peer


@numba.njit(nogil=True, cache=True)
def _plant_run(k0, n_ticks, p, shm, live):
    """Ticks k0..k0+n-1 of PlantHandles p over the PlantShm shm, with the ring members whose live[m] is 1."""
    ctr, sleepers, enc, tau, ctrl, imu_raw = shm.ctr, shm.sleepers, shm.enc, shm.tau, p.ctrl, shm.imu_raw
    timespec = np.zeros(2, dtype=np.int64)
    for k in range(k0, k0 + n_ticks):
        row = k % 2
        sense_encoders(p.qpos, p.encoder_first, p.encoder_res_rad, p.quantize, enc[row])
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
        mj_step_native(p.m_addr, p.d_addr)
        # What the IMU site measured over this step, for the IMU member's sample at tick k (none on a stand).
        for c in range(p.gyro_rad_s.shape[0]):
            imu_raw[(k + 1) % 2, c] = p.gyro_rad_s[c]
            imu_raw[(k + 1) % 2, 3 + c] = p.accel_m_s2[c]
    return n_ticks, WAIT_OK, -1


def plant_loop():
    """The plant's compiled loop (cached on disk: it calls mj_step by symbol)."""
    if not MJ_STEP_BY_SYMBOL:
        raise ModelError("libmujoco's symbols could not be exposed to numba (no libmujoco.so* beside the mujoco "
                         "package?): the plant's 40 kHz loop cannot call mj_step")
    return _plant_run


@numba.njit(nogil=True, cache=True)
def wait_for_tick(k, mb_ctr, pred, n_members, hop, ctr, sleepers, timespec):
    """A ring member's wait before tick k: its mailbox's halt, the plant's encoders of k, then the predecessor's
    frame of k − H.

    WAIT_OK; RUN_HALTED when asked to stop; the plant's WAIT_STOP or WAIT_TIMEOUT (a silent plant). A predecessor
    that is silent or dead must not stall us: its frames go stale instead, which is what the stale-peer watchdog
    is for."""
    if load_acquire(mb_ctr, HALT) != 0:
        return RUN_HALTED
    status = wait_at_least(ctr, sleepers, PLANT_TICK, k, ctr, STOP, MAX_SLEEPS, timespec)
    if status != WAIT_OK:
        return status
    if n_members > 1 and k - hop >= 0 and ctr[DONE0 + n_members + pred] == 0:
        if wait_at_least(ctr, sleepers, DONE0 + pred, k - hop, ctr, STOP, MAX_SLEEPS, timespec) == WAIT_STOP:
            return WAIT_STOP
    return WAIT_OK


# The firmware thread's loop state, kept between calls so a call can resume (one record, by field name).
RUN_STATE = np.dtype([
    ("k", "<i8"),  # the next tick to run
    ("next_due", "<i8"),  # lockstep: the next tick a law is due at
    ("waiting", "<i8"),  # 1 while lockstep waits for due laws; 0 once it gave up on a silent sender
    ("ready_at_give_up", "<i8"),  # READY_APPLY when it gave up: waiting resumes once that moves
    ("swaps_seen", "<i8"),  # F_N_SWAPS already logged
    ("law_wait_sleeps", "<i8"),  # lockstep: futex sleeps (about 1 ms each) for a due law before running on
])  # fmt: skip
RUN_HALTED = 3  # besides WAIT_OK (done), WAIT_STOP (plant stopped), WAIT_TIMEOUT (plant silent)
LAW_WAIT_SLEEPS = 10_000  # about 10 s: the sample hand-over's bound, and the default law wait (RunConfig)


def new_run_state(first_due_tick: int, law_wait_sleeps: int = LAW_WAIT_SLEEPS) -> np.ndarray:
    """A board's loop state before its first tick: the first law is due at first_due_tick (L); lockstep
    waits up to law_wait_sleeps sleeps of about 1 ms for a due law (RunConfig.lockstep_law_wait_s)."""
    state = np.zeros(1, dtype=RUN_STATE)
    state["law_wait_sleeps"] = law_wait_sleeps
    state["next_due"] = first_due_tick
    state["waiting"] = 1
    state["ready_at_give_up"] = -2  # READY_APPLY starts at -1: never equal before a give-up
    return state


@numba.njit(nogil=True, cache=True)
def board_run(b, k_last, realtime, period, state, plant, fw, inl, outl, mb):
    """Board b's ticks from state[0].k through k_last, on the firmware thread.

    ``state`` is a RUN_STATE record array of one, ``plant`` the PlantShm,
    ``fw`` the FirmwareMemory, ``inl``/``outl`` the RingLinks from the
    predecessor and to the successor, ``mb`` the MailboxMemory.

    Per tick: wait for the plant's encoders and the predecessor's frame; take
    arm commands and laws from the mailbox; board_tick; write own torque
    columns; DONE_b = k; then log a law swap and hand over the 1 kHz sample.
    Lockstep: before the tick a law is due at (every controller period, L
    ticks after its state), wait until the mailbox has it and an arm command.
    """
    run = state[0]
    ctr, sleepers, enc, tau = plant.ctr, plant.sleepers, plant.enc, plant.tau
    st = fw.status
    mbc = mb.ctr
    n_members = fw.int_params[P_N_MEMBERS]
    pred = (b - 1 + n_members) % n_members
    hop = fw.int_params[P_HOP]
    j0 = fw.joint_index[b, 0]
    j1 = fw.joint_index[b, 1]
    publish_every = fw.int_params[P_PUBLISH]
    timespec = np.zeros(2, dtype=np.int64)
    k = run.k
    while k <= k_last:
        status = wait_for_tick(k, mbc, pred, n_members, hop, ctr, sleepers, timespec)
        if status != WAIT_OK:
            run.k = k
            return status
        if not realtime and k == run.next_due:
            if run.waiting:
                status = wait_at_least(mbc, mb.sleepers, READY_APPLY, k, mbc, HALT, run.law_wait_sleeps, timespec)
                if status == WAIT_STOP:
                    run.k = k
                    return RUN_HALTED
                if status == WAIT_TIMEOUT:
                    # Its sender is gone: run on, and let the law watchdog decide, in
                    # virtual time. Wait again once laws come back.
                    mbc[LAW_WAITS_GIVEN_UP] += 1
                    run.waiting = 0
                    run.ready_at_give_up = load_acquire(mbc, READY_APPLY)
            elif load_acquire(mbc, READY_APPLY) != run.ready_at_give_up:
                run.waiting = 1
            run.next_due += period
        take_arms(b, k, mb, fw)
        take_laws(b, k, realtime, mb, fw)
        row = k % 2
        board_tick(b, k, enc[row], fw, inl, outl)
        tau[row, j0] = fw.tau_cmd_nm[b, 0]
        tau[row, j1] = fw.tau_cmd_nm[b, 1]
        publish(ctr, sleepers, DONE0 + b, k)
        if st[b, F_N_SWAPS] != run.swaps_seen:
            run.swaps_seen = st[b, F_N_SWAPS]
            log_swap(mb, st[b, F_LAW_STATE_TICK], st[b, F_LAW_SEQ], k, timespec)
        if k % publish_every == 0:
            status = put_sample(mb, realtime, st[b, F_PUB_TICK], st[b, F_MODE], st[b, F_REASON], st[b, F_LAW_SEQ],
                                fw.pub_x[b], fw.tau_cmd_nm[b], timespec, LAW_WAIT_SLEEPS)  # fmt: skip
            if status != WAIT_OK:
                run.k = k + 1
                return RUN_HALTED
        k += 1
    run.k = k
    return WAIT_OK


flush_stale_caches(globals(), (BOARDS_FOLDER, DYNAMICS_FOLDER, pathlib.Path(__file__).resolve().parent))
