"""One uOmodri tick, compiled: encoders, ring, law swap, watchdog, τ = A·x + b.

Written once and called by every executor. Per board and per tick (DESIGN.md,
"Board firmware"):

1. sample the two encoders and update the velocity estimate;
2. take the frame the predecessor sent H ticks ago, keep the newest state of
   every board, and send the successor what this board now knows;
3. swap in a pending law at its apply tick, run the watchdog;
4. every D ticks compute τ_rows = A_rows·x + b_rows + ḃ_rows·(t − t_k) (or the
   SAFE law), clamp to the current limit and hold it. The executor applies it
   one tick later. ḃ is the law's time term, zero unless the run asks for it;
   t_k is the tick of the state the law was built from.
"""

from __future__ import annotations

import numba

from vhfi.boards.jit_cache import BOARDS_FOLDER, flush_stale_caches
from vhfi.boards.state import (
    ARM_ARM,
    ARM_DISARM,
    ARM_NONE,
    ARMED,
    F_ARM_REQ,
    F_ARM_TICK,
    F_INIT,
    F_LAST_SWAP,
    F_LAST_TICK,
    F_LAW_ACTIVE,
    F_LAW_SEQ,
    F_LAW_STATE_TICK,
    F_MODE,
    F_N_LATCH,
    F_N_SATURATED,
    F_N_SWAPS,
    F_PEND_APPLY,
    F_PEND_SEQ,
    F_PEND_STATE_TICK,
    F_PEND_VALID,
    F_PUB_TICK,
    F_REASON,
    F_SAFE_TICK,
    IDLE,
    P_ALPHA,
    P_DECIMATION,
    P_DT,
    P_HOP,
    P_LAW_TIMEOUT,
    P_N_BOARDS,
    P_PEER_STALE,
    P_PUBLISH,
    P_SAFE_KD,
    P_SAFE_ZERO,
    P_TAU_MAX,
    P_V_LIMIT,
    REASON_DISARMED,
    REASON_LAW_TIMEOUT,
    REASON_LIMIT,
    REASON_NONE,
    REASON_STALE_PEER,
    SAFE,
    RingLink,
)


@numba.njit(cache=True)
def board_tick(b, k, enc_rad, mem, inl, outl):
    """Advance board ``b`` through tick ``k``; enc_rad holds every joint's encoder angle.

    ``mem`` is the FirmwareMemory, ``inl`` the RingLink from the ring
    predecessor, ``outl`` the RingLink to the successor.
    """
    ip, fp, jidx, st = mem.int_params, mem.float_params, mem.joint_index, mem.status
    q_prev, v_est, known_x, known_tick = mem.q_prev_rad, mem.v_est_rad_s, mem.known_x, mem.known_tick
    tau_cmd, law_A, law_b, pend_A, pend_b, pub_x = mem.tau_cmd_nm, mem.law_A, mem.law_b, mem.pend_A, mem.pend_b, mem.pub_x
    law_b_dot, pend_b_dot = mem.law_b_dot, mem.pend_b_dot
    in_x, in_tick, in_sent = inl.x, inl.tick, inl.sent
    out_x, out_tick, out_sent = outl.x, outl.tick, outl.sent
    n_boards = ip[P_N_BOARDS]
    hop = ip[P_HOP]
    n = known_x.shape[1] // 2
    j0 = jidx[b, 0]
    j1 = jidx[b, 1]

    # 1. Encoders and velocity (first-order low-pass of the difference).
    qa = enc_rad[j0]
    qb = enc_rad[j1]
    if st[b, F_INIT] == 0:
        q_prev[b, 0] = qa
        q_prev[b, 1] = qb
        st[b, F_INIT] = 1
    alpha = fp[P_ALPHA]
    inv_dt = 1.0 / fp[P_DT]
    v_est[b, 0] += alpha * ((qa - q_prev[b, 0]) * inv_dt - v_est[b, 0])
    v_est[b, 1] += alpha * ((qb - q_prev[b, 1]) * inv_dt - v_est[b, 1])
    q_prev[b, 0] = qa
    q_prev[b, 1] = qb
    known_x[b, j0] = qa
    known_x[b, j1] = qb
    known_x[b, n + j0] = v_est[b, 0]
    known_x[b, n + j1] = v_est[b, 1]
    known_tick[b, b] = k

    # 2. Ring: merge the predecessor's frame sent at k - H, then send ours.
    if n_boards > 1:
        n_slots = in_sent.shape[0]
        slot_r = (k - hop) % n_slots
        if in_sent[slot_r] == k - hop:
            for src in range(n_boards):
                stamp = in_tick[slot_r, src]
                if src != b and stamp > known_tick[b, src]:
                    s0 = jidx[src, 0]
                    s1 = jidx[src, 1]
                    known_x[b, s0] = in_x[slot_r, s0]
                    known_x[b, s1] = in_x[slot_r, s1]
                    known_x[b, n + s0] = in_x[slot_r, n + s0]
                    known_x[b, n + s1] = in_x[slot_r, n + s1]
                    known_tick[b, src] = stamp
        slot_w = k % n_slots
        # Stamp last: a reader that sees out_sent == k sees the whole frame.
        out_sent[slot_w] = -1
        for s in range(2 * n):
            out_x[slot_w, s] = known_x[b, s]
        for src in range(n_boards):
            out_tick[slot_w, src] = known_tick[b, src]
        out_sent[slot_w] = k

    if k % ip[P_PUBLISH] == 0:
        pub_x[b, 0] = qa
        pub_x[b, 1] = qb
        pub_x[b, 2] = v_est[b, 0]
        pub_x[b, 3] = v_est[b, 1]
        st[b, F_PUB_TICK] = k

    # 3. Arm requests, the double-buffered swap, the watchdog.
    changed = False
    req = st[b, F_ARM_REQ]
    if k < st[b, F_ARM_TICK]:
        req = ARM_NONE  # an arm request waits for its tick
    if req == ARM_ARM:
        # Re-arming never revives an old law: b was computed for an old state.
        st[b, F_MODE] = ARMED
        st[b, F_REASON] = REASON_NONE
        st[b, F_LAW_ACTIVE] = 0
        st[b, F_LAST_SWAP] = k
        changed = True
    elif req == ARM_DISARM:
        st[b, F_MODE] = IDLE
        st[b, F_REASON] = REASON_DISARMED
        st[b, F_LAW_ACTIVE] = 0
        changed = True
    if req != ARM_NONE:
        st[b, F_ARM_REQ] = ARM_NONE

    if st[b, F_PEND_VALID] == 1 and k >= st[b, F_PEND_APPLY]:
        for r in range(2):
            law_b[b, r] = pend_b[b, r]
            law_b_dot[b, r] = pend_b_dot[b, r]
            for s in range(2 * n):
                law_A[b, r, s] = pend_A[b, r, s]
        st[b, F_PEND_VALID] = 0
        st[b, F_LAW_ACTIVE] = 1
        st[b, F_LAST_SWAP] = k
        st[b, F_LAW_SEQ] = st[b, F_PEND_SEQ]
        st[b, F_LAW_STATE_TICK] = st[b, F_PEND_STATE_TICK]
        st[b, F_N_SWAPS] += 1
        # The new law is first evaluated on the decimation grid, like any other.

    if st[b, F_MODE] == ARMED:
        reason = REASON_NONE
        if k - st[b, F_LAST_SWAP] > ip[P_LAW_TIMEOUT]:
            reason = REASON_LAW_TIMEOUT
        else:
            for src in range(n_boards):
                if src != b and k - known_tick[b, src] > ip[P_PEER_STALE]:
                    reason = REASON_STALE_PEER
        if reason == REASON_NONE:
            v_lim = fp[P_V_LIMIT]
            if abs(v_est[b, 0]) > v_lim or abs(v_est[b, 1]) > v_lim:
                reason = REASON_LIMIT
        if reason != REASON_NONE:
            st[b, F_MODE] = SAFE
            st[b, F_REASON] = reason
            st[b, F_SAFE_TICK] = k
            st[b, F_N_LATCH] += 1
            changed = True

    # 4. Torque, every D ticks, or at once when the mode just changed.
    if changed or k % ip[P_DECIMATION] == 0:
        if st[b, F_MODE] == ARMED and st[b, F_LAW_ACTIVE] == 1:
            # b + ḃ (t − t_k): with no time term ḃ = 0 and this is b, bit for bit.
            since_s = (k - st[b, F_LAW_STATE_TICK]) * fp[P_DT]
            t0 = law_b[b, 0] + law_b_dot[b, 0] * since_s
            t1 = law_b[b, 1] + law_b_dot[b, 1] * since_s
            for s in range(2 * n):
                t0 += law_A[b, 0, s] * known_x[b, s]
                t1 += law_A[b, 1, s] * known_x[b, s]
        elif ip[P_SAFE_ZERO] == 1:
            t0 = 0.0
            t1 = 0.0
        else:
            t0 = -fp[P_SAFE_KD] * v_est[b, 0]
            t1 = -fp[P_SAFE_KD] * v_est[b, 1]
        tau_max = fp[P_TAU_MAX]
        if t0 > tau_max or t0 < -tau_max or t1 > tau_max or t1 < -tau_max:
            st[b, F_N_SATURATED] += 1
        tau_cmd[b, 0] = min(max(t0, -tau_max), tau_max)
        tau_cmd[b, 1] = min(max(t1, -tau_max), tau_max)
    st[b, F_LAST_TICK] = k


@numba.njit(cache=True)
def boards_tick(local, k, enc_rad, tau_out, mem):
    """Tick every board listed in ``local`` and write their torques into tau_out (per joint).

    Every link lives in mem.link_* here; row b is board b's outgoing link.
    """
    n_boards = mem.int_params[P_N_BOARDS]
    jidx = mem.joint_index
    for i in range(local.shape[0]):
        b = local[i]
        pred = (b - 1 + n_boards) % n_boards
        inl = RingLink(x=mem.link_x[pred], tick=mem.link_tick[pred], sent=mem.link_sent[pred])
        outl = RingLink(x=mem.link_x[b], tick=mem.link_tick[b], sent=mem.link_sent[b])
        board_tick(b, k, enc_rad, mem, inl, outl)
        tau_out[jidx[b, 0]] = mem.tau_cmd_nm[b, 0]
        tau_out[jidx[b, 1]] = mem.tau_cmd_nm[b, 1]


flush_stale_caches(globals(), (BOARDS_FOLDER,))
