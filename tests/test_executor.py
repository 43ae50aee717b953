"""The in-process executor: determinism, compiled loop == reference loop, timing model."""

from __future__ import annotations

import numpy as np
import pytest

from vhfi.dynamics.executor import InProcessExecutor
from vhfi.dynamics.fused import FusedLoop
from vhfi.dynamics.run_config import RunConfig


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
    assert traj.controller_evaluations == pytest.approx(0.3 * 500, abs=1)
    assert np.all(traj.board_mode[:1] == 0)  # idle until the first law applies at tick 40
    assert np.all(traj.board_mode[1:] == 1)  # armed from then on


def test_fused_loop_rejects_nothing_silently():
    ex = InProcessExecutor(short())
    assert isinstance(ex.loop, FusedLoop)
    ok = ex.bank.install_law(0, np.full((2, 12), np.nan), np.zeros(2), 10, 99)
    assert ok is False
    assert ex.bank.status(0).rejected == {"non_finite": 1}


def test_latency_longer_than_controller_period_still_applies_every_law():
    # L = 120 ticks > the 80-tick controller period: laws overlap in flight.
    ex = InProcessExecutor(short(latency_ticks=120, duration_s=0.1, settle_s=0.0))
    traj = ex.run()
    assert not traj.aborted, traj.abort_reason
    applied = ex.bank.status(0).laws_applied
    assert applied == len([t for t in range(0, 4000, 80) if t + 120 <= 4000])
