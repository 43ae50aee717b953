"""The paper's inverse-dynamics experiment: one run, and a sweep over Kp and modes."""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np

from vhfi.boards.config import PUBLISH_HZ, TICK_HZ
from vhfi.dynamics.controllers.jacobian import (SOURCE_CONTROLLER, controller_result, jacobian_source,
                                                torque_rate_source)  # fmt: skip
from vhfi.dynamics.inprocess.executor import InProcessExecutor, Trajectory
from vhfi.dynamics.metrics import percentiles, push_response, run_track, vibration_rms
from vhfi.dynamics.run_config import RunConfig
from vhfi.dynamics.stand_metrics import attitude_error_rad, stand_record

LOG_HZ = PUBLISH_HZ  # the trajectory is logged at each state publication


@dataclasses.dataclass(frozen=True)
class RunResult:
    """One run's numbers (the JSON record) plus the series the figures need."""

    record: dict
    t_s: np.ndarray
    pos_err_m: np.ndarray
    vel_err_m_s: np.ndarray
    foot_speed_m_s: np.ndarray
    trajectory: Trajectory  # the 1 kHz log, for the per-run figures (run_plots)
    att_err_rad: np.ndarray | None = None  # a floating robot's base attitude error (its feet track nothing)


def evaluate_run(cfg: RunConfig, traj: Trajectory, wall_s: float, jacobian: str = SOURCE_CONTROLLER,
                 controller_stats: dict | None = None) -> RunResult:  # fmt: skip
    """The run's record and curves; jacobian: where the controller's A came from (controllers/jacobian.py);
    controller_stats: what the controller reports of its own work (controller_result: an MPC's solves)."""
    if cfg.robot_file.floating:
        return _evaluate_standing(cfg, traj, wall_s, jacobian, controller_stats)
    track = run_track(cfg, traj.t_s, traj.q_rad, traj.v_rad_s)
    window = _window(cfg, traj)
    record = {
        **_common_record(cfg, traj, wall_s, jacobian, window),
        "pos_err_mm": percentiles(track.pos_err_m[window] * 1000.0),
        "vel_err": percentiles(track.vel_err_m_s[window]),
        "vel_err_unit": "m/s (foot)",
        **(controller_stats or {}),
        **({"push": dataclasses.asdict(cfg.push),
            **push_response(traj.t_s, track.pos_err_m, cfg.push.start_tick / TICK_HZ, cfg.push.end_tick / TICK_HZ)}
           if cfg.push.active else {}),
    }
    return RunResult(
        record=record,
        t_s=traj.t_s,
        pos_err_m=track.pos_err_m,
        vel_err_m_s=track.vel_err_m_s,
        foot_speed_m_s=track.speed_m_s,
        trajectory=traj,
    )


def _window(cfg: RunConfig, traj: Trajectory) -> np.ndarray:
    """The samples the metrics judge: after the settle time, or all of a run aborted before it (judge what ran
    rather than report nothing)."""
    window = traj.t_s >= cfg.settle_window_s
    return np.ones_like(window) if traj.aborted and not window.any() else window


def _evaluate_standing(cfg: RunConfig, traj: Trajectory, wall_s: float, jacobian: str,
                       controller_stats: dict | None) -> RunResult:  # fmt: skip
    """A floating robot's record: its base attitude against the reference, its feet, its IMU (stand_metrics)."""
    window = _window(cfg, traj)
    err = attitude_error_rad(traj.t_s, traj.base.quat_wxyz, cfg.attitude)
    record = {
        **_common_record(cfg, traj, wall_s, jacobian, window),
        "attitude": dataclasses.asdict(cfg.attitude),
        **stand_record(traj.t_s, traj.base, cfg.attitude, window, cfg.controller_period_ticks, cfg.latency_ticks),
        **traj.counts,
        **(controller_stats or {}),
        **({"push": dataclasses.asdict(cfg.push),
            **push_response(traj.t_s, err, cfg.push.start_tick / TICK_HZ, cfg.push.end_tick / TICK_HZ,
                            scale=180.0 / np.pi, unit="deg")}
           if cfg.push.active else {}),
    }
    empty = np.zeros(0)
    return RunResult(record=record, t_s=traj.t_s, pos_err_m=empty, vel_err_m_s=empty, foot_speed_m_s=empty,
                     trajectory=traj, att_err_rad=err)  # fmt: skip


def _common_record(cfg: RunConfig, traj: Trajectory, wall_s: float, jacobian: str, window: np.ndarray) -> dict:
    """What every run's record says, whatever its task."""
    simulated_s = float(traj.t_s[-1]) if len(traj.t_s) else 0.0
    return {
        "robot": cfg.robot_file.name,
        "controller": cfg.controller,
        "jacobian_source": jacobian,
        "controller_params": dict(cfg.controller_params),
        "kp": float(cfg.kp),
        "kd": _kd(cfg),
        "kd_rule": cfg.kd_rule,
        "mode": cfg.mode,
        "time_term": cfg.time_term,
        "profile": cfg.profile.name,
        "vibration": vibration_rms(traj.v_rad_s[window], LOG_HZ),
        "vibration_unit": "rad/s RMS over joints of the joint velocity through a 4th-order 20 Hz Butterworth high-pass",
        "metrics_window_s": [float(traj.t_s[window][0]), float(traj.t_s[window][-1])] if window.any() else None,
        "aborted": bool(traj.aborted),
        "abort_reason": traj.abort_reason,
        "abort_time_s": traj.abort_time_s,
        **traj.rejections.as_dict(),  # rejected linearizations: count, first and last reason
        "duration_s": simulated_s,
        "requested_duration_s": cfg.duration_s,
        "wall_s": wall_s,
        "rtf": simulated_s / wall_s if wall_s > 0 else None,
        "trajectory_sha256": traj.sha256(),
        "latency_ticks": cfg.latency_ticks,
        "decimation": cfg.decimation,
        "controller_rate_hz": cfg.controller_rate_hz,
    }


def board_safe_reasons(abort_reason: str) -> dict[int, str]:
    """{board: why it latched SAFE} from the executor's 'board SAFE: 0=limit, 2=limit'; {} for any other abort."""
    prefix = "board SAFE: "
    if not abort_reason.startswith(prefix):
        return {}
    pairs = (part.split("=", 1) for part in abort_reason[len(prefix):].split(", "))
    return {int(board): reason for board, reason in pairs}


def _kd(cfg: RunConfig) -> float:
    return float(np.sqrt(2.0 * cfg.kp) if cfg.kd_rule == "paper" else 2.0 * np.sqrt(cfg.kp))


def run_one(cfg: RunConfig) -> RunResult:
    """Build, run and evaluate one configuration in this process."""
    executor = InProcessExecutor(cfg)
    start = time.perf_counter()
    traj = executor.run()
    stats = controller_result(executor.controller)
    if cfg.time_term:
        stats["torque_rate_source"] = torque_rate_source(executor.controller)
    return evaluate_run(cfg, traj, time.perf_counter() - start, jacobian_source(executor.controller), stats)


def default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def run_many(configs: list[RunConfig], workers: int | None = None, on_done=None) -> list[RunResult]:
    """Run configs, in parallel processes when workers > 1; results keep the input order.

    Each run is deterministic and self-contained, so parallelism cannot
    change any number.
    """
    from vhfi.dynamics.inprocess.dispatch import on_pool

    results: list[RunResult | None] = [None] * len(configs)

    def done(i: int, result: RunResult) -> None:
        results[i] = result
        if on_done:
            on_done(result)

    on_pool(run_one, configs, workers, done)
    return results  # type: ignore[return-value]


PROFILE_GROUPS = ("actuator", "transmission", "friction")  # PlantProfile's parameter groups


def profile_parameters(base: RunConfig) -> dict[str, str]:
    """Plant parameter name -> its group in the run's profile (belt_stiffness_nm_per_rad -> transmission)."""
    return {f.name: group for group in PROFILE_GROUPS for f in dataclasses.fields(getattr(base.profile, group))}


def with_setting(base: RunConfig, name: str, value) -> RunConfig:
    """base with one run option or plant parameter changed, the robot's other parameters kept."""
    groups = profile_parameters(base)
    if name in groups:
        group = getattr(base.profile, groups[name])
        changed = dataclasses.replace(group, **{name: value})
        return base.replace(profile=dataclasses.replace(base.profile, **{groups[name]: changed}))
    return base.replace(**{name: value})


def sweep_configs(base: RunConfig, kps, modes) -> list[RunConfig]:
    return [base.replace(kp=float(kp), mode=mode) for kp in kps for mode in modes]
