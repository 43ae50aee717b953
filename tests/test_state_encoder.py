"""The board's BoardState encoder gives encode(BoardState(...))'s bytes, and refuses what BoardState refuses."""

from __future__ import annotations

import numpy as np
import pytest

from vhfi.schema import BoardState, decode, encode
from vhfi.schema.errors import DecodeError
from vhfi.schema.modes import BOARD_MODES, MODE_SAFE, SAFE_NONE, SAFE_REASONS
from vhfi.schema.state_encoder import BoardStateEncoder

WALL_NS = 1_797_000_000_000_000_000


def full(sender, board_id, joint_index, **fields) -> bytes:
    return encode(BoardState(sender=sender, board_id=board_id, joint_index=joint_index, wall_ns=WALL_NS, **fields))


def test_the_same_bytes_as_building_the_message_for_every_mode_and_reason():
    rng = np.random.default_rng(7)
    enc = BoardStateEncoder("board2", 2, (4, 5))
    cases = 0
    for mode in BOARD_MODES:
        reasons = [r for r in SAFE_REASONS if r != SAFE_NONE] if mode == MODE_SAFE else [SAFE_NONE]
        for reason in reasons:
            for _ in range(20):
                q, v, tau = rng.normal(size=2), rng.normal(size=2) * 10, rng.normal(size=2)
                seq, tick, law_seq = int(rng.integers(0, 2**62)), int(rng.integers(0, 2**40)), int(rng.integers(-1, 99))
                fields = dict(seq=seq, tick=tick, q_rad=q, v_rad_s=v, tau_nm=tau, mode=mode, safe_reason=reason,
                              law_seq=law_seq)  # fmt: skip
                got = enc.encode(seq, tick, q, v, tau, mode, reason, law_seq, wall_ns=WALL_NS)
                assert got == full("board2", 2, (4, 5), **fields)
                cases += 1
    assert cases > 40
    # Views into a sample's row, as the board passes them, give the same bytes too.
    row = np.arange(6, dtype=np.float64)
    assert enc.encode(1, 40, row[0:2], row[2:4], row[4:6], BOARD_MODES[0], SAFE_NONE, -1, wall_ns=WALL_NS) == full(
        "board2", 2, (4, 5), seq=1, tick=40, q_rad=row[0:2], v_rad_s=row[2:4], tau_nm=row[4:6], mode=BOARD_MODES[0],
        safe_reason=SAFE_NONE, law_seq=-1)  # fmt: skip
    decoded = decode(enc.encode(3, 80, row[0:2], row[2:4], row[4:6], BOARD_MODES[0], SAFE_NONE, 7))
    assert decoded.seq == 3 and decoded.board_id == 2 and list(decoded.tau_nm) == [4.0, 5.0]


@pytest.mark.parametrize("bad", [
    dict(q=np.array([np.nan, 0.0])),  # not finite
    dict(v=np.array([0.0, np.inf])),
    dict(tau=np.zeros(3)),  # not one value per board joint
    dict(mode="flying"),  # not a board mode
    dict(mode=MODE_SAFE, reason=SAFE_NONE),  # SAFE without its reason
    dict(reason=[r for r in SAFE_REASONS if r != SAFE_NONE][0]),  # a reason outside SAFE
    dict(seq=-1),
    dict(law_seq=-2),
])  # fmt: skip
def test_what_the_message_refuses_the_encoder_refuses_with_the_same_error(bad):
    enc = BoardStateEncoder("board0", 0, (0, 1))
    args = dict(seq=5, tick=200, q=np.zeros(2), v=np.zeros(2), tau=np.zeros(2), mode=BOARD_MODES[0],
                reason=SAFE_NONE, law_seq=3) | bad  # fmt: skip
    with pytest.raises(DecodeError) as from_encoder:
        enc.encode(args["seq"], args["tick"], args["q"], args["v"], args["tau"], args["mode"], args["reason"],
                   args["law_seq"], wall_ns=WALL_NS)  # fmt: skip
    with pytest.raises(DecodeError) as from_message:
        full("board0", 0, (0, 1), seq=args["seq"], tick=args["tick"], q_rad=args["q"], v_rad_s=args["v"],
             tau_nm=args["tau"], mode=args["mode"], safe_reason=args["reason"], law_seq=args["law_seq"])  # fmt: skip
    assert str(from_encoder.value) == str(from_message.value)


def test_a_bad_board_identity_is_refused_when_the_encoder_is_made():
    with pytest.raises(DecodeError):
        BoardStateEncoder("board0", 0, (1, 1))  # the same joint twice
