"""Firmware configuration: one frozen value per board bank, validated on construction."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from vhfi.schema.errors import VhfiError

from vhfi.boards.ring import ring_delay_ticks

TICK_HZ = 40_000

VELOCITY_FILTERS = ("lpf", "diff")
SAFE_MODES = ("damping", "zero")


class FirmwareConfigError(VhfiError, ValueError):
    """A firmware setting is invalid; the message names it and the valid range."""


@dataclasses.dataclass(frozen=True)
class FirmwareConfig:
    """Everything one uOmodri needs to know, identical on every board of the ring.

    ``joint_index[b]`` lists the robot joints (indices into the 6-joint vector)
    that board ``b`` drives; the full state x = (q, v) has 2 * n_joints entries.
    The defaults mirror dynamics/parameters.py, which gives each value's
    source; RunConfig.firmware_config() passes them explicitly.
    """

    joint_index: tuple[tuple[int, int], ...]
    n_joints: int = 6
    tick_hz: int = TICK_HZ
    decimation: int = 1  # D: the law runs every D ticks (40 kHz / D)
    hop_ticks: int = 1  # H: one ring hop takes H ticks
    publish_every_ticks: int = 40  # BoardState at 1 kHz
    velocity_filter: str = "lpf"
    # estimate: first-order low-pass on the encoder difference; the
    # sensitivity sweep varies it.
    velocity_cutoff_hz: float = 1000.0
    torque_limit_nm: float = 2.7  # 12 A * 0.025 Nm/A * 9 (joint side)
    law_timeout_ticks: int = 200  # 5 ms: uOmodri SPI timeout
    peer_stale_ticks: int = 40  # 1 ms of ring silence
    safe_mode: str = "damping"
    safe_damping_nms_per_rad: float = 0.3  # odri_control_interface on Bolt
    joint_velocity_limit_rad_s: float = 30.0

    def __post_init__(self) -> None:
        _positive_int(self, "tick_hz")
        _positive_int(self, "decimation")
        _positive_int(self, "hop_ticks")
        _positive_int(self, "publish_every_ticks")
        _positive_int(self, "law_timeout_ticks")
        _positive_int(self, "peer_stale_ticks")
        _positive_int(self, "n_joints")
        if self.tick_hz % self.decimation:
            raise FirmwareConfigError(
                f"decimation D={self.decimation} does not divide the {self.tick_hz} Hz tick; "
                f"the feedback rate {self.tick_hz}/D must be an integer number of ticks"
            )
        if self.velocity_filter not in VELOCITY_FILTERS:
            raise FirmwareConfigError(
                f"velocity_filter {self.velocity_filter!r} unknown; valid: {', '.join(VELOCITY_FILTERS)}"
            )
        if self.safe_mode not in SAFE_MODES:
            raise FirmwareConfigError(f"safe_mode {self.safe_mode!r} unknown; valid: {', '.join(SAFE_MODES)}")
        for name in ("velocity_cutoff_hz", "torque_limit_nm", "joint_velocity_limit_rad_s"):
            _positive_float(self, name)
        if not (math.isfinite(self.safe_damping_nms_per_rad) and self.safe_damping_nms_per_rad >= 0):
            raise FirmwareConfigError(
                f"safe_damping_nms_per_rad must be finite and >= 0, got {self.safe_damping_nms_per_rad!r}"
            )
        if self.velocity_cutoff_hz >= self.tick_hz / 2:
            raise FirmwareConfigError(
                f"velocity_cutoff_hz={self.velocity_cutoff_hz} must be below the Nyquist rate {self.tick_hz / 2} Hz"
            )
        seen = [j for pair in self.joint_index for j in pair]
        if any(len(pair) != 2 for pair in self.joint_index) or sorted(seen) != list(range(self.n_joints)):
            raise FirmwareConfigError(
                f"joint_index {self.joint_index} must give each board 2 joints and cover joints "
                f"0..{self.n_joints - 1} exactly once"
            )

        ring_delay = ring_delay_ticks(self.hop_ticks, self.n_boards)
        if self.peer_stale_ticks <= ring_delay:
            raise FirmwareConfigError(
                f"peer_stale_ticks={self.peer_stale_ticks} must exceed the ring's own delay "
                f"hop_ticks * (n_boards - 1) = {ring_delay}, or a healthy ring would latch stale_peer"
            )

    @property
    def n_boards(self) -> int:
        return len(self.joint_index)

    @property
    def n_state(self) -> int:
        return 2 * self.n_joints

    @property
    def feedback_hz(self) -> float:
        return self.tick_hz / self.decimation

    @property
    def dt_s(self) -> float:
        return 1.0 / self.tick_hz

    @property
    def velocity_alpha(self) -> float:
        """Discrete first-order low-pass gain; 1.0 means the raw difference."""
        if self.velocity_filter == "diff":
            return 1.0
        return 1.0 - math.exp(-2.0 * math.pi * self.velocity_cutoff_hz * self.dt_s)

    def index_array(self) -> np.ndarray:
        return np.array(self.joint_index, dtype=np.int64)

    def predecessor(self, board_id: int) -> int:
        """The board whose frames this board receives (ring 0 -> 1 -> ... -> 0)."""
        return (board_id - 1) % self.n_boards


def _positive_int(cfg: FirmwareConfig, name: str) -> None:
    value = getattr(cfg, name)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise FirmwareConfigError(f"{name} must be a positive integer, got {value!r}")


def _positive_float(cfg: FirmwareConfig, name: str) -> None:
    value = getattr(cfg, name)
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise FirmwareConfigError(f"{name} must be a finite positive number, got {value!r}")
