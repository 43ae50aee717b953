"""The task frames' tracking error of a fleet run, from the plant's 1 kHz log: the same figures as
`vhfi experiment id`, so a fleet on one host, on three, and the in-process executor compare directly. A
floating robot's is its base attitude's error against the reference, in degrees, as `vhfi experiment stand`
reports it."""

from __future__ import annotations

import pathlib

import numpy as np

from vhfi.boards.config import PUBLISH_EVERY_TICKS, PUBLISH_HZ, TICK_S
from vhfi.dynamics.metrics import percentiles, run_track, vibration_rms
from vhfi.dynamics.robot import pinocchio_model, robot_of
from vhfi.dynamics.stand_metrics import attitude_error_rad

from vhfi.nodes.context import run_config_from_table
from vhfi.nodes.fleet.spec import thaw

LOG_HZ = PUBLISH_HZ  # the trajectory is logged at each state publication


def prepare_tracking(run_table=None) -> None:
    """Load what the first tracking_summary would (Pinocchio and the run's robot's model, about 0.15 s here).

    The launcher calls it while its zygote warms up on the other core, so that the summary after the run
    does not wait for it.
    """
    robot = (run_table or {}).get("robot", "bolt")
    pinocchio_model(robot=robot_of(robot) if isinstance(robot, str) else None)


def tracking_summary(run_dir: pathlib.Path, run_table: dict, duration_s: float,
                     until_s: float | None = None) -> dict | None:  # fmt: skip
    """pos_err_mm and vel_err percentiles after the settle time (and before until_s [s] of simulated time),
    and the vibration (a floating robot: attitude_err_deg and the vibration); None without a log."""
    path = run_dir / "results" / "trajectory.npz"
    if not path.is_file():
        return None
    log = np.load(path)
    q_rad, v_rad_s = log["q_rad"], log["v_rad_s"]
    if len(q_rad) == 0:
        return None
    cfg = run_config_from_table(thaw(run_table), duration_s)
    # Sample i is the plant after tick 40 i (the first after tick 0), at (40 i + 1) ticks: Trajectory.t_s.
    t_s = (np.arange(len(q_rad)) * PUBLISH_EVERY_TICKS + 1) * TICK_S
    window = t_s >= cfg.settle_window_s
    if until_s is not None:
        window &= t_s < until_s
    if not window.any():
        return None
    if "base_quat_wxyz" in log:
        error_deg = np.degrees(attitude_error_rad(t_s[window], log["base_quat_wxyz"][window], cfg.attitude))
        return {"attitude_err_deg": percentiles(error_deg), "vibration_rad_s": vibration_rms(v_rad_s[window], LOG_HZ),
                "window_s": [float(t_s[window][0]), float(t_s[window][-1])]}  # fmt: skip
    track = run_track(cfg, t_s, q_rad, v_rad_s)
    return {
        "pos_err_mm": percentiles(track.pos_err_m[window] * 1000.0),
        "vel_err_m_s": percentiles(track.vel_err_m_s[window]),
        "vibration_rad_s": vibration_rms(v_rad_s[window], LOG_HZ),
        "window_s": [float(t_s[window][0]), float(t_s[window][-1])],
    }
