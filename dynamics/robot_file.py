"""A robot described by a file: its URDF, joints, boards, stand, frames and physical parameters.

Built-in robots are `dynamics/robots/<name>.toml`; a path loads a user's own file the same way.
`load_robot` checks everything before anything starts and names the file and the field of the first
problem. The format is documented in docs/architecture.md ("Robot files").

Physical parameters are written `{ value = X, source = "..." }` for a published figure or
`{ value = X, estimate = "why" }` where none is published, as dynamics/parameters.py does for
Bolt's defaults. [actuator], [transmission] and [friction] hold every joint's values; a
[per_joint.<JOINT>] table overrides some of them for one joint.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import tomllib
import xml.etree.ElementTree as ET
from collections.abc import Mapping

from vhfi.dynamics.errors import ConfigError, ModelError

BUILT_IN_DIR = pathlib.Path(__file__).resolve().parent / "robots"
ERD_PREFIX = "example-robot-data/"  # a URDF inside the installed example-robot-data package
JOINTS_PER_BOARD = 2  # a uOmodri drives two motors

# Each per-joint parameter group, its parameters, and whether a value must be > 0 (else >= 0).
PARAMETERS: dict[str, dict[str, bool]] = {
    "actuator": {"kt_nm_per_a": True, "gear_ratio": True, "current_limit_a": True, "rotor_inertia_kgm2": True,
                 "encoder_counts_per_motor_turn": True},
    "transmission": {"belt_stiffness_nm_per_rad": True, "belt_damping_nms_per_rad": False},
    "friction": {"coulomb_nm": False, "viscous_nms_per_rad": False},
    "safety": {"safe_damping_nms_per_rad": False, "joint_velocity_limit_rad_s": True},
}  # fmt: skip
INTEGER_PARAMETERS = frozenset({"encoder_counts_per_motor_turn"})
TOP_KEYS = frozenset({"name", "urdf", "joints", "home_rad", "boards", "stand", "ground", "imu", "frames", "per_joint",
                      *PARAMETERS})
# A floating robot's [ground] and [imu] values: each { value = X, source | estimate }, all > 0 unless listed.
GROUND_VALUES = ("foot_radius_m", "friction_coefficient")
IMU_VALUES = ("sample_rate_hz", "attitude_rate_hz", "latency_s", "gyro_noise_rad_s", "gyro_bias_rad_s",
              "accel_noise_m_s2", "accel_bias_m_s2", "filter_gain_rad_s")
IMU_MAY_BE_ZERO = frozenset({"latency_s", "gyro_noise_rad_s", "gyro_bias_rad_s", "accel_noise_m_s2", "accel_bias_m_s2"})


class RobotFileError(ConfigError):
    """A robot file that cannot be used: the message names the file and the field."""


@dataclasses.dataclass(frozen=True)
class Sourced:
    """A physical value and where it comes from: a citation, or why it is an estimate."""

    value: float
    source: str = ""
    estimate: str = ""

    @property
    def is_estimate(self) -> bool:
        return bool(self.estimate)


@dataclasses.dataclass(frozen=True)
class Stand:
    fixed_base: bool
    height_m: float  # [m] the base link's origin above the world's
    attitude_rpy_rad: tuple[float, float, float]  # [rad] roll, pitch, yaw of the base


@dataclasses.dataclass(frozen=True)
class Ground:
    """A floating robot on a ground plane: its free base, the frames that touch the ground, their contact."""

    base_frame: str  # the floating base link (its free joint, and the IMU's mount)
    contact_frames: tuple[str, ...]  # feet that stand on the ground, each a ball of foot_radius_m
    foot_radius_m: Sourced
    friction_coefficient: Sourced  # Coulomb, foot on ground


@dataclasses.dataclass(frozen=True)
class ImuSpec:
    """The IMU on the master board: rates, latency, noise and bias (one value each, every axis alike)."""

    sample_rate_hz: Sourced  # gyroscope and accelerometer
    attitude_rate_hz: Sourced  # the attitude estimate
    latency_s: Sourced  # from a sample's instant to its arrival on the ring
    gyro_noise_rad_s: Sourced  # white noise, standard deviation per sample
    gyro_bias_rad_s: Sourced  # a constant bias per axis, its standard deviation (drawn once per run)
    accel_noise_m_s2: Sourced
    accel_bias_m_s2: Sourced
    filter_gain_rad_s: Sourced  # the attitude filter's accelerometer correction gain

    def value(self, name: str) -> float:
        return getattr(self, name).value


@dataclasses.dataclass(frozen=True)
class RobotFile:
    """One robot, checked: joints in the joint vector's order, boards of two motors each (board 0 first)."""

    name: str
    path: pathlib.Path  # the file it was read from
    urdf: pathlib.Path
    joints: tuple[str, ...]
    home_rad: tuple[float, ...]
    boards: tuple[tuple[str, str], ...]
    boards_provenance: Sourced  # value unused: where the wiring comes from
    stand: Stand | None  # None: a floating robot on the ground
    feet: tuple[str, ...]
    task_frames: tuple[str, ...]
    # group -> parameter -> one Sourced per joint, in joint order
    parameters: Mapping[str, Mapping[str, tuple[Sourced, ...]]]
    ground: Ground | None = None  # a floating robot's ground, base and feet
    imu: ImuSpec | None = None  # a floating robot's IMU

    @property
    def floating(self) -> bool:
        """The base is free on the ground (its attitude from the IMU in x), not fixed on a stand."""
        return self.ground is not None

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def n_boards(self) -> int:
        return len(self.boards)

    def parameter(self, group: str, name: str) -> tuple[Sourced, ...]:
        return self.parameters[group][name]

    def uniform(self, group: str, name: str) -> float:
        """A parameter every joint shares; an error if the joints differ (per_joint overrides)."""
        values = {p.value for p in self.parameters[group][name]}
        if len(values) != 1:
            raise RobotFileError(f"{self.path}: [{group}] {name} differs between joints ([per_joint] overrides); "
                                 "the plant and firmware take one value for the whole robot so far: give it once, "
                                 "in [" + group + "]", field=f"{group}.{name}")  # fmt: skip
        return values.pop()


def built_in_robots() -> list[str]:
    return sorted(p.stem for p in BUILT_IN_DIR.glob("*.toml"))


def is_built_in_robot(name: str) -> bool:
    """name is a built-in robot's (not a path to a file)."""
    return not name.endswith(".toml") and "/" not in name and (BUILT_IN_DIR / f"{name}.toml").is_file()


def robot_path(name_or_path: str | pathlib.Path) -> pathlib.Path:
    """A built-in robot's file by name, or a file of the user's own by path."""
    text = str(name_or_path)
    path = pathlib.Path(text)
    if text.endswith(".toml") or path.is_file():
        if not path.is_file():
            raise RobotFileError(f"robot file {path} not found", field="robot")
        return path.resolve()
    built_in = BUILT_IN_DIR / f"{text}.toml"
    if not built_in.is_file():
        raise RobotFileError(f"unknown robot {text!r}: expected a built-in robot ({', '.join(built_in_robots())}) "
                             "or the path of a robot .toml file", field="robot")  # fmt: skip
    return built_in


def load_robot(name_or_path: str | pathlib.Path, check_urdf: bool = True) -> RobotFile:
    """Read and check a robot file; check_urdf also checks its joints and frames against the URDF."""
    path = robot_path(name_or_path)
    try:
        with path.open("rb") as fh:  # TOML is UTF-8 whatever the locale
            table = tomllib.load(fh)
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise RobotFileError(f"{path}: not a readable TOML file: {exc}") from None
    robot = _Reader(path, table).robot()
    if check_urdf:
        check_against_urdf(robot)
    return robot


def check_against_urdf(robot: RobotFile) -> None:
    """The URDF's actuated joints are exactly the file's joints, and every frame named exists in it."""
    if not robot.urdf.is_file():
        hint = " (is example-robot-data installed?)" if str(robot.urdf).startswith(ERD_PREFIX) else ""
        raise RobotFileError(f"{robot.path}: urdf: {robot.urdf} not found{hint}", field="urdf")
    try:
        root = ET.parse(robot.urdf).getroot()
    except (OSError, ET.ParseError) as exc:
        raise RobotFileError(f"{robot.path}: urdf: {robot.urdf} cannot be read as XML: {exc}", field="urdf") from None
    moving = {j.get("name"): j.get("type") for j in root.iter("joint") if j.get("type") != "fixed"}
    frames = {e.get("name") for e in root.iter() if e.tag in ("link", "joint")}
    extra, missing = sorted(set(moving) - set(robot.joints)), sorted(set(robot.joints) - set(moving))
    if extra or missing:
        raise RobotFileError(f"{robot.path}: joints: they do not match the URDF {robot.urdf.name}: the URDF has "
                             f"{extra or 'no'} more, the file {missing or 'no'} more", field="joints")  # fmt: skip
    odd = sorted(name for name, kind in moving.items() if kind != "revolute")
    if odd:
        raise RobotFileError(f"{robot.path}: joints: {odd} are not revolute in {robot.urdf.name}; a uOmodri motor "
                             "drives a revolute joint (one angle, one velocity)", field="joints")  # fmt: skip
    tree_order = _tree_order(robot.urdf)
    if tree_order is not None and tree_order != robot.joints:
        raise RobotFileError(f"{robot.path}: joints: listed as {list(robot.joints)}, but the models built from "
                             f"{robot.urdf.name} order them {list(tree_order)}; list them in that order",
                             field="joints")  # fmt: skip
    checked = [("frames.feet", robot.feet), ("frames.task", robot.task_frames)]
    if robot.ground is not None:
        checked += [("ground.base_frame", (robot.ground.base_frame,)), ("ground.contact_frames", robot.ground.contact_frames)]
    for field, names in checked:
        for name in names:
            if name not in frames:
                raise RobotFileError(f"{robot.path}: {field}: {name!r} is no link or joint of {robot.urdf.name}",
                                     field=field)  # fmt: skip


def _tree_order(urdf: pathlib.Path) -> tuple[str, ...] | None:
    """The joint order Pinocchio (and so the controllers) gives the URDF; None without Pinocchio."""
    try:
        import pinocchio as pin
    except ImportError:
        return None
    try:
        return tuple(pin.buildModelFromUrdf(str(urdf)).names[1:])
    except Exception:  # noqa: BLE001 - Pinocchio raises bare RuntimeErrors; the XML checks above stand
        return None


def cmeel_prefixes() -> list[str]:
    """Where pip-installed cmeel packages (example-robot-data, Pinocchio) keep their files."""
    import site
    import sys

    roots = list(site.getsitepackages()) + [p for p in sys.path if p.endswith("site-packages")]
    return [str(pathlib.Path(r) / "cmeel.prefix") for r in dict.fromkeys(roots)]


def find_urdf(robot: RobotFile, urdf_path: str | pathlib.Path | None = None) -> pathlib.Path:
    """The URDF a model of robot is built from: urdf_path when given (RunConfig.urdf_path), else the file's."""
    path = robot.urdf if urdf_path is None else pathlib.Path(urdf_path)
    if not path.is_file():
        hint = ("; run `make .venv` (example-robot-data) or pass --urdf" if urdf_path is None
                else f"; pass the path of the {robot.name} URDF or install example-robot-data")  # fmt: skip
        raise ModelError(f"URDF not found at {path} (robot {robot.name}){hint}")
    return path


def _erd_robots_dir() -> pathlib.Path | None:
    for prefix in cmeel_prefixes():
        candidate = pathlib.Path(prefix) / "share" / "example-robot-data" / "robots"
        if candidate.is_dir():
            return candidate
    return None


class _Reader:
    """Reads one file's table, field by field, into a RobotFile; every error names the file and field."""

    def __init__(self, path: pathlib.Path, table: dict):
        self.path = path
        self.table = table

    def fail(self, field: str, problem: str) -> RobotFileError:
        return RobotFileError(f"{self.path}: {field}: {problem}", field=field)

    def robot(self) -> RobotFile:
        unknown = sorted(set(self.table) - TOP_KEYS)
        if unknown:
            raise self.fail(unknown[0], f"unknown key; expected one of {', '.join(sorted(TOP_KEYS))}")
        joints = self._names("joints", self._require("joints"))
        if len(set(joints)) != len(joints):
            raise self.fail("joints", f"a joint is listed twice: {list(joints)}")
        home = self._numbers("home_rad", self._require("home_rad"), len(joints))
        return RobotFile(
            name=self._text("name"), path=self.path, urdf=self._urdf(), joints=joints, home_rad=home,
            boards=self._boards(joints), boards_provenance=self._provenance("boards", self._table("boards")),
            stand=self._stand(), feet=self._frames("feet"), task_frames=self._frames("task"),
            parameters=self._parameters(joints), ground=self._ground(), imu=self._imu(),
        )  # fmt: skip

    def _require(self, key: str, table: dict | None = None, where: str = ""):
        table = self.table if table is None else table
        if key not in table:
            raise self.fail(f"{where}{key}", "missing")
        return table[key]

    def _table(self, key: str) -> dict:
        value = self._require(key)
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a table, got {value!r}")
        return value

    def _text(self, key: str) -> str:
        value = self._require(key)
        if not isinstance(value, str) or not value:
            raise self.fail(key, f"expected a non-empty string, got {value!r}")
        return value

    def _names(self, field: str, value) -> tuple[str, ...]:
        if not isinstance(value, list) or not value or not all(isinstance(v, str) and v for v in value):
            raise self.fail(field, f"expected a list of names, got {value!r}")
        return tuple(value)

    def _numbers(self, field: str, value, length: int) -> tuple[float, ...]:
        if not isinstance(value, list) or len(value) != length or not all(_finite(v) for v in value):
            raise self.fail(field, f"expected {length} finite numbers, got {value!r}")
        return tuple(float(v) for v in value)

    def _urdf(self) -> pathlib.Path:
        text = self._text("urdf")
        if text.startswith(ERD_PREFIX):
            robots = _erd_robots_dir()
            # Not installed: kept as written, and check_against_urdf says so where a model needs it.
            return pathlib.Path(text) if robots is None else robots / text[len(ERD_PREFIX):]
        path = pathlib.Path(text)
        return path if path.is_absolute() else (self.path.parent / path).resolve()

    def _boards(self, joints: tuple[str, ...]) -> tuple[tuple[str, str], ...]:
        boards = self._table("boards")
        unknown = sorted(set(boards) - {"map", "source", "estimate"})
        if unknown:
            raise self.fail(f"boards.{unknown[0]}", "unknown key; expected map, and source or estimate")
        board_map = self._require("map", boards, "boards.")
        if not isinstance(board_map, list) or not board_map:
            raise self.fail("boards.map", f"expected a list of boards, each a list of {JOINTS_PER_BOARD} joints")
        seen: dict[str, int] = {}
        for b, pair in enumerate(board_map):
            names = self._names(f"boards.map[{b}]", pair)
            if len(names) != JOINTS_PER_BOARD:
                raise self.fail(f"boards.map[{b}]", f"board {b} drives {len(names)} joints; a uOmodri drives "
                                                    f"exactly {JOINTS_PER_BOARD}")  # fmt: skip
            for name in names:
                if name not in joints:
                    raise self.fail(f"boards.map[{b}]", f"unknown joint {name!r}; the joints are {', '.join(joints)}")
                if name in seen:
                    raise self.fail(f"boards.map[{b}]", f"joint {name!r} is also on board {seen[name]}")
                seen[name] = b
        missing = [j for j in joints if j not in seen]
        if missing:
            raise self.fail("boards.map", f"joints on no board: {missing}")
        return tuple((pair[0], pair[1]) for pair in board_map)

    def _provenance(self, field: str, table: dict) -> Sourced:
        given = [k for k in ("source", "estimate") if k in table]
        if len(given) != 1 or not isinstance(table[given[0]], str) or not table[given[0]].strip():
            raise self.fail(field, "expected exactly one of source = \"...\" (published) or estimate = \"why\"")
        source, estimate = table.get("source", ""), table.get("estimate", "")
        return Sourced(0.0, source, estimate)

    def _known_keys(self, key: str, table: dict, known: tuple[str, ...]) -> None:
        unknown = sorted(set(table) - set(known))
        if unknown:
            raise self.fail(f"{key}.{unknown[0]}", f"unknown key; expected {', '.join(known)}")

    def _stand(self) -> Stand | None:
        if ("stand" in self.table) == ("ground" in self.table):
            raise self.fail("stand", "expected exactly one of [stand] (fixed on a stand) or [ground] (floating on "
                                     "a ground plane, with [imu])")  # fmt: skip
        if "ground" in self.table:
            return None
        stand = self._table("stand")
        self._known_keys("stand", stand, ("fixed_base", "height_m", "attitude_rpy_rad"))
        fixed = self._require("fixed_base", stand, "stand.")
        if not isinstance(fixed, bool):
            raise self.fail("stand.fixed_base", f"expected true or false, got {fixed!r}")
        if not fixed:
            raise self.fail("stand.fixed_base", "a robot on a stand has a fixed base; a floating robot has a [ground] "
                                                "table (and [imu]) instead of [stand]")  # fmt: skip
        height = self._require("height_m", stand, "stand.")
        if not _finite(height):
            raise self.fail("stand.height_m", f"expected a finite number, got {height!r}")
        rpy = self._numbers("stand.attitude_rpy_rad", self._require("attitude_rpy_rad", stand, "stand."), 3)
        if any(rpy):
            # Neither model reads the stand's attitude yet: a tilted stand would silently hang level.
            raise self.fail("stand.attitude_rpy_rad", f"a tilted stand is not modelled yet; expected [0, 0, 0], "
                                                      f"got {list(rpy)}")  # fmt: skip
        return Stand(fixed_base=fixed, height_m=float(height), attitude_rpy_rad=(rpy[0], rpy[1], rpy[2]))

    def _ground(self) -> Ground | None:
        if "ground" not in self.table:
            if "imu" in self.table:
                raise self.fail("imu", "an IMU is read for a floating robot only: add [ground], or remove [imu]")
            return None
        ground = self._table("ground")
        self._known_keys("ground", ground, ("base_frame", "contact_frames", *GROUND_VALUES))
        base = self._require("base_frame", ground, "ground.")
        if not isinstance(base, str) or not base:
            raise self.fail("ground.base_frame", f"expected the floating base link's name, got {base!r}")
        contacts = self._names("ground.contact_frames", self._require("contact_frames", ground, "ground."))
        values = {name: self._sourced(f"ground.{name}", self._require(name, ground, "ground."), name, True)
                  for name in GROUND_VALUES}  # fmt: skip
        return Ground(base_frame=base, contact_frames=contacts, **values)

    def _imu(self) -> ImuSpec | None:
        if "ground" not in self.table:
            return None
        if "imu" not in self.table:
            raise self.fail("imu", "missing: a floating robot's base attitude comes from its IMU")
        imu = self._table("imu")
        self._known_keys("imu", imu, IMU_VALUES)
        values = {name: self._sourced(f"imu.{name}", self._require(name, imu, "imu."), name,
                                      name not in IMU_MAY_BE_ZERO) for name in IMU_VALUES}  # fmt: skip
        spec = ImuSpec(**values)
        sample, attitude = spec.value("sample_rate_hz"), spec.value("attitude_rate_hz")
        if attitude > sample or abs(sample / attitude - round(sample / attitude)) > 1e-9:
            raise self.fail("imu.attitude_rate_hz", f"expected a whole divisor of sample_rate_hz = {sample:g} Hz, "
                                                    f"got {attitude:g} Hz")  # fmt: skip
        return spec

    def _frames(self, key: str) -> tuple[str, ...]:
        frames = self._table("frames")
        self._known_keys("frames", frames, ("feet", "task"))
        names = self._names(f"frames.{key}", self._require(key, frames, "frames."))
        if len(set(names)) != len(names):
            raise self.fail(f"frames.{key}", f"a frame is listed twice: {list(names)}")
        return names

    def _parameters(self, joints: tuple[str, ...]) -> dict[str, dict[str, tuple[Sourced, ...]]]:
        per_joint = self.table.get("per_joint", {})
        if not isinstance(per_joint, dict):
            raise self.fail("per_joint", "expected tables [per_joint.<JOINT>]")
        for joint, overrides in per_joint.items():
            if joint not in joints:
                raise self.fail(f"per_joint.{joint}", f"unknown joint; the joints are {', '.join(joints)}")
            if not isinstance(overrides, dict):
                raise self.fail(f"per_joint.{joint}", "expected a table of parameters")
            known = {name for group in PARAMETERS.values() for name in group}
            for name in overrides:
                if name not in known:
                    raise self.fail(f"per_joint.{joint}.{name}", f"unknown parameter; expected one of {sorted(known)}")
        out: dict[str, dict[str, tuple[Sourced, ...]]] = {}
        for group, names in PARAMETERS.items():
            table = self._table(group)
            unknown = sorted(set(table) - set(names))
            if unknown:
                raise self.fail(f"{group}.{unknown[0]}", f"unknown parameter; expected one of {sorted(names)}")
            out[group] = {}
            for name, positive in names.items():
                default = self._sourced(f"{group}.{name}", self._require(name, table, f"{group}."), name, positive)
                out[group][name] = tuple(
                    self._sourced(f"per_joint.{j}.{name}", per_joint[j][name], name, positive)
                    if name in per_joint.get(j, {}) else default
                    for j in joints
                )  # fmt: skip
        return out

    def _sourced(self, field: str, entry, name: str, positive: bool) -> Sourced:
        if not isinstance(entry, dict) or "value" not in entry or set(entry) - {"value", "source", "estimate"}:
            raise self.fail(field, 'expected { value = X, source = "..." } or { value = X, estimate = "why" }, '
                                   f"got {entry!r}")  # fmt: skip
        value = entry["value"]
        integer = name in INTEGER_PARAMETERS
        if integer and (isinstance(value, bool) or not isinstance(value, int)):
            raise self.fail(field, f"expected an integer, got {value!r}")
        if not _finite(value) or (value <= 0 if positive else value < 0):
            raise self.fail(field, f"expected a finite number {'> 0' if positive else '>= 0'}, got {value!r}")
        provenance = self._provenance(field, entry)
        return Sourced(value if integer else float(value), provenance.source, provenance.estimate)


MAX_INT = 2**31  # larger integers are typos, not robots (TOML's integers are unbounded)


def _finite(value) -> bool:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    return abs(value) < MAX_INT if isinstance(value, int) else math.isfinite(value)
