"""The command path's messages, encoded without building them: the same bytes as encode(Linearization(...))
and encode(FeedbackLaw(...)), at a fraction of the cost.

Building a message validates and copies every field, and encoding it walks the dataclass: 63–73 µs per
FeedbackLaw (three per linearization) and 71–95 µs per Linearization on the development VM (2026-12-17), all
of it on the command path's critical loop (state → linearization → law → board). The controller's and the
linearizer's outputs come from their own checked work, so here each message is checked for what its dataclass
would refuse, in the common case only (exact int, float and str values, native float64 ndarrays), and packed
from the caller's own arrays (read once, before encode returns: nothing is kept). The sender is checked once,
by a full message, when the encoder is made. Anything outside the common case, or failing a check, goes the
full way, which gives the same bytes or raises the usual error (tests/test_command_encoder.py compares both).
An encoder holds one msgpack Packer: one thread at a time (the nodes call it under their loop's lock). The
board's BoardState has its own encoder (state_encoder.py).
"""

from __future__ import annotations

import math
import time

import msgpack
import numpy as np

from vhfi.schema.arrays import encode_array
from vhfi.schema.checks import INT64_MAX, MAX_TEXT_CHARS
from vhfi.schema.codec import KIND_FIELD, _decoders, encode, optional_wire_fields
from vhfi.schema.header import SCHEMA_VERSION, SEQ_LIMIT
from vhfi.schema.messages import BASE_COLUMNS, QUAT_NORM_TOLERANCE, FeedbackLaw, Linearization, state_columns
from vhfi.schema.modes import LAW_MODES, LAW_WITHHELD, LAW_ZOH

# The wire orders these encoders write; a schema change that moves one makes its encoder refuse to start.
# (name, is an array) in wire order, and the optional fields (absent at these defaults) in their wire order.
LAW_WIRE = (("version", False), ("sender", False), ("seq", False), ("tick", False), ("wall_ns", False),
            ("board_id", False), ("A_rows", True), ("b_nm", True), ("apply_tick", False), ("state_tick", False),
            ("mode", False), ("b_dot_nm_s", True), ("base_quat_wxyz", True), ("b_no_imu_nm", True))  # fmt: skip
LAW_OPTIONAL = {"b_dot_nm_s": None, "base_quat_wxyz": None, "b_no_imu_nm": None}
LINEARIZATION_WIRE = (("version", False), ("sender", False), ("seq", False), ("tick", False), ("wall_ns", False),
                      ("state_tick", False), ("x", True), ("tau_nm", True), ("A", True), ("controller", False),
                      ("compute_us", False), ("withheld", False), ("tau_dot_nm_s", True))  # fmt: skip
LINEARIZATION_OPTIONAL = {"withheld": "", "tau_dot_nm_s": None}


def _check_wire(cls, wire: tuple[tuple[str, bool], ...], optional: dict) -> None:
    """A schema change that moves, adds or retypes a field makes the encoder refuse to start."""
    if tuple(_decoders(cls)) != wire or tuple(optional_wire_fields(cls).items()) != tuple(optional.items()):
        raise RuntimeError(f"{cls.__name__}'s wire fields changed: update schema/command_encoder.py")


def _plain_int(value, hi: int = INT64_MAX) -> bool:
    return type(value) is int and 0 <= value <= hi


def _plain_array(value, shape: tuple[int, ...]) -> bool:
    """A float64 ndarray of exactly this shape, all finite."""
    return (type(value) is np.ndarray and value.dtype == np.float64 and value.shape == shape
            and bool(np.isfinite(value).all()))  # fmt: skip


def _plain_text(value, allow_empty: bool = False) -> bool:
    return type(value) is str and (allow_empty or value != "") and len(value) <= MAX_TEXT_CHARS


def plain_law(f: dict) -> bool:
    """Everything FeedbackLaw checks of its payload fields (f: its keywords without the header), for the common
    case; False: let FeedbackLaw decide (it accepts or says why)."""
    A = f["A_rows"]
    if not (type(A) is np.ndarray and A.ndim == 2):
        return False
    k, cols = A.shape
    if not (cols >= 2 and cols % 2 == 0 and 1 <= k <= cols // 2 and _plain_array(A, (k, cols))
            and _plain_array(f["b_nm"], (k,))):  # fmt: skip
        return False
    if not (_plain_int(f["board_id"]) and _plain_int(f["state_tick"]) and _plain_int(f["apply_tick"])
            and f["apply_tick"] >= f["state_tick"]):  # fmt: skip
        return False
    mode = f["mode"]
    if type(mode) is not str or mode not in LAW_MODES:
        return False
    if mode in (LAW_ZOH, LAW_WITHHELD) and A.any():
        return False
    if mode == LAW_WITHHELD and (f["b_nm"].any() or f["b_dot_nm_s"] is not None):
        return False
    if f["b_dot_nm_s"] is not None and not _plain_array(f["b_dot_nm_s"], (k,)):
        return False
    quat, b_no_imu = f["base_quat_wxyz"], f["b_no_imu_nm"]
    if (quat is None) != (b_no_imu is None):
        return False
    if quat is None:
        return True
    if cols < 2 + BASE_COLUMNS or not _plain_array(quat, (4,)) or not _plain_array(b_no_imu, (k,)):
        return False
    # FeedbackLaw's own expression on the copy it would make: a strided view's dot sums in another order.
    q = np.array(quat, dtype=np.float64, order="C")
    norm = float(np.sqrt(q @ q))
    return math.isfinite(norm) and abs(norm - 1.0) <= QUAT_NORM_TOLERANCE


def plain_linearization(f: dict) -> bool:
    """Everything Linearization checks of its payload fields, for the common case; False: let it decide."""
    x, tau = f["x"], f["tau_nm"]
    if not (type(x) is np.ndarray and x.ndim == 1 and type(tau) is np.ndarray and tau.ndim == 1):
        return False
    n, cols = tau.shape[0], x.shape[0]
    if not (n >= 1 and cols in (state_columns(n, False), state_columns(n, True)) and _plain_array(x, (cols,))
            and _plain_array(tau, (n,)) and _plain_array(f["A"], (n, cols))):  # fmt: skip
        return False
    compute_us = f["compute_us"]
    plain_compute = type(compute_us) is float and math.isfinite(compute_us) and compute_us >= 0.0
    if not (_plain_int(f["state_tick"]) and _plain_text(f["controller"]) and plain_compute
            and _plain_text(f["withheld"], allow_empty=True)):  # fmt: skip
        return False
    tau_dot = f["tau_dot_nm_s"]
    if tau_dot is not None and not _plain_array(tau_dot, (n,)):
        return False
    if f["withheld"] and (tau.any() or f["A"].any() or tau_dot is not None):
        return False
    return True


class FeedbackLawEncoder:
    """encode(FeedbackLaw(sender=sender, ...)) of one linearizer's laws; build it once per linearizer."""

    def __init__(self, sender: str):
        _check_wire(FeedbackLaw, LAW_WIRE, LAW_OPTIONAL)
        template = FeedbackLaw(sender=sender, seq=0, tick=0, board_id=0, A_rows=np.zeros((1, 2)), b_nm=np.zeros(1),
                               apply_tick=0, state_tick=0, mode=LAW_WITHHELD)  # fmt: skip
        self.sender = template.sender
        self._packer = msgpack.Packer(use_bin_type=True)

    def encode(self, *, seq: int, board_id: int, A_rows, b_nm, apply_tick: int, state_tick: int, mode: str,
               b_dot_nm_s=None, base_quat_wxyz=None, b_no_imu_nm=None,
               wall_ns: int | None = None) -> bytes:  # fmt: skip
        """The bytes of the FeedbackLaw with these fields (its header tick is state_tick, as feedback_law's)."""
        wall_ns = time.time_ns() if wall_ns is None else wall_ns
        fields = {"board_id": board_id, "A_rows": A_rows, "b_nm": b_nm, "apply_tick": apply_tick,
                  "state_tick": state_tick, "mode": mode, "b_dot_nm_s": b_dot_nm_s, "base_quat_wxyz": base_quat_wxyz,
                  "b_no_imu_nm": b_no_imu_nm}  # fmt: skip
        if not (_plain_int(seq, SEQ_LIMIT - 1) and _plain_int(wall_ns) and plain_law(fields)):
            return encode(FeedbackLaw(sender=self.sender, seq=seq, tick=state_tick, wall_ns=wall_ns, **fields))
        wire = {KIND_FIELD: FeedbackLaw.KIND, "version": SCHEMA_VERSION, "sender": self.sender, "seq": seq,
                "tick": state_tick, "wall_ns": wall_ns, "board_id": board_id, "A_rows": encode_array(A_rows),
                "b_nm": encode_array(b_nm), "apply_tick": apply_tick, "state_tick": state_tick,
                "mode": mode}  # fmt: skip
        for name in LAW_OPTIONAL:
            if fields[name] is not None:
                wire[name] = encode_array(fields[name])
        return self._packer.pack(wire)


class LinearizationEncoder:
    """encode(Linearization(sender=sender, ...)) of one controller's outputs; build it once per controller."""

    def __init__(self, sender: str):
        _check_wire(Linearization, LINEARIZATION_WIRE, LINEARIZATION_OPTIONAL)
        template = Linearization(sender=sender, seq=0, tick=0, state_tick=0, x=np.zeros(2), tau_nm=np.zeros(1),
                                 A=np.zeros((1, 2)), controller="template", compute_us=0.0)  # fmt: skip
        self.sender = template.sender
        self._packer = msgpack.Packer(use_bin_type=True)

    def encode(self, *, seq: int, state_tick: int, x, tau_nm, A, controller: str, compute_us: float,
               withheld: str = "", tau_dot_nm_s=None, wall_ns: int | None = None) -> bytes:  # fmt: skip
        """The bytes of the Linearization with these fields (its header tick is state_tick, as the controller's)."""
        wall_ns = time.time_ns() if wall_ns is None else wall_ns
        fields = {"state_tick": state_tick, "x": x, "tau_nm": tau_nm, "A": A, "controller": controller,
                  "compute_us": compute_us, "withheld": withheld, "tau_dot_nm_s": tau_dot_nm_s}  # fmt: skip
        if not (_plain_int(seq, SEQ_LIMIT - 1) and _plain_int(wall_ns) and plain_linearization(fields)):
            return encode(Linearization(sender=self.sender, seq=seq, tick=state_tick, wall_ns=wall_ns, **fields))
        wire = {KIND_FIELD: Linearization.KIND, "version": SCHEMA_VERSION, "sender": self.sender, "seq": seq,
                "tick": state_tick, "wall_ns": wall_ns, "state_tick": state_tick, "x": encode_array(x),
                "tau_nm": encode_array(tau_nm), "A": encode_array(A), "controller": controller,
                "compute_us": compute_us}  # fmt: skip
        if withheld != "":
            wire["withheld"] = withheld
        if tau_dot_nm_s is not None:
            wire["tau_dot_nm_s"] = encode_array(tau_dot_nm_s)
        return self._packer.pack(wire)
