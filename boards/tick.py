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

A floating robot's ring has one more member, the IMU (``imu_tick``): it takes the
samples that reach it, checks them, and puts the base attitude θ and angular
velocity ω into the frames it forwards. A board reads θ in its law's own chart,
θ = Log(q_kᵀ ⊗ Exp(θ_ring)) (boards/so3.py). When the IMU's part is older than
the staleness bound, a board latches SAFE, or (imu_stale_action "joint_only")
evaluates its law without the IMU's columns, which are then frozen at x_k.
"""

from __future__ import annotations

import math

import numba

from vhfi.boards.jit_cache import BOARDS_FOLDER, flush_stale_caches
from vhfi.boards.so3 import quat_log, relative_rotation
from vhfi.boards.state import (
    ARM_ARM,
    ARM_DISARM,
    ARM_NONE,
    ARMED,
    AUX_B_DOT,
    AUX_B_NO_IMU,
    AUX_QUAT,
    F_ARM_REQ,
    F_ARM_TICK,
    F_INIT,
    F_LAST_SWAP,
    F_LAST_TICK,
    F_LAW_ACTIVE,
    F_LAW_SEQ,
    F_LAW_STATE_TICK,
    F_MODE,
    F_N_IMU_FALLBACK,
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
    FI_LAST_STAMP,
    FI_LAST_TICK,
    FI_N_ACCEPTED,
    FI_N_INVALID,
    FI_N_OUT_OF_ORDER,
    FI_N_STALE,
    FI_PEND_AVAIL,
    FI_PEND_STAMP,
    FI_PEND_VALID,
    FI_PUB_TICK,
    IDLE,
    IMU_QUAT_NORM_TOLERANCE,
    LAW_AUX,
    P_ALPHA,
    P_DECIMATION,
    P_DT,
    P_HOP,
    P_IMU_FALLBACK,
    P_IMU_STALE,
    P_LAW_TIMEOUT,
    P_N_BASE,
    P_N_BOARDS,
    P_N_MEMBERS,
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
    REASON_STALE_IMU,
    REASON_STALE_PEER,
    SAFE,
    RingLink,
)


@numba.njit(cache=True, inline="always")
def merge_frame(me, k, hop, n_boards, n_members, known_x, known_tick, jidx, inl):
    """Ring step, receiving: take the predecessor's frame sent at k − H, keeping each member's newer part: a
    board's two joints' q and v, the IMU's θ and ω.

    Arrays, not the whole FirmwareMemory: handed the memory, these two steps alone cost more than the whole
    tick had before (docs/benchmarks.md)."""
    in_x, in_tick, in_sent = inl.x, inl.tick, inl.sent
    n_pos = known_x.shape[1] // 2
    n_base = n_pos - jidx.shape[0] * 2
    slot_r = (k - hop) % in_sent.shape[0]
    if in_sent[slot_r] == k - hop:
        for src in range(n_boards):
            stamp = in_tick[slot_r, src]
            if src != me and stamp > known_tick[me, src]:
                s0 = n_base + jidx[src, 0]
                s1 = n_base + jidx[src, 1]
                known_x[me, s0] = in_x[slot_r, s0]
                known_x[me, s1] = in_x[slot_r, s1]
                known_x[me, n_pos + s0] = in_x[slot_r, n_pos + s0]
                known_x[me, n_pos + s1] = in_x[slot_r, n_pos + s1]
                known_tick[me, src] = stamp
        if n_members > n_boards:  # a floating robot's IMU, the last member
            stamp = in_tick[slot_r, n_boards]
            if me != n_boards and stamp > known_tick[me, n_boards]:
                for c in range(n_base):
                    known_x[me, c] = in_x[slot_r, c]
                    known_x[me, n_pos + c] = in_x[slot_r, n_pos + c]
                known_tick[me, n_boards] = stamp


@numba.njit(cache=True, inline="always")
def send_frame(me, k, n_members, known_x, known_tick, outl):
    """Ring step, sending: what this member now knows, stamped last (a reader that sees sent == k sees it all)."""
    out_x, out_tick, out_sent = outl.x, outl.tick, outl.sent
    slot_w = k % out_sent.shape[0]
    out_sent[slot_w] = -1
    for s in range(known_x.shape[1]):
        out_x[slot_w, s] = known_x[me, s]
    for src in range(n_members):
        out_tick[slot_w, src] = known_tick[me, src]
    out_sent[slot_w] = k


@numba.njit(cache=True, inline="always")
def floating_law_terms(b, imu_fresh, known_x, law_A, law_b, law_aux):
    """What a floating robot's law adds to A·known_x + b for board b: θ read in the law's own chart instead of
    the ring's, or, on a stale IMU, θ and ω frozen at the law's point (θ = 0 there, ω's term in b_no_imu).

    The main dot product stays on known_x, so that a robot on a stand computes its law as it did before the IMU,
    bit for bit."""
    n_pos = known_x.shape[1] // 2
    d0 = 0.0
    d1 = 0.0
    if imu_fresh:
        # θ from the first three entries of the ring's x, in the chart at the law's attitude
        theta = relative_rotation(law_aux[b, AUX_QUAT:AUX_QUAT + 4], known_x[b])
        for c in range(3):
            d0 += law_A[b, 0, c] * (theta[c] - known_x[b, c])
            d1 += law_A[b, 1, c] * (theta[c] - known_x[b, c])
        return d0, d1
    d0 = law_aux[b, AUX_B_NO_IMU] - law_b[b, 0]
    d1 = law_aux[b, AUX_B_NO_IMU + 1] - law_b[b, 1]
    for c in range(3):
        d0 -= law_A[b, 0, c] * known_x[b, c] + law_A[b, 0, n_pos + c] * known_x[b, n_pos + c]
        d1 -= law_A[b, 1, c] * known_x[b, c] + law_A[b, 1, n_pos + c] * known_x[b, n_pos + c]
    return d0, d1


@numba.njit(cache=True, inline="always")
def imu_is_fresh(b, k, known_tick, imu_member, stale_ticks) -> bool:
    """Whether board b's part of the IMU was heard and is at most stale_ticks old."""
    return known_tick[b, imu_member] >= 0 and k - known_tick[b, imu_member] <= stale_ticks


# Inlined into boards_tick (and that into the executors' loops): called, the tick cost about 1 µs more for three
# boards (docs/benchmarks.md).
@numba.njit(cache=True, inline="always")
def board_tick(b, k, enc_rad, mem, inl, outl):
    """Advance board ``b`` through tick ``k``; enc_rad holds every joint's encoder angle.

    ``mem`` is the FirmwareMemory, ``inl`` the RingLink from the ring
    predecessor, ``outl`` the RingLink to the successor.
    """
    ip, fp, jidx, st = mem.int_params, mem.float_params, mem.joint_index, mem.status
    q_prev, v_est, known_x, known_tick = mem.q_prev_rad, mem.v_est_rad_s, mem.known_x, mem.known_tick
    tau_cmd, law_A, law_b, pend_A, pend_b, pub_x = mem.tau_cmd_nm, mem.law_A, mem.law_b, mem.pend_A, mem.pend_b, mem.pub_x
    law_aux, pend_aux = mem.law_aux, mem.pend_aux
    n_boards = ip[P_N_BOARDS]
    n_members = ip[P_N_MEMBERS]
    n_base = ip[P_N_BASE]
    n_state = known_x.shape[1]
    n_pos = n_state // 2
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
    known_x[b, n_base + j0] = qa
    known_x[b, n_base + j1] = qb
    known_x[b, n_pos + n_base + j0] = v_est[b, 0]
    known_x[b, n_pos + n_base + j1] = v_est[b, 1]
    known_tick[b, b] = k

    # 2. Ring: merge the predecessor's frame sent at k - H, then send ours.
    if n_members > 1:
        merge_frame(b, k, ip[P_HOP], n_boards, n_members, known_x, known_tick, jidx, inl)
        send_frame(b, k, n_members, known_x, known_tick, outl)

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
            for s in range(n_state):
                law_A[b, r, s] = pend_A[b, r, s]
        for c in range(LAW_AUX):
            law_aux[b, c] = pend_aux[b, c]
        st[b, F_PEND_VALID] = 0
        st[b, F_LAW_ACTIVE] = 1
        st[b, F_LAST_SWAP] = k
        st[b, F_LAW_SEQ] = st[b, F_PEND_SEQ]
        st[b, F_LAW_STATE_TICK] = st[b, F_PEND_STATE_TICK]
        st[b, F_N_SWAPS] += 1
        # The new law is first evaluated on the decimation grid, like any other.

    # A floating robot's IMU part: fresh, or stale past the bound or never heard (then SAFE, or the law without it).
    imu_fresh = True
    if n_base > 0:
        imu_fresh = imu_is_fresh(b, k, known_tick, n_boards, ip[P_IMU_STALE])
    if st[b, F_MODE] == ARMED:
        reason = REASON_NONE
        if k - st[b, F_LAST_SWAP] > ip[P_LAW_TIMEOUT]:
            reason = REASON_LAW_TIMEOUT
        else:
            for src in range(n_boards):
                if src != b and k - known_tick[b, src] > ip[P_PEER_STALE]:
                    reason = REASON_STALE_PEER
        if reason == REASON_NONE and not imu_fresh and ip[P_IMU_FALLBACK] == 0:
            reason = REASON_STALE_IMU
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
            t0 = law_b[b, 0] + law_aux[b, AUX_B_DOT] * since_s
            t1 = law_b[b, 1] + law_aux[b, AUX_B_DOT + 1] * since_s
            for s in range(n_state):
                t0 += law_A[b, 0, s] * known_x[b, s]
                t1 += law_A[b, 1, s] * known_x[b, s]
            if n_base > 0:  # a floating robot: θ in the law's chart, or the joint-only law on a stale IMU
                d0, d1 = floating_law_terms(b, imu_fresh, known_x, law_A, law_b, law_aux)
                t0 += d0
                t1 += d1
                if not imu_fresh:
                    st[b, F_N_IMU_FALLBACK] += 1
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
def imu_tick(k, mem, inl, outl):
    """Advance a floating robot's IMU member through tick k: take a due sample if it is good, then the ring.

    A sample (mem.imu_pend: quaternion, gyroscope) arrives at its FI_PEND_AVAIL tick. It is refused, counted by
    reason and never used, when it holds NaN or inf or a quaternion off unit norm or is stamped after it arrived
    (invalid), when it is not newer than the last one taken, or when it is already older than the staleness
    bound. A sample taken sets θ = Log(q) and ω,
    stamped with the sample's own instant, so that boards judge its age from when it was measured.
    """
    ist, ip = mem.imu_status, mem.int_params
    me = ip[P_N_BOARDS]
    n_pos = mem.known_x.shape[1] // 2
    if ist[FI_PEND_VALID] == 1 and k >= ist[FI_PEND_AVAIL]:
        sample = mem.imu_pend
        stamp = ist[FI_PEND_STAMP]
        finite = True
        for c in range(sample.shape[0]):
            if not math.isfinite(sample[c]):
                finite = False
        norm = math.sqrt(sample[0] ** 2 + sample[1] ** 2 + sample[2] ** 2 + sample[3] ** 2)
        if not finite or abs(norm - 1.0) > IMU_QUAT_NORM_TOLERANCE or stamp > k:
            ist[FI_N_INVALID] += 1  # (a stamp after its arrival would look fresh for ever: refused as invalid)
        elif stamp <= ist[FI_LAST_STAMP]:
            ist[FI_N_OUT_OF_ORDER] += 1
        elif k - stamp > ip[P_IMU_STALE]:
            ist[FI_N_STALE] += 1
        else:
            quat_log(sample[0:4], mem.known_x[me, 0:3])
            for c in range(3):
                mem.known_x[me, n_pos + c] = sample[4 + c]
            mem.known_tick[me, me] = stamp
            ist[FI_LAST_STAMP] = stamp
            ist[FI_N_ACCEPTED] += 1
        ist[FI_PEND_VALID] = 0
    n_members = ip[P_N_MEMBERS]
    merge_frame(me, k, ip[P_HOP], me, n_members, mem.known_x, mem.known_tick, mem.joint_index, inl)
    send_frame(me, k, n_members, mem.known_x, mem.known_tick, outl)
    if k % ip[P_PUBLISH] == 0:
        for c in range(3):
            mem.imu_pub[c] = mem.known_x[me, c]
            mem.imu_pub[3 + c] = mem.known_x[me, n_pos + c]
        ist[FI_PUB_TICK] = k
    ist[FI_LAST_TICK] = k


@numba.njit(cache=True, inline="always")
def boards_tick(local, k, enc_rad, tau_out, mem):
    """Tick every board listed in ``local`` and write their torques into tau_out (per joint); then a floating
    robot's IMU member, which in-process ticks with the boards.

    Every link lives in mem.link_* here; row m is member m's outgoing link.
    """
    n_members = mem.int_params[P_N_MEMBERS]
    jidx = mem.joint_index
    for i in range(local.shape[0]):
        b = local[i]
        pred = (b - 1 + n_members) % n_members
        inl = RingLink(x=mem.link_x[pred], tick=mem.link_tick[pred], sent=mem.link_sent[pred])
        outl = RingLink(x=mem.link_x[b], tick=mem.link_tick[b], sent=mem.link_sent[b])
        board_tick(b, k, enc_rad, mem, inl, outl)
        tau_out[jidx[b, 0]] = mem.tau_cmd_nm[b, 0]
        tau_out[jidx[b, 1]] = mem.tau_cmd_nm[b, 1]
    if n_members > mem.int_params[P_N_BOARDS]:  # a floating robot's IMU, the ring's last member
        tick_imu_member(k, mem)


@numba.njit(cache=True)
def tick_imu_member(k, mem):
    """The IMU member's tick on its in-process links (row M − 1 its own, M − 2 its predecessor's)."""
    me = mem.int_params[P_N_MEMBERS] - 1
    inl = RingLink(x=mem.link_x[me - 1], tick=mem.link_tick[me - 1], sent=mem.link_sent[me - 1])
    outl = RingLink(x=mem.link_x[me], tick=mem.link_tick[me], sent=mem.link_sent[me])
    imu_tick(k, mem, inl, outl)

flush_stale_caches(globals(), (BOARDS_FOLDER,))
