"""Figures of one run, from any source of a joint-state log: an in-process Trajectory or an MCAP recording.

`vhfi experiment id` and `vhfi plot` both draw through write_run_figures.
"""

from __future__ import annotations

import dataclasses
import pathlib

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from vhfi.boards.state import MODE_NAMES  # noqa: E402
from vhfi.dynamics.metrics import foot_track  # noqa: E402
from vhfi.dynamics.reference import CircleReference  # noqa: E402
from vhfi.dynamics.robot import BOLT  # noqa: E402
from vhfi.dynamics.robot_file import RobotFile  # noqa: E402

MODE_CODES = {name: code for code, name in enumerate(MODE_NAMES)}  # the firmware's codes (boards.state)


@dataclasses.dataclass(frozen=True)
class RunLog:
    """A run at 1 kHz: joint state, motor torques, board modes, and the foot reference if known."""

    t_s: np.ndarray  # (T,)
    q_rad: np.ndarray  # (T, 6)
    v_rad_s: np.ndarray  # (T, 6)
    tau_nm: np.ndarray  # (T, 6)
    board_mode: np.ndarray  # (T, n_boards) MODE_CODES
    references: tuple[CircleReference, ...] | None  # one per task frame of robot
    title: str
    source: str  # what q and v are: "true state (plant)" or "board estimates"
    robot: RobotFile = BOLT

    @classmethod
    def from_trajectory(cls, traj, references: tuple[CircleReference, ...] | None, title: str,
                        robot: RobotFile = BOLT) -> RunLog:  # fmt: skip
        return cls(traj.t_s, traj.q_rad, traj.v_rad_s, traj.tau_nm, np.asarray(traj.board_mode), references, title,
                   "true state (plant)", robot)  # fmt: skip


def write_run_figures(log: RunLog, out_dir: pathlib.Path) -> list[pathlib.Path]:
    """foot_trajectory.png, tracking_error.png (with a reference), joint_velocities.png, torques.png, board_states.png."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    if log.references is not None and len(log.t_s):
        track = foot_track(log.t_s, log.q_rad, log.v_rad_s, log.references, log.robot)
        paths.append(_foot_trajectory(log, track, out_dir / "foot_trajectory.png"))
        paths.append(_tracking_error(log, track, out_dir / "tracking_error.png"))
    paths.append(_per_joint(log, log.v_rad_s, "joint velocity [rad/s]", "Joint velocities", out_dir / "joint_velocities.png"))
    paths.append(_per_joint(log, log.tau_nm, "motor torque [N m]", "Torques", out_dir / "torques.png"))
    paths.append(_board_states(log, out_dir / "board_states.png"))
    return paths


def _save(fig, path: pathlib.Path) -> pathlib.Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _foot_trajectory(log: RunLog, track, path: pathlib.Path) -> pathlib.Path:
    """Each task frame's path about its own circle's centre, over the reference circle."""
    ref = log.references[0]
    e1, e2 = ref.axis_e1, ref.axis_e2
    fig, ax = plt.subplots(figsize=(5.5, 5.2))
    ref_pts = track.p_ref_m[:, 0] - np.asarray(ref.center_m)
    ax.plot(1e3 * ref_pts @ e1, 1e3 * ref_pts @ e2, color="0.6", linestyle="--", linewidth=1.5, label="reference")
    for k, (frame, reference) in enumerate(zip(log.robot.task_frames, log.references)):
        pts = track.p_m[:, k] - np.asarray(reference.center_m)
        line, = ax.plot(1e3 * pts @ e1, 1e3 * pts @ e2, linewidth=0.8, label=frame)
        ax.plot(1e3 * pts[:1] @ e1, 1e3 * pts[:1] @ e2, "o", color=line.get_color(), markersize=4)
    ax.set_aspect("equal")
    ax.set_xlabel(f"along e1 [mm] ({ref.plane} plane, base frame, from the circle's centre)")
    ax.set_ylabel("along e2 [mm]")
    ax.set_title(f"Foot trajectory — {log.title}")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def _tracking_error(log: RunLog, track, path: pathlib.Path) -> pathlib.Path:
    fig, (ax_p, ax_v) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    ax_p.plot(log.t_s, 1e3 * track.pos_err_m, color="tab:blue", linewidth=0.8)
    ax_p.set_ylabel("position error [mm]")
    frames = ", ".join(log.robot.task_frames)
    ax_p.set_title(f"Tracking error ({frames}{', mean' if len(log.robot.task_frames) > 1 else ''}) — {log.title}")
    ax_v.plot(log.t_s, track.vel_err_m_s, color="tab:orange", linewidth=0.8)
    ax_v.set_ylabel("velocity error [m/s]")
    ax_v.set_xlabel(f"time [s] ({log.source})")
    for ax in (ax_p, ax_v):
        ax.grid(True, alpha=0.3)
    return _save(fig, path)


def _per_joint(log: RunLog, values: np.ndarray, ylabel: str, title: str, path: pathlib.Path) -> pathlib.Path:
    """A panel per leg (the joints' name prefix before '_': FL, FR, ...)."""
    legs = list(dict.fromkeys(name.split("_")[0] for name in log.robot.joints))
    fig, axes = plt.subplots(len(legs), 1, figsize=(9, 2.75 * len(legs)), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for leg, ax in zip(legs, axes):
        for j, name in enumerate(log.robot.joints):
            if name.split("_")[0] == leg:
                ax.plot(log.t_s, values[:, j], linewidth=0.7, label=name)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[0].set_title(f"{title} — {log.title}")
    axes[-1].set_xlabel(f"time [s] ({log.source})")
    return _save(fig, path)


def _board_states(log: RunLog, path: pathlib.Path) -> pathlib.Path:
    n_boards = log.board_mode.shape[1] if log.board_mode.ndim == 2 else 0
    fig, ax = plt.subplots(figsize=(8, 1.2 + 0.6 * max(n_boards, 1)))
    colors = {0: "gold", 1: "tab:green", 2: "tab:red"}
    for b in range(n_boards):
        modes = log.board_mode[:, b]
        start = 0
        for i in range(1, len(modes) + 1):
            if i == len(modes) or modes[i] != modes[start]:
                t0 = log.t_s[start]
                t1 = log.t_s[i - 1] if i - 1 > start else t0 + 1e-3
                ax.barh(b, t1 - t0 + 1e-3, left=t0, color=colors.get(int(modes[start]), "0.5"), height=0.6)
                start = i
    ax.set_yticks(range(n_boards), [f"board {b}" for b in range(n_boards)])
    ax.set_xlabel("time [s]")
    handles = [Patch(color=colors[code], label=name) for name, code in MODE_CODES.items()]
    ax.legend(handles=handles, fontsize=8, loc="lower right", bbox_to_anchor=(1.0, 1.02), ncol=3, frameon=False)
    ax.set_title(f"Board states — {log.title}", loc="left")
    return _save(fig, path)
