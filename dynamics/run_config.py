"""One run's configuration: plant, firmware, controller, linearizer; validated once."""

from __future__ import annotations

import dataclasses
import math

from vhfi.boards.config import FirmwareConfig

from vhfi.dynamics.controllers.plugin import is_user_controller, load_controller_class
from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.linearizer import MODES
from vhfi.dynamics.parameters import HOST_LINK_LATENCY_TICKS, RING_HOP_TICKS, TICK_HZ, VELOCITY_CUTOFF_HZ, SafetyParams
from vhfi.dynamics.plant_model import PlantProfile
from vhfi.dynamics.robot import BoardMap, find_bolt_urdf

CONTROLLERS = ("id", "rl")
KD_RULES = ("paper", "critical")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Everything that decides a trajectory. Two equal configs give equal bits."""

    controller: str = "id"  # "id", "rl", or a user's "package.module:Class" (controllers/plugin.py)
    kp: float = 500.0  # [1/s^2]
    kd_rule: str = "paper"  # Kd = sqrt(2 Kp) as in the paper, or "critical": 2 sqrt(Kp)
    mode: str = "interp"
    duration_s: float = 5.0
    profile: PlantProfile = PlantProfile()
    safety: SafetyParams = SafetyParams()
    board_map: BoardMap = BoardMap()
    controller_rate_hz: float = 500.0  # the paper's ID rate
    latency_ticks: int = HOST_LINK_LATENCY_TICKS  # L
    decimation: int = 1  # D: law evaluated at 40 kHz / D
    hop_ticks: int = RING_HOP_TICKS  # H
    velocity_filter: str = "lpf"
    velocity_cutoff_hz: float = VELOCITY_CUTOFF_HZ
    radius_m: float = 0.04
    frequency_hz: float = 1.0
    plane: str = "xz"
    settle_s: float = 0.5  # metrics ignore the start-up transient
    urdf_path: str | None = None  # None: example-robot-data's bolt.urdf
    policy_path: str | None = None  # controller "rl": a folder written by `vhfi train rl`

    def __post_init__(self) -> None:
        if is_user_controller(self.controller):
            load_controller_class(self.controller)  # a bad name or class fails here, not at the first tick
        elif self.controller not in CONTROLLERS:
            raise ConfigError(f"unknown controller {self.controller!r}; valid: {', '.join(CONTROLLERS)}, "
                              "or a user controller 'package.module:Class'")  # fmt: skip
        if not (isinstance(self.kp, (int, float)) and math.isfinite(self.kp) and self.kp > 0):
            raise ConfigError(f"kp must be a finite number > 0 [1/s^2], got {self.kp!r}")
        if self.kd_rule not in KD_RULES:
            raise ConfigError(f"unknown kd_rule {self.kd_rule!r}; valid: {', '.join(KD_RULES)}")
        if self.mode not in MODES:
            raise ConfigError(f"unknown mode {self.mode!r}; valid modes: {', '.join(MODES)}")
        if not (isinstance(self.duration_s, (int, float)) and math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(f"duration_s must be a finite number > 0, got {self.duration_s!r}")
        if not (0 <= self.settle_s < self.duration_s):
            raise ConfigError(f"settle_s must be in [0, duration_s={self.duration_s}), got {self.settle_s!r}")
        if isinstance(self.latency_ticks, bool) or not isinstance(self.latency_ticks, int) or self.latency_ticks < 1:
            raise ConfigError(f"host-link latency L must be an integer >= 1 tick, got {self.latency_ticks!r}")
        period = TICK_HZ / self.controller_rate_hz if self.controller_rate_hz > 0 else 0.0
        publish = self.firmware_config().publish_every_ticks
        if not (period >= publish and abs(period - round(period)) < 1e-9 and round(period) % publish == 0):
            raise ConfigError(
                f"controller_rate_hz={self.controller_rate_hz} must give a period that is a whole multiple of "
                f"the {publish}-tick state publication (e.g. 1000, 500, 250, 200 Hz)"
            )
        find_bolt_urdf(self.urdf_path)  # a missing URDF fails here, not mid-run
        if self.controller == "rl":
            from vhfi.dynamics.controllers.policy import load_policy

            if self.policy_path is None:
                raise ConfigError("controller 'rl' needs policy_path: a folder written by `vhfi train rl`")
            load_policy(self.policy_path)  # a missing, corrupt or misfit policy fails here, not at the first tick

    @property
    def n_ticks(self) -> int:
        return int(round(self.duration_s * TICK_HZ))

    @property
    def controller_period_ticks(self) -> int:
        return int(round(TICK_HZ / self.controller_rate_hz))

    @property
    def last_tick(self) -> int:
        """The last tick a run executes: runs end on a publication tick."""
        publish = self.firmware_config().publish_every_ticks
        return (self.n_ticks // publish) * publish

    def firmware_config(self) -> FirmwareConfig:
        s = self.safety
        return FirmwareConfig(
            joint_index=tuple(tuple(int(j) for j in row) for row in self.board_map.index_array()),
            decimation=self.decimation,
            hop_ticks=self.hop_ticks,
            velocity_filter=self.velocity_filter,
            velocity_cutoff_hz=self.velocity_cutoff_hz,
            torque_limit_nm=self.profile.actuator.torque_limit_nm,
            law_timeout_ticks=max(1, int(round(s.law_timeout_s * TICK_HZ))),
            peer_stale_ticks=max(1, int(round(s.peer_stale_s * TICK_HZ))),
            safe_mode=s.safe_mode,
            safe_damping_nms_per_rad=s.safe_damping_nms_per_rad,
            joint_velocity_limit_rad_s=s.joint_velocity_limit_rad_s,
        )

    @staticmethod
    def parse_board_map(text: str) -> BoardMap:
        """'FL_HAA,FR_HAA;FL_HFE,FL_KFE;FR_HFE,FR_KFE' -> BoardMap (board 0 first)."""
        boards = tuple(tuple(name.strip() for name in part.split(",") if name.strip()) for part in text.split(";"))
        return BoardMap(boards)

    def replace(self, **changes) -> "RunConfig":
        return dataclasses.replace(self, **changes)
