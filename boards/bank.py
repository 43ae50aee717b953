"""A bank of boards: the boundary where laws and arm requests enter the firmware.

Bad input is rejected here (boards/limits.py), counted per board and reason,
and never reaches the tick; what passes is written by the stager
(boards/stage.py), the one writer of pending laws and arm requests. One bank
holds all three boards in-process, or one board in a fleet process; the tick
code is the same.
"""

from __future__ import annotations

import collections
import dataclasses
import logging

import numpy as np

from vhfi.boards.config import FirmwareConfig, FirmwareConfigError
from vhfi.boards.limits import LIMIT_SHAPE, law_problem
from vhfi.boards.stage import ImuPendingView, PendingView, stage_arm, stage_imu_sample, stage_law
from vhfi.boards.state import (
    ARM_ARM,
    ARM_DISARM,
    F_LAST_TICK,
    F_LAW_ACTIVE,
    F_LAW_SEQ,
    F_LAW_STATE_TICK,
    F_MODE,
    F_N_IMU_FALLBACK,
    F_N_LATCH,
    F_N_SATURATED,
    F_N_SWAPS,
    F_PEND_SEQ,
    F_PEND_VALID,
    F_PUB_TICK,
    F_REASON,
    F_SAFE_TICK,
    FI_N_ACCEPTED,
    FI_N_INVALID,
    FI_N_OUT_OF_ORDER,
    FI_N_STALE,
    FI_N_SUPERSEDED,
    FI_PUB_TICK,
    IMU_SAMPLE,
    MODE_NAMES,
    REASON_NAMES,
    FirmwareMemory,
)
from vhfi.boards.tick import boards_tick

REASON_STALE_SEQ = "stale_seq"  # in-process only: a fleet board's Inbox checks order per sender
UNIT_QUAT = np.array([1.0, 0.0, 0.0, 0.0])  # the attitude a law on a stand carries: none

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class BoardStatus:
    """A snapshot of one board, for telemetry, Health messages and tests."""

    board_id: int
    mode: str
    safe_reason: str
    safe_tick: int
    law_active: bool
    law_seq: int
    law_state_tick: int
    laws_applied: int
    safe_latches: int
    saturated_ticks: int
    last_tick: int
    rejected: dict[str, int]
    imu_fallback_evaluations: int = 0  # law evaluations without the IMU's columns (a stale IMU, joint_only)


class BoardBank:
    """Boards ``local_ids`` of a ring described by ``cfg``, over one FirmwareMemory."""

    def __init__(self, cfg: FirmwareConfig, local_ids=None, memory: FirmwareMemory | None = None):
        self.cfg = cfg
        ids = tuple(range(cfg.n_boards)) if local_ids is None else tuple(local_ids)
        for b in ids:
            self._check_board(b)
        self.local_ids = np.array(ids, dtype=np.int64)
        self.mem = memory if memory is not None else FirmwareMemory.allocate(cfg)
        self._pending = PendingView.of(self.mem)  # what the stager writes, cheap to hand to it from Python
        self._imu_pending = ImuPendingView.of(self.mem)
        # The newest seq staged per board; a bank over memory another bank staged into starts from its laws.
        st = self.mem.status
        self._newest_seq = np.maximum(st[:, F_LAW_SEQ], np.where(st[:, F_PEND_VALID] == 1, st[:, F_PEND_SEQ], -1))
        # Every board of the ring, local or not: a bad law addressed to a
        # remote board is still counted, never raised.
        self.rejected: dict[int, collections.Counter] = {b: collections.Counter() for b in range(cfg.n_boards)}

    # -- boundary -----------------------------------------------------------
    def install_law(self, board_id: int, A_rows, b_nm, apply_tick: int, seq: int, state_tick: int = -1,
                    b_dot_nm_s=None, base_quat=None, b_no_imu_nm=None) -> bool:  # fmt: skip
        """Stage a law in the pending buffer; it swaps in at ``apply_tick``.

        The in-process boundary: the firmware limits, then order (seq above
        every law staged for this board before; in the fleet the Inbox checks
        order instead, per sender). Returns False (and counts the reason) when
        the law is refused; the active law is never touched by a refused one. b_dot_nm_s is the law's time
        term ḃ (None: none); base_quat and b_no_imu_nm a floating robot's (its law's attitude, its b on a stale
        IMU), which such a ring requires.
        """
        if not self.check_law(board_id, A_rows, b_nm, apply_tick, b_dot_nm_s, state_tick, base_quat, b_no_imu_nm):
            return False
        newest = int(self._newest_seq[board_id])
        if not isinstance(seq, (int, np.integer)) or seq <= newest:
            self._reject(board_id, REASON_STALE_SEQ, f"seq {seq!r} is not newer than {newest}")
            return False
        self._newest_seq[board_id] = seq
        A = np.ascontiguousarray(A_rows, dtype=np.float64)  # the stager takes float64, as the buffer holds
        b = np.ascontiguousarray(b_nm, dtype=np.float64)
        b_dot = np.zeros(2) if b_dot_nm_s is None else np.ascontiguousarray(b_dot_nm_s, dtype=np.float64)
        quat = UNIT_QUAT if base_quat is None else np.ascontiguousarray(base_quat, dtype=np.float64)
        b_no_imu = b if b_no_imu_nm is None else np.ascontiguousarray(b_no_imu_nm, dtype=np.float64)
        stage_law(self._pending, board_id, A, b, b_dot, int(apply_tick), int(seq), int(state_tick), quat, b_no_imu)
        return True

    def check_law(self, board_id: int, A_rows, b_nm, apply_tick: int, b_dot_nm_s=None, state_tick: int = -1,
                  base_quat=None, b_no_imu_nm=None) -> bool:  # fmt: skip
        """The firmware limits (boards/limits.py), without staging, for a caller that queues laws itself.

        Reads no firmware memory. False counts the reason: the law must then never be applied.
        """
        self._check_board(board_id)
        if self.cfg.imu and (base_quat is None or b_no_imu_nm is None):
            self._reject(board_id, LIMIT_SHAPE, "a floating robot's law needs its base_quat and b_no_imu")
            return False
        problem = law_problem(A_rows, b_nm, apply_tick, self.cfg.n_state, b_dot_nm_s, state_tick, base_quat,
                              b_no_imu_nm)  # fmt: skip
        if problem is not None:
            self._reject(board_id, problem.reason, problem.text)
            return False
        return True

    def _reject(self, board_id: int, reason: str, text: str) -> None:
        self.rejected[board_id][reason] += 1
        log.warning("board %d rejected a law: %s", board_id, text)

    def request_arm(self, board_id: int, at_tick: int = 0) -> None:
        """Arm (or re-arm after SAFE) at the first tick >= at_tick; a fresh law must follow.

        A tick lets both executors arm at the same tick whatever the transport did.
        """
        self._check_board(board_id)
        stage_arm(self._pending, board_id, ARM_ARM, int(at_tick))

    def request_disarm(self, board_id: int, at_tick: int = 0) -> None:
        self._check_board(board_id)
        stage_arm(self._pending, board_id, ARM_DISARM, int(at_tick))

    def deliver_imu_sample(self, quat_wxyz, gyro_rad_s, stamp_tick: int, arrival_tick: int) -> None:
        """Hand the IMU member a sample measured at stamp_tick, to arrive at arrival_tick. The member checks it
        on arrival (NaN, order, age), and counts what it refuses (imu_status)."""
        if not self.cfg.imu:
            raise FirmwareConfigError("this ring has no IMU member (a robot on a stand)")
        sample = np.empty(IMU_SAMPLE)
        sample[:4] = quat_wxyz
        sample[4:] = gyro_rad_s
        stage_imu_sample(self._imu_pending, sample, int(stamp_tick), int(arrival_tick))

    def imu_counts(self) -> dict[str, int]:
        """The IMU member's counters: samples taken, and refused by reason."""
        ist = self.mem.imu_status
        return {"imu_samples_accepted": int(ist[FI_N_ACCEPTED]), "imu_rejected_invalid": int(ist[FI_N_INVALID]),
                "imu_rejected_out_of_order": int(ist[FI_N_OUT_OF_ORDER]), "imu_rejected_stale": int(ist[FI_N_STALE]),
                "imu_superseded": int(ist[FI_N_SUPERSEDED])}  # fmt: skip

    def published_imu(self) -> tuple[int, np.ndarray, np.ndarray]:
        """(tick, θ (3,) [rad] in the chart at the identity, ω (3,) [rad/s]) of the IMU's last publication."""
        pub = self.mem.imu_pub
        return int(self.mem.imu_status[FI_PUB_TICK]), pub[:3].copy(), pub[3:].copy()

    # -- tick ---------------------------------------------------------------
    def tick(self, k: int, enc_rad: np.ndarray, tau_out_nm: np.ndarray) -> None:
        """Slow path: one Python call per tick. Fused executors call boards_tick directly."""
        boards_tick(self.local_ids, k, enc_rad, tau_out_nm, self.mem)

    # -- readout ------------------------------------------------------------
    def status(self, board_id: int) -> BoardStatus:
        self._check_board(board_id)
        st = self.mem.status[board_id]
        return BoardStatus(
            board_id=board_id,
            mode=MODE_NAMES[st[F_MODE]],
            safe_reason=REASON_NAMES[st[F_REASON]],
            safe_tick=int(st[F_SAFE_TICK]),
            law_active=bool(st[F_LAW_ACTIVE]),
            law_seq=int(st[F_LAW_SEQ]),
            law_state_tick=int(st[F_LAW_STATE_TICK]),
            laws_applied=int(st[F_N_SWAPS]),
            safe_latches=int(st[F_N_LATCH]),
            saturated_ticks=int(st[F_N_SATURATED]),
            last_tick=int(st[F_LAST_TICK]),
            rejected=dict(self.rejected.get(board_id, {})),
            imu_fallback_evaluations=int(st[F_N_IMU_FALLBACK]),
        )

    def published(self, board_id: int) -> tuple[int, np.ndarray, np.ndarray]:
        """(tick, q_rad (2,), v_rad_s (2,)) of the board's last 1 kHz publication."""
        self._check_board(board_id)
        pub = self.mem.pub_x[board_id]
        return int(self.mem.status[board_id, F_PUB_TICK]), pub[:2].copy(), pub[2:].copy()

    def torque_nm(self, board_id: int) -> np.ndarray:
        self._check_board(board_id)
        return self.mem.tau_cmd_nm[board_id].copy()

    def _check_board(self, board_id) -> None:
        if isinstance(board_id, bool) or not isinstance(board_id, (int, np.integer)) or not 0 <= board_id < self.cfg.n_boards:
            raise FirmwareConfigError(f"unknown board {board_id!r}; valid boards: 0..{self.cfg.n_boards - 1}")


