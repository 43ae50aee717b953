"""A board's own BoardState at 1 kHz, encoded without building the message: the same bytes as
encode(BoardState(...)), at a fraction of the cost.

Building a BoardState validates every field (about 60 µs on the development VM) and encoding it walks
the dataclass (about 50 µs more): a tenth of a core per board at 1 kHz. The board's values come from its
own firmware, so per sample only what can go wrong is checked (finite values, the mode and its reason,
the counters' ranges); the rest (sender, board id, joint index) is checked once, by a full BoardState,
when the encoder is made. Anything that fails a check goes the full way, which raises the usual error.
"""

from __future__ import annotations

import math
import time

import msgpack
import numpy as np

from vhfi.schema.arrays import WIRE_DTYPE
from vhfi.schema.checks import INT64_MAX
from vhfi.schema.codec import KIND_FIELD, _decoders, encode, optional_wire_fields
from vhfi.schema.header import SCHEMA_VERSION, SEQ_LIMIT
from vhfi.schema.messages import BoardState
from vhfi.schema.modes import BOARD_MODES, MODE_SAFE, SAFE_NONE, SAFE_REASONS

# The wire order this encoder writes; a schema change that moves it makes the encoder refuse to start.
WIRE_ORDER = ("version", "sender", "seq", "tick", "wall_ns", "board_id", "joint_index", "q_rad", "v_rad_s",
              "tau_nm", "mode", "safe_reason", "law_seq")  # fmt: skip
ARRAY_SHAPE = [2]


class BoardStateEncoder:
    """encode(BoardState(...)) of one board's samples; build it once per board."""

    def __init__(self, sender: str, board_id: int, joint_index: tuple[int, int]):
        if tuple(name for name, _ in _decoders(BoardState)) != WIRE_ORDER or optional_wire_fields(BoardState):
            raise RuntimeError("BoardState's wire fields changed: update schema/state_encoder.py")
        zeros = np.zeros(2)
        template = BoardState(sender=sender, seq=0, tick=0, board_id=board_id, joint_index=joint_index, q_rad=zeros,
                              v_rad_s=zeros, tau_nm=zeros, mode=BOARD_MODES[0], safe_reason=SAFE_NONE, law_seq=-1)  # fmt: skip
        self.sender = template.sender
        self.board_id = template.board_id
        self.joint_index = template.joint_index
        self._joint_list = list(template.joint_index)
        self._packer = msgpack.Packer(use_bin_type=True)

    def encode(self, seq: int, tick: int, q_rad, v_rad_s, tau_nm, mode: str, safe_reason: str, law_seq: int,
               wall_ns: int | None = None) -> bytes:  # fmt: skip
        wall_ns = time.time_ns() if wall_ns is None else wall_ns
        q, v, tau = (np.ascontiguousarray(a, dtype=WIRE_DTYPE) for a in (q_rad, v_rad_s, tau_nm))
        if not self._plain(seq, tick, q, v, tau, mode, safe_reason, law_seq, wall_ns):
            return self._full(seq, tick, q_rad, v_rad_s, tau_nm, mode, safe_reason, law_seq, wall_ns)
        return self._packer.pack({
            KIND_FIELD: BoardState.KIND, "version": SCHEMA_VERSION, "sender": self.sender, "seq": seq,
            "tick": tick, "wall_ns": wall_ns, "board_id": self.board_id, "joint_index": self._joint_list,
            "q_rad": {"shape": ARRAY_SHAPE, "dtype": WIRE_DTYPE, "data": q.tobytes()},
            "v_rad_s": {"shape": ARRAY_SHAPE, "dtype": WIRE_DTYPE, "data": v.tobytes()},
            "tau_nm": {"shape": ARRAY_SHAPE, "dtype": WIRE_DTYPE, "data": tau.tobytes()},
            "mode": mode, "safe_reason": safe_reason, "law_seq": law_seq,
        })  # fmt: skip

    @staticmethod
    def _plain(seq, tick, q, v, tau, mode, safe_reason, law_seq, wall_ns) -> bool:
        """Everything BoardState would check per sample, for the common case; False: let it decide."""
        ints = (type(seq) is int and 0 <= seq < SEQ_LIMIT and type(tick) is int and 0 <= tick <= INT64_MAX
                and type(law_seq) is int and -1 <= law_seq <= INT64_MAX and type(wall_ns) is int
                and 0 <= wall_ns <= INT64_MAX)  # fmt: skip
        arrays = all(a.shape == (2,) and math.isfinite(a[0]) and math.isfinite(a[1]) for a in (q, v, tau))
        texts = mode in BOARD_MODES and safe_reason in SAFE_REASONS and (mode == MODE_SAFE) == (safe_reason != SAFE_NONE)
        return ints and arrays and texts

    def _full(self, seq, tick, q_rad, v_rad_s, tau_nm, mode, safe_reason, law_seq, wall_ns) -> bytes:
        return encode(BoardState(sender=self.sender, seq=seq, tick=tick, wall_ns=wall_ns, board_id=self.board_id,
                                 joint_index=self.joint_index, q_rad=q_rad, v_rad_s=v_rad_s, tau_nm=tau_nm, mode=mode,
                                 safe_reason=safe_reason, law_seq=law_seq))  # fmt: skip
