"""`vhfi plot FILE.mcap --out DIR`: the run figures of a monitor recording."""

from __future__ import annotations

import json
import pathlib
from typing import NamedTuple

import numpy as np
from mcap.exceptions import McapError

from vhfi.boards.config import TICK_S
from vhfi.dynamics.robot import BOLT, robot_of
from vhfi.nodes.cli.run_plots import MODE_CODES, RunLog, write_run_figures
from vhfi.schema.errors import VhfiError

from vhfi.nodes.monitor.recording_reader import ReadStatus, iter_recorded_messages


class PlotError(VhfiError):
    """The recording cannot be plotted: `problem` says why and what was expected, `path` names the file."""

    def __init__(self, problem: str, *, path: pathlib.Path | None = None) -> None:
        self.problem = problem
        self.path = path
        super().__init__(f"{path}: {problem}" if path is not None else problem)


class Recording(NamedTuple):
    states: dict[int, dict[int, dict]]  # BoardState contents by tick and board
    config: dict | None  # the fleet's run.json, if the monitor got it
    complete: bool  # False: the file was cut short (read up to the cut)
    messages: int  # every message read, of any kind


def read_recording(path: pathlib.Path) -> Recording:
    """The BoardStates and run.json of a recording, finalized or cut short."""
    if not path.is_file():
        raise PlotError("no such file; expected an MCAP recording from `vhfi monitor --record`", path=path)
    states: dict[int, dict[int, dict]] = {}
    status = ReadStatus()
    try:
        with open(path, "rb") as fh:
            for message in iter_recorded_messages(fh, status):
                if message.kind == "board_state":
                    msg = json.loads(message.data)
                    states.setdefault(int(msg["tick"]), {})[int(msg["board_id"])] = msg
    except (McapError, ValueError, KeyError, TypeError, OSError) as exc:
        raise PlotError(f"not a readable MCAP recording ({type(exc).__name__}: {exc}); expected a file written by "
                        "`vhfi monitor --record` (a recording cut short is read up to the cut)", path=path) from None  # fmt: skip
    except Exception as exc:  # noqa: BLE001 - the mcap reader raises struct/lz4/zstd errors on corrupt bytes
        raise PlotError(f"corrupt MCAP data ({type(exc).__name__}: {exc})", path=path) from None
    run = status.metadata.get("vhfi.run")
    config = {k: _maybe_json(v) for k, v in run.items()} if run is not None else None
    return Recording(states, config, status.complete, status.messages)


def _maybe_json(value: str):
    try:
        return json.loads(value)
    except ValueError:
        return value


def run_log_from_states(states: dict[int, dict[int, dict]], references, title: str, robot=BOLT) -> RunLog:
    n_boards = max((len(s) for s in states.values()), default=0)
    ticks = sorted(t for t, s in states.items() if len(s) == n_boards)
    if not ticks:
        raise PlotError("the recording holds no complete robot state (BoardState from every board at one tick); "
                        "expected at least one")  # fmt: skip
    T = len(ticks)
    n = robot.n_joints
    seen = 1 + max(j for s in states.values() for msg in s.values() for j in msg["joint_index"])
    if seen != n:
        raise PlotError(f"the recording's boards drive {seen} joints, but robot {robot.name} has {n}; a recording "
                        "without its fleet configuration is read as Bolt's")  # fmt: skip
    q, v, tau = np.zeros((T, n)), np.zeros((T, n)), np.zeros((T, n))
    modes = np.zeros((T, n_boards), dtype=np.int8)
    for i, t in enumerate(ticks):
        for b, msg in states[t].items():
            j = list(msg["joint_index"])
            q[i, j], v[i, j], tau[i, j] = msg["q_rad"], msg["v_rad_s"], msg["tau_nm"]
            modes[i, b] = MODE_CODES.get(msg["mode"], 0)
    t_s = np.asarray(ticks, dtype=float) * TICK_S
    return RunLog(t_s, q, v, tau, modes, references, title, "board estimates", robot)


def cmd_plot(args) -> int:
    from rich.console import Console

    from vhfi.dynamics.reference import CircleReference

    path = pathlib.Path(args.mcap_file)
    states, config, complete, messages = read_recording(path)
    references, robot = None, BOLT
    title = path.stem
    if config is not None:
        run = config.get("run", {}) if isinstance(config.get("run"), dict) else {}
        try:
            robot = robot_of(str(run.get("robot", "bolt")))
        except VhfiError as exc:
            raise PlotError(f"the recording's robot file is not readable here ({exc}); put a copy at that path",
                            path=path) from None
        kw = {k: run[k] for k in ("radius_m", "frequency_hz", "plane") if k in run}
        references = CircleReference.for_task_frames(robot, **kw)
        title = f"{config.get('fleet', path.stem)}, {config.get('clock', '')}, Kp {run.get('kp', '?')}, {run.get('mode', '?')}"
    paths = write_run_figures(run_log_from_states(states, references, title, robot), pathlib.Path(args.out))
    console = Console(stderr=True)
    if not complete:
        console.print(f"[yellow]the recording was cut short (no summary): read its {messages} messages up to the cut")
    if references is None:
        console.print("[yellow]no fleet configuration in the recording: foot figures skipped")
    for p in paths:
        console.print(str(p))
    return 0
