"""A bank of boards: the boundary where laws and arm requests enter the firmware.

Bad input is rejected here, counted per board and reason, and never reaches
the tick. One bank holds all three boards in-process, or one board in a
fleet process; the tick code is the same.
"""

from __future__ import annotations

import collections
import dataclasses
import logging

import numpy as np

from vhfi.boards.config import FirmwareConfig, FirmwareConfigError
from vhfi.boards.state import (
    ARM_ARM,
    ARM_DISARM,
    F_ARM_REQ,
    F_ARM_TICK,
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
    MODE_NAMES,
    REASON_NAMES,
    FirmwareMemory,
)
from vhfi.boards.tick import boards_tick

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


class BoardBank:
    """Boards ``local_ids`` of a ring described by ``cfg``, over one FirmwareMemory."""

    def __init__(self, cfg: FirmwareConfig, local_ids=None, memory: FirmwareMemory | None = None):
        self.cfg = cfg
        ids = tuple(range(cfg.n_boards)) if local_ids is None else tuple(local_ids)
        for b in ids:
            self._check_board(b)
        self.local_ids = np.array(ids, dtype=np.int64)
        self.mem = memory if memory is not None else FirmwareMemory.allocate(cfg)
        self._args = self.mem.as_args()
        # Every board of the ring, local or not: a bad law addressed to a
        # remote board is still counted, never raised.
        self.rejected: dict[int, collections.Counter] = {b: collections.Counter() for b in range(cfg.n_boards)}

    # -- boundary -----------------------------------------------------------
    def install_law(self, board_id: int, A_rows, b_nm, apply_tick: int, seq: int, state_tick: int = -1) -> bool:
        """Stage a law in the pending buffer; it swaps in at ``apply_tick``.

        Returns False (and counts the reason) when the law is malformed; the
        active law is never touched by a rejected one.
        """
        if not self.check_law(board_id, A_rows, b_nm, apply_tick, seq):
            return False
        st = self.mem.status[board_id]
        self.mem.pend_A[board_id] = A_rows
        self.mem.pend_b[board_id] = b_nm
        st[F_PEND_APPLY] = int(apply_tick)
        st[F_PEND_SEQ] = int(seq)
        st[F_PEND_STATE_TICK] = int(state_tick)
        st[F_PEND_VALID] = 1
        return True

    def check_law(self, board_id: int, A_rows, b_nm, apply_tick: int, seq: int) -> bool:
        """The boundary's checks without staging (for a caller that queues laws itself).

        False counts the reason: the law must then never be applied.
        """
        self._check_board(board_id)
        reason = self._law_problem(board_id, A_rows, b_nm, apply_tick, seq)
        if reason is not None:
            self.rejected[board_id][reason[0]] += 1
            log.warning("board %d rejected a law: %s", board_id, reason[1])
            return False
        return True

    def _law_problem(self, board_id, A_rows, b_nm, apply_tick, seq):
        S = self.cfg.n_state
        try:
            A_rows = np.asarray(A_rows)
            b_nm = np.asarray(b_nm)
        except (ValueError, TypeError) as exc:
            return "shape", f"A_rows/b are not rectangular arrays: {exc}"
        if A_rows.shape != (2, S) or b_nm.shape != (2,):
            return "shape", f"expected A_rows (2, {S}) and b (2,), got {A_rows.shape} and {b_nm.shape}"
        if A_rows.dtype.kind not in "fi" or b_nm.dtype.kind not in "fi":
            return "dtype", f"expected real arrays, got {A_rows.dtype} and {b_nm.dtype}"
        if not (np.all(np.isfinite(A_rows)) and np.all(np.isfinite(b_nm))):
            return "non_finite", "A_rows or b holds NaN or inf"
        if not isinstance(apply_tick, (int, np.integer)) or apply_tick < 0:
            return "apply_tick", f"apply_tick must be an integer >= 0, got {apply_tick!r}"
        st = self.mem.status[board_id]
        newest = max(st[F_LAW_SEQ], st[F_PEND_SEQ] if st[F_PEND_VALID] else -1)
        if not isinstance(seq, (int, np.integer)) or seq <= newest:
            return "stale_seq", f"seq {seq!r} is not newer than {newest}"
        return None

    def request_arm(self, board_id: int, at_tick: int = 0) -> None:
        """Arm (or re-arm after SAFE) at the first tick >= at_tick; a fresh law must follow.

        A tick lets both executors arm at the same tick whatever the transport did.
        """
        self._check_board(board_id)
        self.mem.status[board_id, F_ARM_TICK] = int(at_tick)
        self.mem.status[board_id, F_ARM_REQ] = ARM_ARM

    def request_disarm(self, board_id: int, at_tick: int = 0) -> None:
        self._check_board(board_id)
        self.mem.status[board_id, F_ARM_TICK] = int(at_tick)
        self.mem.status[board_id, F_ARM_REQ] = ARM_DISARM


    # -- tick ---------------------------------------------------------------
    def tick(self, k: int, enc_rad: np.ndarray, tau_out_nm: np.ndarray) -> None:
        """Slow path: one Python call per tick. Fused executors call boards_tick directly."""
        boards_tick(self.local_ids, k, enc_rad, tau_out_nm, *self._args)

    @property
    def tick_args(self) -> tuple:
        return self._args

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


