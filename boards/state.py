"""The firmware's memory: flat numpy arrays the compiled tick reads and writes, bundled by name.

The same layout backs every executor: in-process the arrays are private, in
the fleet a board's ring links live in shared memory. Nothing here is
allocated per tick. The compiled code takes these NamedTuples whole and reads
their fields by name, so no caller shares an argument order with the tick.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from vhfi.boards.config import SAFE_ZERO, FirmwareConfig
from vhfi.schema.modes import (
    MODE_ARMED,
    MODE_IDLE,
    MODE_SAFE,
    SAFE_DISARMED,
    SAFE_LAW_TIMEOUT,
    SAFE_LIMIT,
    SAFE_NONE,
    SAFE_STALE_PEER,
)


def _names_by_code(names: dict[int, str]) -> tuple[str, ...]:
    """The names indexed by their integer codes, which must be 0..n-1."""
    if sorted(names) != list(range(len(names))):
        raise ValueError(f"codes must be 0..{len(names) - 1}, got {sorted(names)}")
    return tuple(names[code] for code in range(len(names)))


# Board modes: the compiled tick needs ints; their names are the wire's (schema/modes.py).
IDLE, ARMED, SAFE = 0, 1, 2
MODE_NAMES = _names_by_code({IDLE: MODE_IDLE, ARMED: MODE_ARMED, SAFE: MODE_SAFE})

# Why a board is not applying its law.
REASON_NONE, REASON_LAW_TIMEOUT, REASON_STALE_PEER, REASON_LIMIT, REASON_DISARMED = range(5)
REASON_NAMES = _names_by_code({
    REASON_NONE: SAFE_NONE, REASON_LAW_TIMEOUT: SAFE_LAW_TIMEOUT, REASON_STALE_PEER: SAFE_STALE_PEER,
    REASON_LIMIT: SAFE_LIMIT, REASON_DISARMED: SAFE_DISARMED,
})  # fmt: skip

# Pending arm requests.
ARM_NONE, ARM_ARM, ARM_DISARM = 0, 1, 2

# Columns of the per-board integer status row.
(
    F_MODE,
    F_REASON,
    F_LAW_ACTIVE,
    F_LAST_SWAP,
    F_PEND_VALID,
    F_PEND_APPLY,
    F_LAW_SEQ,
    F_PEND_SEQ,
    F_INIT,
    F_ARM_REQ,
    F_N_SWAPS,
    F_N_LATCH,
    F_N_SATURATED,
    F_PUB_TICK,
    F_SAFE_TICK,
    F_LAW_STATE_TICK,
    F_PEND_STATE_TICK,
    F_LAST_TICK,
    F_ARM_TICK,
) = range(19)
N_FIELDS = 19

# Integer parameters handed to the compiled tick.
P_N_BOARDS, P_HOP, P_DECIMATION, P_PUBLISH, P_LAW_TIMEOUT, P_PEER_STALE, P_SAFE_ZERO = range(7)
N_INT_PARAMS = 7
# Float parameters.
P_DT, P_ALPHA, P_TAU_MAX, P_SAFE_KD, P_V_LIMIT = range(5)
N_FLOAT_PARAMS = 5


def ring_slots(hop_ticks: int) -> int:
    """Slots per ring link."""
    return hop_ticks + 2


class RingLink(NamedTuple):
    """One board's outgoing ring link to its successor, S = H + 2 slots.

    The board writes slot k mod S while its successor reads the frame of tick
    k − H. In the fleet a successor may lag by one tick, so the slot it reads
    must survive one more write than in lockstep order.
    """

    x: np.ndarray  # (S, 2n) float64: the newest full state the sender knew
    tick: np.ndarray  # (S, B) int64: stamps of the frame's per-board state
    sent: np.ndarray  # (S,) int64: tick each frame was sent, -1 if none or while written


class FirmwareMemory(NamedTuple):
    """All boards' firmware state; row b belongs to board b.

    ``link_*[b]`` is board b's outgoing RingLink (in-process; a fleet board's
    links are in shared memory instead).
    """

    int_params: np.ndarray  # (N_INT_PARAMS,) int64, indexed by P_*
    float_params: np.ndarray  # (N_FLOAT_PARAMS,) float64, indexed by P_*
    joint_index: np.ndarray  # (B, 2) robot joint of each motor
    status: np.ndarray  # (B, N_FIELDS) int64, indexed by F_*
    q_prev_rad: np.ndarray  # (B, 2) last encoder sample
    v_est_rad_s: np.ndarray  # (B, 2) velocity estimate
    known_x: np.ndarray  # (B, 2n) each board's assembled full state
    known_tick: np.ndarray  # (B, B) tick stamp of each board's part of known_x
    tau_cmd_nm: np.ndarray  # (B, 2) held motor torque
    law_A: np.ndarray  # (B, 2, 2n) active law rows
    law_b: np.ndarray  # (B, 2)
    law_b_dot: np.ndarray  # (B, 2) [Nm/s] the law's time term ḃ, applied as ḃ (k − state tick) dt
    pend_A: np.ndarray  # (B, 2, 2n) the other buffer
    pend_b: np.ndarray  # (B, 2)
    pend_b_dot: np.ndarray  # (B, 2)
    link_x: np.ndarray  # (B, H+2, 2n)
    link_tick: np.ndarray  # (B, H+2, B)
    link_sent: np.ndarray  # (B, H+2)
    pub_x: np.ndarray  # (B, 4): q0, q1, v0, v1 at the last publish tick

    @classmethod
    def allocate(cls, cfg: FirmwareConfig) -> "FirmwareMemory":
        B, S, H = cfg.n_boards, cfg.n_state, cfg.hop_ticks
        int_params = np.zeros(N_INT_PARAMS, dtype=np.int64)
        int_params[P_N_BOARDS] = B
        int_params[P_HOP] = H
        int_params[P_DECIMATION] = cfg.decimation
        int_params[P_PUBLISH] = cfg.publish_every_ticks
        int_params[P_LAW_TIMEOUT] = cfg.law_timeout_ticks
        int_params[P_PEER_STALE] = cfg.peer_stale_ticks
        int_params[P_SAFE_ZERO] = 1 if cfg.safe_mode == SAFE_ZERO else 0
        float_params = np.zeros(N_FLOAT_PARAMS)
        float_params[P_DT] = cfg.dt_s
        float_params[P_ALPHA] = cfg.velocity_alpha
        float_params[P_TAU_MAX] = cfg.torque_limit_nm
        float_params[P_SAFE_KD] = cfg.safe_damping_nms_per_rad
        float_params[P_V_LIMIT] = cfg.joint_velocity_limit_rad_s
        status = np.zeros((B, N_FIELDS), dtype=np.int64)
        status[:, F_LAW_SEQ] = -1
        status[:, F_PEND_SEQ] = -1
        status[:, F_PUB_TICK] = -1
        status[:, F_SAFE_TICK] = -1
        status[:, F_LAW_STATE_TICK] = -1
        status[:, F_LAST_TICK] = -1
        return cls(
            int_params=int_params,
            float_params=float_params,
            joint_index=cfg.index_array(),
            status=status,
            q_prev_rad=np.zeros((B, 2)),
            v_est_rad_s=np.zeros((B, 2)),
            known_x=np.zeros((B, S)),
            known_tick=np.full((B, B), -1, dtype=np.int64),
            tau_cmd_nm=np.zeros((B, 2)),
            law_A=np.zeros((B, 2, S)),
            law_b=np.zeros((B, 2)),
            law_b_dot=np.zeros((B, 2)),
            pend_A=np.zeros((B, 2, S)),
            pend_b=np.zeros((B, 2)),
            pend_b_dot=np.zeros((B, 2)),
            link_x=np.zeros((B, ring_slots(H), S)),
            link_tick=np.full((B, ring_slots(H), B), -1, dtype=np.int64),
            link_sent=np.full((B, ring_slots(H)), -1, dtype=np.int64),
            pub_x=np.zeros((B, 4)),
        )

    def link(self, board_id: int) -> RingLink:
        """Board board_id's outgoing link, as views (in-process memory)."""
        return RingLink(x=self.link_x[board_id], tick=self.link_tick[board_id], sent=self.link_sent[board_id])
