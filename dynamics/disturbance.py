"""A push: a constant force on one body of the plant for a while ([run.push], --push), the same in both executors.

The force acts at the body's centre of mass, in the world frame, from start_s for duration_s, both on the 1 ms
grid of the state publications: the executors change the plant's applied force only between their 1 ms
chunks (the in-process loop and the fleet's plant node alike), so a lockstep fleet keeps the in-process bits.
The controller does not know of it: it is a disturbance to reject.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from vhfi.boards.config import PUBLISH_EVERY_TICKS, TICK_HZ
from vhfi.dynamics.errors import ConfigError
from vhfi.schema.rules import is_finite_non_negative

GRID_S = PUBLISH_EVERY_TICKS / TICK_HZ  # [s] 1 ms: where a push may start and end


@dataclasses.dataclass(frozen=True)
class PushParams:
    """A force (fx_n, fy_n, fz_n) [N] on `frame` ("" for the robot's first task frame) from start_s for duration_s."""

    fx_n: float = 0.0
    fy_n: float = 0.0
    fz_n: float = 0.0
    start_s: float = 1.0
    duration_s: float = 0.01
    frame: str = ""

    def __post_init__(self) -> None:
        for name in ("fx_n", "fy_n", "fz_n"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"push {name} must be a finite number [N], got {value!r}", field=f"push.{name}",
                                  value=value, expected="a finite number [N]")  # fmt: skip
        for name in ("start_s", "duration_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not is_finite_non_negative(value) or not _on_grid(value):
                raise ConfigError(f"push {name} must be a whole number of ms >= 0 [s], got {value!r}",
                                  field=f"push.{name}", value=value, expected="a multiple of 0.001 s, >= 0")  # fmt: skip
        if self.active and self.duration_s == 0:
            raise ConfigError("push duration_s is 0: a force that never acts", field="push.duration_s", value=0,
                              expected="a multiple of 0.001 s, > 0")  # fmt: skip
        if not isinstance(self.frame, str):
            raise ConfigError(f"push frame must be a body's name, got {self.frame!r}", field="push.frame",
                              value=self.frame, expected="a body of the robot, or '' for its first task frame")  # fmt: skip

    @property
    def active(self) -> bool:
        return (self.fx_n, self.fy_n, self.fz_n) != (0.0, 0.0, 0.0)

    @property
    def start_tick(self) -> int:
        return int(round(self.start_s * TICK_HZ))

    @property
    def end_tick(self) -> int:
        return self.start_tick + int(round(self.duration_s * TICK_HZ))


def _on_grid(value: float) -> bool:
    return abs(value / GRID_S - round(value / GRID_S)) < 1e-9


class Pusher:
    """Sets and clears the push on a plant's MjData; call ``before_chunk(k)`` before the ticks from k run.

    A task frame is a site of the plant (MuJoCo fuses the URDF's fixed-joint bodies into their parents), so
    the force acts at the site: at its body's centre of mass with the moment (p_site − p_com) × F, taken at
    the start of each 1 ms chunk from the plant's current positions.
    """

    def __init__(self, push: PushParams, model: mujoco.MjModel, data: mujoco.MjData, default_frame: str):
        self.push = push
        frame = push.frame or default_frame
        self.site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"{frame}_site")
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, frame)
        if self.site >= 0:
            body = int(model.site_bodyid[self.site])
        if push.active and body < 0:
            raise ConfigError(f"push frame {frame!r} is neither a task frame nor a body of the plant",
                              field="push.frame", value=frame, expected="a task frame or a body of the robot")  # fmt: skip
        self.body = body
        self._data = data
        self._force = np.array([push.fx_n, push.fy_n, push.fz_n])

    def before_chunk(self, k: int) -> None:
        if not self.push.active:
            return
        applied = self._data.xfrc_applied[self.body]
        if self.push.start_tick <= k < self.push.end_tick:
            applied[:3] = self._force
            arm = (self._data.site_xpos[self.site] if self.site >= 0 else self._data.xipos[self.body]) \
                - self._data.xipos[self.body]
            applied[3:] = np.cross(arm, self._force)
        else:
            applied[:] = 0.0
