"""The command path's encoders (the controller's Linearization, the linearizer's FeedbackLaw) give
encode(Message(...))'s bytes, take their fast way in the common case, and refuse what the message refuses, with
the same error."""

from __future__ import annotations

import numpy as np
import pytest

from vhfi.dynamics.linearizer import Linearizer, feedback_law_fields
from vhfi.dynamics.run_config import RunConfig
from vhfi.schema import FeedbackLaw, Linearization, encode
from vhfi.schema.errors import DecodeError
from vhfi.schema import command_encoder
from vhfi.schema.command_encoder import FeedbackLawEncoder, LinearizationEncoder
from vhfi.schema.modes import LAW_MODES, LAW_WITHHELD, LAW_ZOH

WALL_NS = 1_797_000_000_000_000_000
SENDER = "linearizer"
RNG = np.random.default_rng(11)


@pytest.fixture
def fast_only(monkeypatch):
    """The encoders' full way (schema.codec.encode) made to fail: a test using this shows the fast way was taken."""
    def refuse(msg):
        raise AssertionError(f"took the full way for {type(msg).__name__}: no gain")
    monkeypatch.setattr(command_encoder, "encode", refuse)


def full(**fields) -> bytes:
    return encode(FeedbackLaw(sender=SENDER, tick=fields["state_tick"], wall_ns=WALL_NS, **fields))


def outcome(make):
    try:
        return make()
    except DecodeError as exc:
        return ("refused", exc.reason, str(exc))


def both(enc: FeedbackLawEncoder, **fields) -> tuple:
    """(the encoder's outcome, FeedbackLaw's): bytes, or the refusal's reason and text."""
    return outcome(lambda: enc.encode(wall_ns=WALL_NS, **fields)), outcome(lambda: full(**fields))


def a_law(mode: str, k: int = 2, cols: int = 12, time_term: bool = False, floating: bool = False) -> dict:
    held = mode in (LAW_ZOH, LAW_WITHHELD)
    quat = RNG.normal(size=4)
    state_tick = int(RNG.integers(0, 2**40))
    return dict(seq=int(RNG.integers(0, 2**62)), board_id=int(RNG.integers(0, 6)),
                A_rows=np.zeros((k, cols)) if held else RNG.normal(size=(k, cols)) * 10.0 ** RNG.integers(-3, 4),
                b_nm=np.zeros(k) if mode == LAW_WITHHELD else RNG.normal(size=k), state_tick=state_tick,
                apply_tick=state_tick + int(RNG.integers(0, 400)), mode=mode,
                b_dot_nm_s=RNG.normal(size=k) if time_term and mode != LAW_WITHHELD else None,
                base_quat_wxyz=quat / np.linalg.norm(quat) if floating else None,
                b_no_imu_nm=RNG.normal(size=k) if floating else None)  # fmt: skip


def test_the_same_bytes_as_building_the_message_for_every_mode_and_shape():
    enc = FeedbackLawEncoder(SENDER)
    laws = [a_law(mode, k, cols, time_term, floating) for mode in LAW_MODES
            for k, cols, floating in ((2, 12, False), (2, 24, False), (1, 2, False), (2, 30, True))
            for time_term in (False, True) for _ in range(5)]  # fmt: skip
    for law in laws:
        got, want = both(enc, **law)
        assert got == want and isinstance(got, bytes)
    assert len(laws) == len(LAW_MODES) * 4 * 2 * 5


def test_every_such_law_takes_the_fast_way(fast_only):
    enc = FeedbackLawEncoder(SENDER)
    for mode in LAW_MODES:
        for k, cols, floating in ((2, 12, False), (1, 2, False), (2, 30, True)):
            for time_term in (False, True):
                law = a_law(mode, k, cols, time_term, floating)
                assert isinstance(enc.encode(wall_ns=WALL_NS, **law), bytes)


def _linearizers_laws() -> list:
    """A Linearizer's own laws, as the node sends them: Bolt's and Solo-12 on the ground's, with and without
    the time term, withheld ones included."""
    laws = []
    for robot in ("bolt", "solo12-ground"):
        cfg = RunConfig(robot=robot, controller="stand" if robot == "solo12-ground" else "id", duration_s=0.1)
        fw = cfg.firmware_config()
        floating = cfg.robot_file.floating
        for time_term in (False, True):
            lin = Linearizer(fw.joint_index, "interp", cfg.latency_ticks, time_term=time_term, floating=floating)
            n, cols = fw.n_joints, fw.n_state
            x = RNG.normal(size=cols)
            laws += lin.build(x, RNG.normal(size=n), RNG.normal(size=(n, cols)), 400,
                              tau_dot=RNG.normal(size=n) if time_term else None)  # fmt: skip
            laws += lin.withheld_laws(480)
    return laws


def test_the_linearizers_own_laws_give_the_same_bytes():
    laws = _linearizers_laws()
    assert {law.base_quat is None for law in laws} == {True, False}  # stand and ground laws both
    for seq, law in enumerate(laws):
        got, want = both(FeedbackLawEncoder(SENDER), seq=seq, **feedback_law_fields(law))
        assert got == want


def test_the_linearizers_own_laws_take_the_fast_way(fast_only):
    enc = FeedbackLawEncoder(SENDER)
    for seq, law in enumerate(_linearizers_laws()):
        assert isinstance(enc.encode(seq=seq, **feedback_law_fields(law)), bytes)


BAD = {
    "nan in A": lambda f: {**f, "A_rows": np.where(np.eye(*f["A_rows"].shape, dtype=bool), np.nan, f["A_rows"])},
    "inf in b": lambda f: {**f, "b_nm": np.array([np.inf, 0.0])},
    "b too long": lambda f: {**f, "b_nm": np.zeros(3)},
    "odd columns": lambda f: {**f, "A_rows": np.ones((2, 11))},
    "too many rows": lambda f: {**f, "A_rows": np.ones((7, 12)), "b_nm": np.zeros(7)},
    "1-D A": lambda f: {**f, "A_rows": np.ones(12)},
    "apply before state": lambda f: {**f, "apply_tick": f["state_tick"] - 1},
    "negative board": lambda f: {**f, "board_id": -1},
    "bool seq": lambda f: {**f, "seq": True},
    "numpy int tick": lambda f: {**f, "state_tick": np.int64(f["state_tick"]), "apply_tick": np.int64(f["apply_tick"])},
    "int arrays": lambda f: {**f, "A_rows": np.ones((2, 12), dtype=np.int64), "b_nm": np.ones(2, dtype=np.int64)},
    "list b": lambda f: {**f, "b_nm": [0.5, 0.25]},
    "unknown mode": lambda f: {**f, "mode": "fast"},
    "zoh with A": lambda f: {**f, "mode": LAW_ZOH},
    "withheld with b": lambda f: {**f, "mode": LAW_WITHHELD, "A_rows": np.zeros((2, 12))},
    "withheld with a time term": lambda f: {**f, "mode": LAW_WITHHELD, "A_rows": np.zeros((2, 12)),
                                            "b_nm": np.zeros(2), "b_dot_nm_s": np.ones(2)},  # fmt: skip
    "time term too short": lambda f: {**f, "b_dot_nm_s": np.ones(1)},
    "quat without b_no_imu": lambda f: {**f, "base_quat_wxyz": np.array([1.0, 0, 0, 0])},
    "quat on 12 columns": lambda f: {**f, "base_quat_wxyz": np.array([1.0, 0, 0, 0]), "b_no_imu_nm": np.zeros(2)},
    "seq too big": lambda f: {**f, "seq": 2**63},
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_what_feedbacklaw_refuses_or_normalizes_the_encoder_does_the_same(case):
    got, want = both(FeedbackLawEncoder(SENDER), **BAD[case](a_law("interp")))
    assert got == want


def test_an_attitude_at_the_norm_bound_gets_feedbacklaws_verdict():
    enc = FeedbackLawEncoder(SENDER)
    for scale in (1.0 + 0.999e-6, 1.0 + 1.001e-6, 1.0 - 0.999e-6, 1.0 - 1.001e-6, 1.1):
        law = a_law("interp", 2, 30, floating=True)
        law["base_quat_wxyz"] = law["base_quat_wxyz"] * scale
        got, want = both(enc, **law)
        assert got == want
    # A strided view's dot product sums in another order than the copy FeedbackLaw makes: this one (found in a
    # review) has norm 1.000001 as a view and 1.0000010000000001 as a copy here, astride the bound.
    quat = np.array([0.28135331610154335, 0.5684145905468448, -0.6383155909303895, -0.43623430762414306])
    column = np.zeros((4, 3))
    column[:, 1] = quat
    for view in (column[:, 1], column[::-1, 1][::-1]):
        got, want = both(enc, **{**a_law("interp", 2, 14, floating=True), "base_quat_wxyz": view})
        assert got == want


def test_the_sender_is_checked_once_when_the_encoder_is_made():
    with pytest.raises(DecodeError, match="sender"):
        FeedbackLawEncoder("")


# -- Linearization ------------------------------------------------------------------------------------------------
def full_linearization(**fields) -> bytes:
    return encode(Linearization(sender="controller", tick=fields["state_tick"], wall_ns=WALL_NS, **fields))


def both_linearization(enc: LinearizationEncoder, **fields) -> tuple:
    """(the encoder's outcome, Linearization's)."""
    return outcome(lambda: enc.encode(wall_ns=WALL_NS, **fields)), outcome(lambda: full_linearization(**fields))


def a_linearization(n: int = 6, floating: bool = False, time_term: bool = False, withheld: str = "") -> dict:
    cols = 2 * n + (6 if floating else 0)
    zero = bool(withheld)
    return dict(seq=int(RNG.integers(0, 2**62)), state_tick=int(RNG.integers(0, 2**40)), x=RNG.normal(size=cols),
                tau_nm=np.zeros(n) if zero else RNG.normal(size=n),
                A=np.zeros((n, cols)) if zero else RNG.normal(size=(n, cols)) * 10.0 ** RNG.integers(-3, 4),
                controller="id", compute_us=float(RNG.uniform(0, 500)), withheld=withheld,
                tau_dot_nm_s=RNG.normal(size=n) if time_term and not zero else None)  # fmt: skip


LINEARIZATION_CASES = [(n, floating, time_term, withheld)
                       for n, floating in ((6, False), (12, False), (12, True), (1, False))
                       for time_term in (False, True) for withheld in ("", "controller output holds NaN")]  # fmt: skip


def test_a_linearization_has_the_same_bytes_as_building_it():
    enc = LinearizationEncoder("controller")
    for case in LINEARIZATION_CASES:
        got, want = both_linearization(enc, **a_linearization(*case))
        assert got == want and isinstance(got, bytes)
    lin = a_linearization()  # a Fortran-ordered A, as a controller's products may give
    got, want = both_linearization(enc, **{**lin, "A": np.asfortranarray(lin["A"])})
    assert got == want


def test_every_such_linearization_takes_the_fast_way(fast_only):
    enc = LinearizationEncoder("controller")
    for case in LINEARIZATION_CASES:
        assert isinstance(enc.encode(wall_ns=WALL_NS, **a_linearization(*case)), bytes)
    lin = a_linearization()
    assert isinstance(enc.encode(wall_ns=WALL_NS, **{**lin, "A": np.asfortranarray(lin["A"])}), bytes)


BAD_LINEARIZATION = {
    "nan in x": lambda f: {**f, "x": np.full(12, np.nan)},
    "inf in A": lambda f: {**f, "A": np.full((6, 12), np.inf)},
    "odd x": lambda f: {**f, "x": np.zeros(11)},
    "tau too long": lambda f: {**f, "tau_nm": np.zeros(7)},
    "A transposed": lambda f: {**f, "A": f["A"].T.copy()},
    "negative compute": lambda f: {**f, "compute_us": -1.0},
    "int compute": lambda f: {**f, "compute_us": 3},
    "nan compute": lambda f: {**f, "compute_us": float("nan")},
    "empty controller": lambda f: {**f, "controller": ""},
    "long controller": lambda f: {**f, "controller": "c" * 300},
    "withheld with torque": lambda f: {**f, "withheld": "no"},
    "time term too short": lambda f: {**f, "tau_dot_nm_s": np.ones(5)},
    "list x": lambda f: {**f, "x": list(f["x"])},
    "negative tick": lambda f: {**f, "state_tick": -4},
    "float32 tau": lambda f: {**f, "tau_nm": f["tau_nm"].astype(np.float32)},
}


@pytest.mark.parametrize("case", sorted(BAD_LINEARIZATION))
def test_what_linearization_refuses_or_normalizes_the_encoder_does_the_same(case):
    fields = BAD_LINEARIZATION[case](a_linearization())
    got, want = both_linearization(LinearizationEncoder("controller"), **fields)
    assert got == want
