"""The in-process executor's rejection log: rate-limited in simulated time, its counts exact."""

from __future__ import annotations

import logging
import re

from vhfi.dynamics.inprocess.executor import REJECTION_LOG_EVERY_TICKS, InProcessExecutor
from vhfi.dynamics.run_config import RunConfig

from .fakes.faulty_controllers import NanAlways


def test_rejections_log_one_line_per_simulated_second_and_count_the_rest(caplog):
    # Every linearization rejected at 500 Hz for 2.1 s: 1051 rejections, 3 lines (ticks 0, 40000, 80000).
    cfg = RunConfig(controller="tests.fakes.faulty_controllers:NanAlways", kp=1000.0, duration_s=2.1, settle_s=0.0)
    with caplog.at_level(logging.WARNING, logger="vhfi.executor"):
        # Handed over: make_controller refuses a controller whose first evaluation is NaN before any tick.
        traj = InProcessExecutor(cfg, controller=NanAlways(cfg)).run()
    lines = [r.getMessage() for r in caplog.records if r.name == "vhfi.executor"]
    n = traj.rejections.count
    assert n == len(range(0, cfg.last_tick + 1, cfg.controller_period_ticks)) == 1051
    ticks = [int(re.search(r"at tick (\d+) rejected", line).group(1)) for line in lines]
    assert ticks == [0, REJECTION_LOG_EVERY_TICKS, 2 * REJECTION_LOG_EVERY_TICKS], lines
    not_logged = [int(m.group(1)) if (m := re.search(r"\((\d+) more rejections not logged\)", line)) else 0
                  for line in lines]  # fmt: skip
    assert not_logged == [0, 499, 499], lines
    # Every rejection is either a line or counted in a later one, but for those after the last line.
    after_last = sum(1 for t in range(0, cfg.last_tick + 1, cfg.controller_period_ticks) if t > ticks[-1])
    assert len(lines) + sum(not_logged) + after_last == n
