"""Firmware configuration: one frozen value per board bank, validated on construction."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from vhfi.schema.errors import ConfigError
from vhfi.schema.rules import is_finite_non_negative, is_finite_positive, is_positive_int

from vhfi.boards.ring import ring_delay_ticks
from vhfi.boards.state_layout import StateLayout

# The firmware's numbers live here, each once with its source; dynamics/parameters.py imports the ones the
# plant shares (the actuator behind the clamp, the watchdog's SafetyParams) and the run configuration.
TICK_HZ = 40_000  # uOmodri control loop rate, the paper's "up to 40 kHz"
TICK_S = 1.0 / TICK_HZ

# ODRI actuator module (T-Motor Antigravity 4004 + 9:1 belt drive), as the firmware's current loop sees it.
KT_NM_PER_A = 0.025  # source: ODRI open_robot_actuator_hardware
GEAR_RATIO = 9.0  # source: ODRI actuator, two-stage 3:1 belts
CURRENT_LIMIT_A = 12.0  # source: ODRI uOmodri / Bolt configs
TORQUE_LIMIT_NM = CURRENT_LIMIT_A * KT_NM_PER_A * GEAR_RATIO  # joint side: 12 A * 0.025 Nm/A * 9 = 2.7 Nm

PUBLISH_EVERY_TICKS = 40  # BoardState at 1 kHz
PUBLISH_HZ = TICK_HZ / PUBLISH_EVERY_TICKS  # 1 kHz: BoardState, and the 1 kHz trajectory log of every run
RING_HOP_TICKS = 1  # H: DESIGN.md default, one tick per board-to-board hop
# estimate: the firmware's velocity low-pass (first order on the encoder difference); the uOmodri's own
# filter is not published. Swept in the sensitivity experiment.
VELOCITY_CUTOFF_HZ = 1000.0

# Watchdog and SAFE law. Sources: the uOmodri SPI timeout is 5 ms; odri_control_interface's safety
# controller damps with Kd = 0.3 Nm.s/rad on Bolt.
LAW_TIMEOUT_S = 0.005  # source: uOmodri SPI timeout
PEER_STALE_S = 0.001  # estimate: 40 ticks of ring silence
LAW_TIMEOUT_TICKS = round(LAW_TIMEOUT_S * TICK_HZ)  # 200
PEER_STALE_TICKS = round(PEER_STALE_S * TICK_HZ)  # 40
SAFE_DAMPING_NMS_PER_RAD = 0.3  # source: odri_control_interface, Bolt
# estimate: a joint spinning this fast is out of control on a leg this size; crossing it is the
# "prevent hardware damage" cutoff of the paper.
JOINT_VELOCITY_LIMIT_RAD_S = 30.0

# A floating robot's IMU (a ring member): how old its newest sample may be before a board stops trusting it,
# and what the board then does: latch SAFE, or run its law without the IMU's columns (the joint-only law).
# estimate: five samples at 1 kHz, as long as the law watchdog's default; the master board publishes none.
IMU_STALE_S = 0.005
IMU_STALE_TICKS = round(IMU_STALE_S * TICK_HZ)  # 200
IMU_STALE_SAFE, IMU_STALE_JOINT_ONLY = "safe", "joint_only"
IMU_STALE_ACTIONS = (IMU_STALE_SAFE, IMU_STALE_JOINT_ONLY)

# Velocity estimate: the low-pass above, or the raw encoder difference.
VELOCITY_LPF, VELOCITY_DIFF = "lpf", "diff"
VELOCITY_FILTERS = (VELOCITY_LPF, VELOCITY_DIFF)
# The SAFE law: damping with SAFE_DAMPING_NMS_PER_RAD, or zero torque.
SAFE_DAMPING, SAFE_ZERO = "damping", "zero"
SAFE_MODES = (SAFE_DAMPING, SAFE_ZERO)


class FirmwareConfigError(ConfigError):
    """A firmware setting is invalid: `field` and `value` name it; the message also gives the valid range."""


@dataclasses.dataclass(frozen=True)
class FirmwareConfig:
    """Everything one uOmodri needs to know, identical on every board of the ring.

    ``joint_index[b]`` lists the robot joints (indices into the 6-joint vector)
    that board ``b`` drives; the full state x = (q, v) has 2 * n_joints entries.
    With ``imu`` (a floating robot) the ring has one more member after the boards, the IMU, and
    x = (θ, q, ω, v) has 2 * n_joints + 6 (boards/state_layout.py).
    The defaults are this module's constants, each with its source;
    RunConfig.firmware_config() passes them explicitly.
    """

    joint_index: tuple[tuple[int, int], ...]
    n_joints: int = 6
    tick_hz: int = TICK_HZ
    decimation: int = 1  # D: the law runs every D ticks (40 kHz / D)
    hop_ticks: int = RING_HOP_TICKS  # H: one ring hop takes H ticks
    publish_every_ticks: int = PUBLISH_EVERY_TICKS
    velocity_filter: str = VELOCITY_LPF
    velocity_cutoff_hz: float = VELOCITY_CUTOFF_HZ
    torque_limit_nm: float = TORQUE_LIMIT_NM
    law_timeout_ticks: int = LAW_TIMEOUT_TICKS
    peer_stale_ticks: int = PEER_STALE_TICKS
    safe_mode: str = SAFE_DAMPING
    safe_damping_nms_per_rad: float = SAFE_DAMPING_NMS_PER_RAD
    joint_velocity_limit_rad_s: float = JOINT_VELOCITY_LIMIT_RAD_S
    imu: bool = False
    imu_stale_ticks: int = IMU_STALE_TICKS
    imu_stale_action: str = IMU_STALE_SAFE

    def __post_init__(self) -> None:
        _positive_int(self, "tick_hz")
        _positive_int(self, "decimation")
        _positive_int(self, "hop_ticks")
        _positive_int(self, "publish_every_ticks")
        _positive_int(self, "law_timeout_ticks")
        _positive_int(self, "peer_stale_ticks")
        _positive_int(self, "n_joints")
        _positive_int(self, "imu_stale_ticks")
        if not isinstance(self.imu, bool):
            raise FirmwareConfigError(f"imu must be true or false, got {self.imu!r}", field="imu", value=self.imu,
                                      expected="true or false")  # fmt: skip
        if self.imu_stale_action not in IMU_STALE_ACTIONS:
            raise FirmwareConfigError(f"imu_stale_action {self.imu_stale_action!r} unknown; valid: "
                                      f"{', '.join(IMU_STALE_ACTIONS)}", field="imu_stale_action",
                                      value=self.imu_stale_action, expected=f"one of {', '.join(IMU_STALE_ACTIONS)}")  # fmt: skip
        if self.tick_hz % self.decimation:
            raise FirmwareConfigError(
                f"decimation D={self.decimation} does not divide the {self.tick_hz} Hz tick; "
                f"the feedback rate {self.tick_hz}/D must be an integer number of ticks",
                field="decimation", value=self.decimation, expected=f"a divisor of {self.tick_hz}",
            )
        if self.velocity_filter not in VELOCITY_FILTERS:
            raise FirmwareConfigError(
                f"velocity_filter {self.velocity_filter!r} unknown; valid: {', '.join(VELOCITY_FILTERS)}",
                field="velocity_filter", value=self.velocity_filter, expected=f"one of {', '.join(VELOCITY_FILTERS)}",
            )
        if self.safe_mode not in SAFE_MODES:
            raise FirmwareConfigError(f"safe_mode {self.safe_mode!r} unknown; valid: {', '.join(SAFE_MODES)}",
                                      field="safe_mode", value=self.safe_mode, expected=f"one of {', '.join(SAFE_MODES)}")  # fmt: skip
        for name in ("velocity_cutoff_hz", "torque_limit_nm", "joint_velocity_limit_rad_s"):
            _positive_float(self, name)
        if not is_finite_non_negative(self.safe_damping_nms_per_rad):
            raise FirmwareConfigError(
                f"safe_damping_nms_per_rad must be finite and >= 0, got {self.safe_damping_nms_per_rad!r}",
                field="safe_damping_nms_per_rad", value=self.safe_damping_nms_per_rad, expected="finite and >= 0",
            )
        if self.velocity_cutoff_hz >= self.tick_hz / 2:
            raise FirmwareConfigError(
                f"velocity_cutoff_hz={self.velocity_cutoff_hz} must be below the Nyquist rate {self.tick_hz / 2} Hz",
                field="velocity_cutoff_hz", value=self.velocity_cutoff_hz, expected=f"< {self.tick_hz / 2} Hz",
            )
        seen = [j for pair in self.joint_index for j in pair]
        if any(len(pair) != 2 for pair in self.joint_index) or sorted(seen) != list(range(self.n_joints)):
            raise FirmwareConfigError(
                f"joint_index {self.joint_index} must give each board 2 joints and cover joints "
                f"0..{self.n_joints - 1} exactly once",
                field="joint_index", value=self.joint_index, expected="2 joints per board covering every joint once",
            )

        ring_delay = ring_delay_ticks(self.hop_ticks, self.n_members)
        if self.peer_stale_ticks <= ring_delay:
            raise FirmwareConfigError(
                f"peer_stale_ticks={self.peer_stale_ticks} must exceed the ring's own delay "
                f"hop_ticks * (ring members - 1) = {ring_delay}, or a healthy ring would latch stale_peer",
                field="peer_stale_ticks", value=self.peer_stale_ticks, expected=f"> {ring_delay}",
            )

    @property
    def n_boards(self) -> int:
        return len(self.joint_index)

    @property
    def n_members(self) -> int:
        """Members of the ring: the boards, then a floating robot's IMU."""
        return self.n_boards + (1 if self.imu else 0)

    @property
    def imu_member(self) -> int:
        """The IMU's index on the ring (after the boards); only with imu."""
        return self.n_boards

    @property
    def layout(self) -> StateLayout:
        """Where each quantity sits in x: (q, v), or (θ, q, ω, v) with the IMU."""
        return StateLayout(self.n_joints, floating=self.imu)

    @property
    def n_base(self) -> int:
        return self.layout.n_base

    @property
    def n_position(self) -> int:
        return self.layout.n_position

    @property
    def n_state(self) -> int:
        return self.layout.n_state

    @property
    def feedback_hz(self) -> float:
        return self.tick_hz / self.decimation

    @property
    def dt_s(self) -> float:
        return 1.0 / self.tick_hz

    @property
    def velocity_alpha(self) -> float:
        """Discrete first-order low-pass gain; 1.0 means the raw difference."""
        if self.velocity_filter == VELOCITY_DIFF:
            return 1.0
        return 1.0 - math.exp(-2.0 * math.pi * self.velocity_cutoff_hz * self.dt_s)

    def index_array(self) -> np.ndarray:
        return np.array(self.joint_index, dtype=np.int64)

    def predecessor(self, board_id: int) -> int:
        """The member whose frames this member receives (ring 0 -> 1 -> ... -> B-1 [-> IMU] -> 0)."""
        return (board_id - 1) % self.n_members


def _positive_int(cfg: FirmwareConfig, name: str) -> None:
    value = getattr(cfg, name)
    if not is_positive_int(value):
        raise FirmwareConfigError(f"{name} must be a positive integer, got {value!r}", field=name, value=value,
                                  expected="a positive integer")  # fmt: skip


def _positive_float(cfg: FirmwareConfig, name: str) -> None:
    value = getattr(cfg, name)
    if not is_finite_positive(value):
        raise FirmwareConfigError(f"{name} must be a finite positive number, got {value!r}", field=name, value=value,
                                  expected="a finite positive number")  # fmt: skip
