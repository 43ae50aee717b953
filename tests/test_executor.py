"""The in-process executor: determinism, compiled loop == reference loop, timing model."""

from __future__ import annotations

import numpy as np
import pytest

from vhfi.dynamics.controllers.factory import make_controller
from vhfi.dynamics.inprocess.executor import InProcessExecutor
from vhfi.boards.config import TICK_HZ
from vhfi.dynamics.run_config import RunConfig
from vhfi.dynamics.robot import N_JOINTS


def short(**kw) -> RunConfig:
    return RunConfig(**{"kp": 1000.0, "duration_s": 0.3, "settle_s": 0.1, **kw})


def test_same_config_gives_bit_identical_trajectory():
    a = InProcessExecutor(short()).run()
    b = InProcessExecutor(short()).run()
    assert a.sha256() == b.sha256()
    assert np.array_equal(a.q_rad, b.q_rad) and np.array_equal(a.v_rad_s, b.v_rad_s)
    # And the fingerprint is sensitive: another gain gives other bits.
    c = InProcessExecutor(short(kp=1001.0)).run()
    assert c.sha256() != a.sha256()


@pytest.mark.parametrize("mode", ["interp", "zoh"])
def test_compiled_loop_equals_python_reference_loop(mode):
    cfg = short(mode=mode, duration_s=0.05, settle_s=0.0)
    fast = InProcessExecutor(cfg, compiled=True)
    slow = InProcessExecutor(cfg, compiled=False)
    assert fast.loop.compiled and not slow.loop.compiled
    ta, tb = fast.run(), slow.run()
    assert len(ta.t_s) == len(tb.t_s) == 51
    assert ta.sha256() == tb.sha256()
    assert np.array_equal(fast.plant.qpos, slow.plant.qpos)
    assert np.array_equal(fast.bank.mem.tau_cmd_nm, slow.bank.mem.tau_cmd_nm)


def test_torque_acts_one_tick_later():
    ex = InProcessExecutor(short())
    ex.loop.run(0, 1)
    ex.control_step(0)
    ex.deliver_laws(60)
    ex.loop.run(1, 60)  # the law (L = 40) is active from tick 40
    computed_prev = ex.loop.tau_hold_nm.copy()  # torque computed at tick 60
    ex.loop.run(61, 1)
    # During the step of tick 61 the plant applied the torque computed at tick 60.
    assert np.array_equal(ex.plant.ctrl, computed_prev)
    assert not np.array_equal(ex.loop.tau_hold_nm, computed_prev)


def test_law_swaps_in_at_state_tick_plus_latency():
    ex = InProcessExecutor(short(latency_ticks=40))
    ex.loop.run(0, 1)
    ex.control_step(0)
    ex.deliver_laws(40)
    ex.loop.run(1, 39)  # ticks 1..39
    assert all(ex.bank.status(b).laws_applied == 0 for b in range(3))
    ex.loop.run(40, 1)
    assert all(ex.bank.status(b).laws_applied == 1 for b in range(3))
    assert all(ex.bank.status(b).law_state_tick == 0 for b in range(3))


def test_run_logs_at_1khz_and_arms_all_boards():
    traj = InProcessExecutor(short(mode="interp", kp=500.0)).run()
    assert np.allclose(np.diff(traj.t_s), 1e-3)
    assert not traj.aborted
    assert traj.controller_evaluations == len(range(0, 12_000 + 1, 80)) == 151  # ticks 0, 80, .., 12000
    assert traj.laws_applied == 3 * 150  # each board: the laws of states 0..11920 apply by tick 12000
    assert np.all(traj.board_mode[:1] == 0)  # idle until the first law applies at tick 40
    assert np.all(traj.board_mode[1:] == 1)  # armed from then on


def test_a_malformed_law_is_counted_and_never_reaches_the_tick():
    ex = InProcessExecutor(short())
    ex.bank.request_arm(0, at_tick=0)
    ok = ex.bank.install_law(0, np.full((2, 12), np.nan), np.zeros(2), 10, 99)
    assert ok is False
    assert ex.bank.status(0).rejected == {"non_finite": 1}
    ex.loop.run(0, 20)  # past its apply tick
    assert ex.bank.status(0).laws_applied == 0 and not ex.bank.status(0).law_active
    assert np.all(np.isfinite(ex.bank.mem.law_A)) and np.all(np.isfinite(ex.bank.mem.pend_A))


def test_latency_longer_than_controller_period_still_applies_every_law():
    # L = 120 ticks > the 80-tick controller period: laws overlap in flight.
    ex = InProcessExecutor(short(latency_ticks=120, duration_s=0.1, settle_s=0.0))
    traj = ex.run()
    assert not traj.aborted, traj.abort_reason
    expected = len([t for t in range(0, 4000, 80) if t + 120 <= 4000])
    assert [ex.bank.status(b).laws_applied for b in range(3)] == [expected] * 3 == [49] * 3


class RecordingController:
    """The run's own controller; keeps (x, τ, A) of each evaluation by state tick, apart from the linearizer."""

    def __init__(self, inner):
        self.inner = inner
        self.name = inner.name
        self.rate_hz = inner.rate_hz
        self.seen: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def evaluate(self, t_s, x):
        tau, A = self.inner.evaluate(t_s, x)
        self.seen[int(round(t_s * TICK_HZ))] = (np.array(x), np.array(tau), np.array(A))
        return tau, A


def expected_feedback(mode: str, A: np.ndarray) -> np.ndarray:
    """A as a law of `mode` must carry it, written out here rather than taken from the Linearizer."""
    if mode == "interp":
        return A.copy()
    out = np.zeros_like(A)
    if mode == "diag":
        for j in range(N_JOINTS):
            out[j, j] = A[j, j]  # ∂τ_j/∂q_j
            out[j, N_JOINTS + j] = A[j, N_JOINTS + j]  # ∂τ_j/∂v_j
    return out


@pytest.mark.parametrize("mode", ["interp", "diag", "zoh"])
def test_law_in_each_boards_memory_is_the_rows_of_dtau_dx_for_its_joints(mode):
    cfg = short(mode=mode, duration_s=0.1, settle_s=0.0)
    recorder = RecordingController(make_controller(cfg))
    ex = InProcessExecutor(cfg, controller=recorder)
    # Read the firmware's active law after every chunk of ticks: a chunk (40) is shorter than the
    # controller period (80), so no swap goes unseen.
    active: list[dict[int, tuple[np.ndarray, np.ndarray]]] = [{} for _ in range(3)]
    run_chunk = ex.loop.run

    def run_and_read(k0, n_ticks):
        run_chunk(k0, n_ticks)
        for b in range(3):
            status = ex.bank.status(b)
            if status.law_active:
                active[b].setdefault(status.law_state_tick, (ex.bank.mem.law_A[b].copy(), ex.bank.mem.law_b[b].copy()))

    ex.loop.run = run_and_read
    traj = ex.run()
    assert not traj.aborted, traj.abort_reason
    joint_rows = cfg.firmware_config().joint_index
    assert joint_rows != ((0, 1), (2, 3), (4, 5))  # the split is not the identity
    for b, rows in enumerate(joint_rows):
        assert len(active[b]) == ex.bank.status(b).laws_applied == 50  # states 0..3920 apply by tick 4000
        for state_tick, (A_rows, b_nm) in active[b].items():
            x, tau, A = recorder.seen[state_tick]
            A_expected = expected_feedback(mode, A)[list(rows)]
            np.testing.assert_array_equal(A_rows, A_expected, err_msg=f"board {b}, law of state tick {state_tick}")
            b_expected = tau[list(rows)] - A_expected @ x  # b = τ_k − A·x_k
            np.testing.assert_allclose(b_nm, b_expected, rtol=0, atol=1e-9, err_msg=f"board {b}, tick {state_tick}")
    if mode == "interp":
        # What makes the check bite: laws carry cross-joint and position terms that a broken A would lose.
        A_full = np.vstack([active[b][40 * 80][0] for b in range(3)])
        rows = [j for r in joint_rows for j in r]
        own = expected_feedback("diag", np.ones((N_JOINTS, 2 * N_JOINTS)))[rows] == 1.0
        assert np.abs(A_full[~own]).max() > 0.1  # [Nm/rad]: terms a diag-only law drops (own ones are ~4)
        assert np.abs(A_full[:, :N_JOINTS]).max() > 1.0  # [Nm/rad]: position columns


# Bolt's default run: `make demo`'s deploy/bolt-id.toml, in-process (ID, Kp 1000, interp, 2 s, RunConfig defaults).
# Until 2026-12-17 it was 7846991bf780da83…, a value that held only on CPUs given the same OpenBLAS kernel; the
# controller's and the linearizer's products now take a fixed order (dynamics/fixed_order.py, docs/results.md,
# "Bits across machines"), and tests/test_golden_runs.py checks the pin under another kernel.
DEFAULT_RUN_SHA256 = "29423e71ad31e420af78781489cb9c77ee3eceaca566c1ea6e16c338507ea793"


def test_bolt_default_run_trajectory_is_pinned():
    import pathlib
    import tomllib

    from vhfi.nodes.context import run_config_from_table

    fleet = tomllib.loads((pathlib.Path(__file__).resolve().parents[1] / "deploy" / "bolt-id.toml").read_text())
    cfg = RunConfig(kp=1000.0, mode="interp", duration_s=2.0)
    assert run_config_from_table(fleet["run"], fleet["fleet"]["duration_s"]) == cfg
    traj = InProcessExecutor(cfg).run()
    assert not traj.aborted and traj.laws_applied == 3 * 1000
    assert traj.sha256() == DEFAULT_RUN_SHA256
