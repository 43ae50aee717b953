"""The law's route, linearizer -> wire -> inbox: the row split per board follows any board map, and the one
conversion BoardLaw -> FeedbackLaw survives the wire bit for bit (dynamics/linearizer.py names the route)."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from vhfi.boards.config import FirmwareConfig, FirmwareConfigError
from vhfi.dynamics.linearizer import STAND_MODES, Linearizer, feedback_law
from vhfi.dynamics.robot import BoardMap
from vhfi.dynamics.run_config import RunConfig
from vhfi.schema import ArmCommand, FeedbackLaw, Inbox, Linearization, decode, encode

from .ordered import ordered_matvec

N = 6  # Bolt's joints; x = (q, v) has 2N entries
# Every way of dealing the six joints to three boards two by two, in order within a board too: 720 maps.
PERMUTED_MAPS = [tuple(zip(p[0::2], p[1::2])) for p in itertools.permutations(range(N))]
# Maps the firmware refuses today (FirmwareConfig: two joints per board); the linearizer splits them all the same.
UNEVEN_MAPS = [((0, 1, 2), (3,), (4, 5)), ((5,), (4, 3, 2, 1), (0,)), ((3, 1, 5, 0, 2, 4),)]


def controller_output(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x_k, τ_k, A), every entry of A non-zero, so that a row from the wrong joint cannot pass for the right one."""
    rng = np.random.default_rng(seed)
    x = np.concatenate((rng.uniform(-1.5, 1.5, N), rng.uniform(-5.0, 5.0, N)))  # [rad | rad/s]
    tau = rng.uniform(-2.0, 2.0, N)  # [Nm]
    A = rng.uniform(-50.0, 50.0, (N, 2 * N))  # [Nm/rad | Nm.s/rad]
    A[A == 0.0] = 1.0
    return x, tau, A


def mode_matrix(mode: str, A_full: np.ndarray, board_map) -> np.ndarray:
    """A for a mode, written here from the paper's definitions, independently of the linearizer."""
    if mode in ("interp", "riccati"):  # riccati: the controller's A is the solver's −K₀, passed as it is
        return A_full.copy()
    if mode == "zoh":
        return np.zeros_like(A_full)
    if mode == "local":  # a board's rows see only its own joints, q and v
        A = np.zeros_like(A_full)
        for joints in board_map:
            for row in joints:
                for j in joints:
                    A[row, j], A[row, N + j] = A_full[row, j], A_full[row, N + j]
        return A
    own = np.zeros_like(A_full, dtype=bool)
    for j in range(N):
        own[j, j] = own[j, N + j] = True  # ∂τ_j/∂q_j and ∂τ_j/∂v_j
    return np.where(own, A_full, 0.0)


def assert_rows_of_the_full_law(board_map, mode: str, seed: int) -> None:
    x, tau, A_full = controller_output(seed)
    laws = Linearizer(board_map, mode, 40).build(x, tau, A_full, 400)
    A = mode_matrix(mode, A_full, board_map)
    b = tau - ordered_matvec(A, x)  # b = τ_k − A x_k, for all joints at once, in the linearizer's fixed order
    assert [law.board_id for law in laws] == list(range(len(board_map)))
    for law, joints in zip(laws, board_map):
        rows = list(joints)  # board-map order: the board's first motor is its first row
        assert law.A_rows.tobytes() == A[rows].tobytes(), (board_map, law.board_id)
        assert law.b_nm.tobytes() == b[rows].tobytes(), (board_map, law.board_id)
        assert law.A_rows.shape == (len(rows), 2 * N) and law.b_nm.shape == (len(rows),)


@pytest.mark.parametrize("mode", STAND_MODES)
def test_each_board_gets_exactly_its_joints_rows_for_every_permuted_map(mode):
    assert len(set(PERMUTED_MAPS)) == 720
    for i, board_map in enumerate(PERMUTED_MAPS):
        FirmwareConfig(joint_index=board_map)  # every one is a map the firmware runs
        assert_rows_of_the_full_law(board_map, mode, seed=i)


@pytest.mark.parametrize("board_map", UNEVEN_MAPS)
@pytest.mark.parametrize("mode", STAND_MODES)
def test_uneven_maps_split_the_same_way_though_the_firmware_refuses_them(board_map, mode):
    with pytest.raises(FirmwareConfigError, match="must give each board 2 joints"):
        FirmwareConfig(joint_index=board_map)
    assert_rows_of_the_full_law(board_map, mode, seed=7)


def through_the_wire(payload: bytes, board_id: int) -> FeedbackLaw:
    """The board's side: the strict decoder and the inbox (format, order, addressee)."""
    inbox = Inbox(FeedbackLaw, board_id=board_id, n_joints=N)
    msg = inbox.accept(payload)
    assert msg is not None, inbox.last_error
    return msg


@pytest.mark.parametrize("mode", STAND_MODES)
def test_the_one_conversion_round_trips_through_the_wire_bit_for_bit(mode):
    x, tau, A_full = controller_output(3)
    x[0], A_full[1, 1] = 5e-324, -0.0  # a subnormal and a negative zero keep their bits too
    board_map = PERMUTED_MAPS[417]
    lin = Linearizer(board_map, mode, 40)
    for law in [*lin.build(x, tau, A_full, 1200), *lin.withheld_laws(1280)]:
        sent = feedback_law(law, sender="linearizer", seq=10 + law.board_id)
        got = through_the_wire(encode(sent), law.board_id)
        assert got == sent
        assert (got.board_id, got.apply_tick, got.state_tick, got.tick, got.mode) == (
            law.board_id, law.apply_tick, law.state_tick, law.state_tick, law.mode)  # fmt: skip
        assert got.A_rows.tobytes() == law.A_rows.tobytes() and got.A_rows.shape == law.A_rows.shape
        assert got.b_nm.tobytes() == law.b_nm.tobytes()
        assert (got.sender, got.seq) == ("linearizer", 10 + law.board_id)


# -- the linearizer node's loop, on fed payloads: no processes, no transport -------------------------------
class Recorder:
    """A publisher that keeps what is put, in one list shared by every key (the order they went out)."""

    def __init__(self, out: list, key: str):
        self.out, self.key = out, key

    def put(self, payload: bytes) -> None:
        self.out.append((self.key, decode(payload)))


def node_loop(cfg: RunConfig):
    from vhfi.nodes.linearizer_node import LinearizerLoop

    sent: list = []
    n_boards = cfg.firmware_config().n_boards
    loop = LinearizerLoop(cfg, [Recorder(sent, f"law{b}") for b in range(n_boards)],
                          [Recorder(sent, f"arm{b}") for b in range(n_boards)], clock=lambda: 0.0)  # fmt: skip
    loop.start()
    return loop, sent


def linearization(seq: int, state_tick: int, x, tau, A, withheld: str = "") -> bytes:
    return encode(Linearization(sender="controller", seq=seq, tick=state_tick, state_tick=state_tick, x=x, tau_nm=tau,
                                A=A, controller="id", compute_us=1.0, withheld=withheld))  # fmt: skip


def test_the_node_sends_arms_then_exactly_the_converted_laws_of_the_linearizer():
    cfg = RunConfig(board_map=BoardMap((("FR_HFE", "FL_HAA"), ("FR_KFE", "FL_KFE"), ("FL_HFE", "FR_HAA"))))
    fw = cfg.firmware_config()
    assert fw.joint_index != RunConfig().firmware_config().joint_index  # not Bolt's default map
    loop, sent = node_loop(cfg)
    x, tau, A = controller_output(5)
    loop.on_payload(linearization(1, 80, x, tau, A))
    expected = Linearizer(fw.joint_index, cfg.mode, cfg.latency_ticks).build(x, tau, A, 80)
    arms, laws = sent[: fw.n_boards], sent[fw.n_boards:]
    assert [(key, m.board_id, m.arm, m.tick) for key, m in arms] == [(f"arm{b}", b, True, 120) for b in range(3)]
    assert all(isinstance(m, ArmCommand) for _, m in arms)
    assert [key for key, _ in laws] == ["law0", "law1", "law2"]
    for (_, got), law in zip(laws, expected):
        assert got == dataclasses.replace(feedback_law(law, sender="linearizer", seq=got.seq), wall_ns=got.wall_ns)
        assert got.A_rows.tobytes() == law.A_rows.tobytes() and got.b_nm.tobytes() == law.b_nm.tobytes()
    assert [m.seq for _, m in sent] == list(range(sent[0][1].seq, sent[0][1].seq + 6))  # one seq, in send order

    sent.clear()  # a refusal: the controller's reason, then one above the bound; no arm, a withheld law each
    nan = "controller output holds NaN or inf"
    loop.on_payload(linearization(2, 160, x, np.zeros(N), np.zeros((N, 2 * N)), withheld=nan))
    loop.on_payload(linearization(3, 240, x, tau, A * 1e5))
    assert [(key, m.mode, m.apply_tick) for key, m in sent] == [
        (f"law{b}", "withheld", tick + 40) for tick in (160, 240) for b in range(3)]  # fmt: skip
    result = loop.result()
    assert (result["laws_sent"], result["laws_withheld"], result["rejected_linearizations"]) == (3, 6, 2)
    assert result["first_rejection"] == f"linearization at tick 160 rejected: {nan}"
    loop.stop()
    assert [(m.board_id, m.arm) for _, m in sent[6:]] == [(b, False) for b in range(3)]
