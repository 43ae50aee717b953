"""The robot a run drives: its robot file (Bolt's numbers as module constants), board map and Pinocchio model.

Pinocchio and MuJoCo are both built from the same URDF (the robot file's), so
the controller's model and the plant's rigid bodies cannot drift apart.
"""

from __future__ import annotations

import dataclasses
import functools
import pathlib

import numpy as np

from vhfi.dynamics.errors import ConfigError, ModelError
from vhfi.dynamics.robot_file import RobotFile, check_against_urdf, find_urdf, load_robot

# Bolt's numbers come from its robot file (dynamics/robots/bolt.toml), each with its source there.
BOLT = load_robot("bolt", check_urdf=False)  # the URDF is checked where a model is built from it

JOINT_NAMES: tuple[str, ...] = BOLT.joints
N_JOINTS = len(JOINT_NAMES)
N_STATE = 2 * N_JOINTS  # x = (q, v)

(RIGHT_FOOT_FRAME,) = BOLT.task_frames  # the foot the inverse-dynamics controller tracks
(LEFT_FOOT_FRAME,) = (f for f in BOLT.feet if f != RIGHT_FOOT_FRAME)

# Three uOmodri boards of two motors each (the file says why this map).
DEFAULT_BOARD_MAP: tuple[tuple[str, str], ...] = BOLT.boards

# Posture held by the left leg and the start of every run [rad].
Q_HOME_RAD = np.array(BOLT.home_rad)
Q_HOME_RAD.setflags(write=False)


@functools.lru_cache(maxsize=16)
def robot_of(name_or_path: str) -> RobotFile:
    """A robot file by built-in name or path, read and checked once per process; not against its URDF, which
    would load Pinocchio in every process that reads a RunConfig (checked_robot does, where a run starts)."""
    return load_robot(name_or_path, check_urdf=False)


@functools.lru_cache(maxsize=16)
def checked_robot(name_or_path: str) -> RobotFile:
    """robot_of, checked against its URDF too (joints, their order, frames), before anything starts: by the
    fleet file's parser (a user's file) and by the in-process executor."""
    robot = robot_of(name_or_path)
    check_against_urdf(robot)
    return robot


@dataclasses.dataclass(frozen=True)
class BoardMap:
    """Which joints each board drives; validated against the robot's joint names (Bolt's by default)."""

    boards: tuple[tuple[str, ...], ...] = DEFAULT_BOARD_MAP
    joints: tuple[str, ...] = JOINT_NAMES  # the robot's joints, in state order

    @classmethod
    def of(cls, robot: RobotFile) -> "BoardMap":
        """The robot file's own map."""
        return cls(robot.boards, robot.joints)

    def __post_init__(self) -> None:
        seen: list[str] = []
        for board_id, joints in enumerate(self.boards):
            if len(joints) != 2:
                raise ConfigError(f"board {board_id} drives {len(joints)} joints; a uOmodri drives exactly 2")
            for name in joints:
                if name not in self.joints:
                    raise ConfigError(f"board {board_id}: unknown joint {name!r}; valid joints: {', '.join(self.joints)}")
                seen.append(name)
        missing = sorted(set(self.joints) - set(seen))
        duplicated = sorted({n for n in seen if seen.count(n) > 1})
        if missing or duplicated:
            raise ConfigError(f"board map must cover each joint exactly once; missing {missing}, duplicated {duplicated}")

    @property
    def n_boards(self) -> int:
        return len(self.boards)

    def joint_indices(self, board_id: int) -> tuple[int, ...]:
        """Indices into the joint vector (the robot's joint order) of one board's motors."""
        if not 0 <= board_id < self.n_boards:
            raise ConfigError(f"unknown board {board_id}; valid boards: 0..{self.n_boards - 1}")
        return tuple(self.joints.index(name) for name in self.boards[board_id])

    def index_array(self) -> np.ndarray:
        """(n_boards, 2) joint indices, for the batched firmware."""
        return np.array([self.joint_indices(b) for b in range(self.n_boards)], dtype=np.int64)



def find_bolt_urdf(urdf_path: str | pathlib.Path | None = None) -> pathlib.Path:
    """Bolt's URDF: an explicit path, or bolt.toml's (inside the installed example-robot-data)."""
    return find_urdf(BOLT, urdf_path)


@functools.lru_cache(maxsize=8)
def _load_pinocchio(urdf: str, robot_name: str, joints: tuple[str, ...]):
    import pinocchio as pin

    try:
        model = pin.buildModelFromUrdf(urdf)
    except Exception as exc:  # Pinocchio raises bare RuntimeErrors on parse failures
        raise ModelError(f"could not parse URDF {urdf}: {exc}") from exc
    names = tuple(model.names[1:])
    if names != joints or model.nq != len(joints) or model.nv != len(joints):
        raise ModelError(f"URDF {urdf} has joints {names}; expected {robot_name}'s {joints}")
    return model


def pinocchio_model(urdf_path: str | pathlib.Path | None = None, robot: RobotFile | None = None):
    """The fixed-base robot (Bolt when None) as a Pinocchio model: revolute joints, rigid bodies only."""
    robot = BOLT if robot is None else robot
    return _load_pinocchio(str(find_urdf(robot, urdf_path)), robot.name, robot.joints)
