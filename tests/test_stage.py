"""The stager (boards/stage.py), called directly: what it writes, and what the tick then does with it."""

from __future__ import annotations

import pathlib
import re

import numpy as np
import pytest

from vhfi.boards.bank import UNIT_QUAT
from vhfi.boards.config import FirmwareConfig
from vhfi.boards.stage import law_pending, stage_arm, stage_law
from vhfi.boards.state import (
    ARM_ARM,
    ARM_DISARM,
    ARM_NONE,
    ARMED,
    F_ARM_REQ,
    F_ARM_TICK,
    F_LAST_SWAP,
    F_LAW_ACTIVE,
    F_LAW_SEQ,
    F_LAW_STATE_TICK,
    F_MODE,
    F_N_SWAPS,
    F_PEND_APPLY,
    F_PEND_SEQ,
    F_PEND_STATE_TICK,
    F_PEND_VALID,
    F_REASON,
    IDLE,
    REASON_DISARMED,
    REASON_NONE,
    FirmwareMemory,
)
from vhfi.boards.tick import boards_tick

BOLT_JOINT_INDEX = ((0, 3), (1, 2), (4, 5))
N_STATE = 12
NO_TIMEOUT = 10_000_000  # [ticks] keeps the watchdog out of these tests
REPO = pathlib.Path(__file__).resolve().parents[1]


def memory() -> FirmwareMemory:
    cfg = FirmwareConfig(joint_index=BOLT_JOINT_INDEX, law_timeout_ticks=NO_TIMEOUT, peer_stale_ticks=NO_TIMEOUT)
    return FirmwareMemory.allocate(cfg)


def rows(seed: float) -> tuple[np.ndarray, np.ndarray]:
    """A law whose every entry differs: A_rows (2, 2n), b (2,)."""
    A = seed + np.arange(2 * N_STATE, dtype=np.float64).reshape(2, N_STATE) / 64
    return A, np.array([seed, -seed])


def tick(mem: FirmwareMemory, ticks: range) -> None:
    enc, tau = np.zeros(6), np.zeros(6)
    local = np.arange(3, dtype=np.int64)
    for k in ticks:
        boards_tick(local, k, enc, tau, mem)


def test_a_staged_law_waits_in_the_pending_buffer_and_swaps_in_at_its_apply_tick():
    mem = memory()
    A, b = rows(0.5)
    assert stage_law(mem, 1, A, b, np.zeros(2), 20, 7, 12, UNIT_QUAT, b) is False  # nothing was pending
    st = mem.status[1]
    assert (st[F_PEND_VALID], st[F_PEND_APPLY], st[F_PEND_SEQ], st[F_PEND_STATE_TICK]) == (1, 20, 7, 12)
    assert np.array_equal(mem.pend_A[1], A) and np.array_equal(mem.pend_b[1], b)
    assert law_pending(mem, 1) and not law_pending(mem, 0) and not law_pending(mem, 2)
    # The active law and the other boards are untouched.
    assert (st[F_LAW_ACTIVE], st[F_LAW_SEQ], st[F_LAW_STATE_TICK], st[F_N_SWAPS]) == (0, -1, -1, 0)
    assert not mem.law_A.any() and not mem.law_b.any()
    assert not mem.pend_A[[0, 2]].any() and (mem.status[[0, 2], F_PEND_VALID] == 0).all()

    tick(mem, range(0, 20))
    assert (st[F_PEND_VALID], st[F_LAW_ACTIVE], st[F_LAW_SEQ], st[F_N_SWAPS]) == (1, 0, -1, 0), "swapped early"
    tick(mem, range(20, 21))
    assert (st[F_PEND_VALID], st[F_LAW_ACTIVE], st[F_LAW_SEQ], st[F_LAW_STATE_TICK]) == (0, 1, 7, 12)
    assert (st[F_LAST_SWAP], st[F_N_SWAPS]) == (20, 1)
    assert np.array_equal(mem.law_A[1], A) and np.array_equal(mem.law_b[1], b)
    assert not law_pending(mem, 1)


def test_staging_over_an_unapplied_law_replaces_it_and_says_so():
    mem = memory()
    stage_law(mem, 0, *rows(0.1), np.zeros(2), 50, 1, 10, UNIT_QUAT, np.zeros(2))
    A, b = rows(0.2)
    assert stage_law(mem, 0, A, b, np.zeros(2), 60, 2, 20, UNIT_QUAT, b) is True
    st = mem.status[0]
    assert (st[F_PEND_APPLY], st[F_PEND_SEQ], st[F_PEND_STATE_TICK]) == (60, 2, 20)
    assert np.array_equal(mem.pend_A[0], A) and np.array_equal(mem.pend_b[0], b)
    tick(mem, range(0, 61))
    assert (st[F_LAW_SEQ], st[F_N_SWAPS]) == (2, 1)  # the replaced law never swapped in


def test_an_arm_request_waits_for_its_tick_then_arms():
    mem = memory()
    stage_arm(mem, 2, ARM_ARM, 5)
    st = mem.status[2]
    assert (st[F_ARM_REQ], st[F_ARM_TICK], st[F_MODE]) == (ARM_ARM, 5, IDLE)
    tick(mem, range(0, 5))
    assert (st[F_ARM_REQ], st[F_MODE]) == (ARM_ARM, IDLE), "armed before its tick"
    tick(mem, range(5, 6))
    assert (st[F_ARM_REQ], st[F_MODE], st[F_REASON], st[F_LAST_SWAP]) == (ARM_NONE, ARMED, REASON_NONE, 5)
    assert (mem.status[[0, 1], F_MODE] == IDLE).all()


def test_a_later_arm_request_replaces_an_earlier_one_and_disarm_goes_idle():
    mem = memory()
    stage_arm(mem, 0, ARM_ARM, 0)
    tick(mem, range(0, 3))
    stage_arm(mem, 0, ARM_ARM, 100)
    stage_arm(mem, 0, ARM_DISARM, 4)
    st = mem.status[0]
    assert (st[F_ARM_REQ], st[F_ARM_TICK]) == (ARM_DISARM, 4)
    tick(mem, range(3, 5))
    assert (st[F_MODE], st[F_REASON], st[F_ARM_REQ]) == (IDLE, REASON_DISARMED, ARM_NONE)


# Lines that write a pending field or buffer: `F_PEND_*] =`, `F_ARM_*] =`, `pend_A[...] =`, `pend_b[...] =`, `pend_aux[...] =`.
PENDING_WRITE = re.compile(r"(F_PEND_\w+|F_ARM_\w+)\]\s*=[^=]|\bpend_(A|b|aux)\[[^\]]*\]\s*=[^=]")
# The stager writes them; the tick consumes them (clears the valid flag and the request); state.py initializes.
ALLOWED = {"boards/stage.py", "boards/tick.py", "boards/state.py"}


@pytest.mark.parametrize("folder", ["boards", "nodes", "dynamics"])
def test_only_the_stager_writes_pending_laws_and_arm_requests(folder):
    writers = {}
    for path in sorted((REPO / folder).rglob("*.py")):
        rel = path.relative_to(REPO).as_posix()
        hits = [n for n, line in enumerate(path.read_text().splitlines(), 1) if PENDING_WRITE.search(line)]
        if hits and rel not in ALLOWED:
            writers[rel] = hits
    assert writers == {}, f"pending fields written outside boards/stage.py: {writers}"


def test_the_writer_scan_sees_a_write():
    """The scan above must match the forms a stray writer would take."""
    for line in ("st[b, F_PEND_VALID] = 1", "self.mem.status[b, F_ARM_REQ] = ARM_ARM", "mem.pend_A[b] = A",
                 "pend_b[b, r] = law_b[i, r]", "mem.pend_aux[b, AUX_B_DOT + r] = b_dot[r]"):  # fmt: skip
        assert PENDING_WRITE.search(line), line
    for line in ("if st[b, F_PEND_VALID] == 1:", "x = mem.pend_A[b]"):
        assert not PENDING_WRITE.search(line), line
