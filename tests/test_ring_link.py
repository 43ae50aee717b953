"""The ring link, called directly: two boards as a fleet runs them, each with its own FirmwareMemory, linked
through shared-memory regions of the fleet's layout (nodes/dataplane/layout.py)."""

from __future__ import annotations

import numpy as np
import pytest

from vhfi.boards.bank import UNIT_QUAT
from vhfi.boards.config import FirmwareConfig
from vhfi.boards.ring import ring_stale_ticks
from vhfi.boards.stage import stage_arm, stage_law
from vhfi.boards.state import ARM_ARM, F_MODE, F_REASON, REASON_STALE_PEER, SAFE, FirmwareMemory
from vhfi.boards.tick import board_tick
from vhfi.nodes.dataplane.layout import link_fields, ring_link
from vhfi.nodes.dataplane.shm import ShmRegion

JOINT_INDEX = ((0, 1), (2, 3))
N_JOINTS, B = 4, 2
PEER_STALE_TICKS = 20


def enc_at(k: int) -> np.ndarray:
    """Encoder angles of tick k; each tick's differ, so a frame names its tick."""
    return 1e-6 * k * np.arange(1, N_JOINTS + 1)  # slow enough for the velocity limit


class TwoBoards:
    def __init__(self, tmp_path, hop_ticks: int):
        self.cfg = FirmwareConfig(joint_index=JOINT_INDEX, n_joints=N_JOINTS, hop_ticks=hop_ticks,
                                  law_timeout_ticks=10_000_000, peer_stale_ticks=PEER_STALE_TICKS)  # fmt: skip
        fields = link_fields(N_JOINTS, B, hop_ticks)
        self.regions = [ShmRegion(tmp_path / f"link{b}", fields, owner=True) for b in range(B)]
        self.links = [ring_link(r) for r in self.regions]
        for link in self.links:
            link.sent[:] = -1
            link.tick[:] = -1
        self.mem = [FirmwareMemory.allocate(self.cfg) for _ in range(B)]  # one per process

    def tick(self, b: int, k: int) -> None:
        board_tick(b, k, enc_at(k), self.mem[b], self.links[(b - 1) % B], self.links[b])

    def close(self) -> None:
        for r in self.regions:
            r.close()


@pytest.fixture
def boards(tmp_path, request):
    pair = TwoBoards(tmp_path, request.param)
    yield pair
    pair.close()


@pytest.mark.parametrize("boards", [1, 2, 3], indirect=True)
def test_frames_arrive_hop_ticks_late_with_the_senders_state(boards):
    H = boards.cfg.hop_ticks
    for k in range(40):
        boards.tick(0, k)
        boards.tick(1, k)
        out = boards.links[1]
        slot = k % out.sent.shape[0]
        assert out.sent[slot] == k  # board 1's frame of tick k is stamped and whole
        assert np.array_equal(out.x[slot], boards.mem[1].known_x[1])
        mem1 = boards.mem[1]
        heard = k - H if k >= H else -1
        assert mem1.known_tick[1, 0] == heard, (k, H)
        if heard >= 0:  # board 0's joints (0, 1) as they were H ticks ago
            assert np.array_equal(mem1.known_x[1, [0, 1]], enc_at(heard)[[0, 1]])
        assert ring_stale_ticks(mem1.known_tick[1], 1, k) == (H if k >= H else k + 1)


@pytest.mark.parametrize("boards", [1, 2], indirect=True)
def test_a_frame_half_written_or_of_another_tick_is_not_read(boards):
    H = boards.cfg.hop_ticks
    link0, mem1 = boards.links[0], boards.mem[1]
    n_slots = link0.sent.shape[0]
    for k in range(10):
        boards.tick(0, k)
        boards.tick(1, k)
    assert mem1.known_tick[1, 0] == 9 - H
    boards.tick(0, 10)
    link0.sent[(10 - H) % n_slots] = -1  # the frame of tick 10 - H is being rewritten
    boards.tick(1, 10)
    assert mem1.known_tick[1, 0] == 9 - H  # not read: board 1 keeps what it knew
    boards.tick(0, 11)
    link0.sent[(11 - H) % n_slots] = 11 - H - n_slots  # the slot still holds a frame one lap old
    boards.tick(1, 11)
    assert mem1.known_tick[1, 0] == 9 - H
    boards.tick(0, 12)
    boards.tick(1, 12)
    assert mem1.known_tick[1, 0] == 12 - H  # whole frames are read again
    assert np.array_equal(mem1.known_x[1, [0, 1]], enc_at(12 - H)[[0, 1]])


@pytest.mark.parametrize("boards", [1, 3], indirect=True)
def test_a_stalled_peer_is_counted_stale_and_latches_safe_at_the_threshold(boards):
    H = boards.cfg.hop_ticks
    for b in range(B):
        stage_arm(boards.mem[b], b, ARM_ARM, 0)
        stage_law(boards.mem[b], b, np.zeros((2, 2 * N_JOINTS)), np.zeros(2), np.zeros(2), 0, 0, -1, UNIT_QUAT, np.zeros(2))
    stall = 30
    for k in range(stall):
        boards.tick(0, k)
        boards.tick(1, k)
    mem1 = boards.mem[1]
    for k in range(stall, stall + 200):
        boards.tick(1, k)  # board 0 has stopped
        # Board 0's last frame is of tick stall - 1; frames up to it still arrive H ticks late.
        assert ring_stale_ticks(mem1.known_tick[1], 1, k) == max(H, k - (stall - 1)), k
        if k - (stall - 1) <= PEER_STALE_TICKS:
            assert mem1.status[1, F_MODE] != SAFE, k
        else:
            assert (mem1.status[1, F_MODE], mem1.status[1, F_REASON]) == (SAFE, REASON_STALE_PEER), k
            break
    else:
        pytest.fail("the stale peer never latched SAFE")
    assert k == stall - 1 + PEER_STALE_TICKS + 1
