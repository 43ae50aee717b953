"""One run's configuration: plant, firmware, controller, linearizer; validated once."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping

from vhfi.boards.config import FirmwareConfig

from vhfi.dynamics.controllers.plugin import is_user_controller, load_controller_class
from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.linearizer import MODES
from vhfi.schema.modes import LAW_RICCATI
from vhfi.boards.config import PEER_STALE_TICKS, RING_HOP_TICKS, TICK_HZ, VELOCITY_CUTOFF_HZ
from vhfi.boards.ring import default_peer_stale_ticks
from vhfi.dynamics.parameters import HOST_LINK_LATENCY_TICKS, SafetyParams, default_law_timeout_s
from vhfi.dynamics.plant_profile import PlantProfile
from vhfi.dynamics.robot import BOLT, BoardMap, robot_of
from vhfi.dynamics.robot_file import RobotFile, find_urdf, is_built_in_robot, robot_path
from vhfi.schema.rules import is_finite_non_negative, is_finite_positive, is_int_at_least
from vhfi.dynamics.attitude_reference import AttitudeReference
from vhfi.dynamics.disturbance import PushParams
from vhfi.dynamics.imu import ImuRunParams
from vhfi.dynamics.linearizer import FLOATING_ONLY_MODES
from vhfi.dynamics.mpc_params import MpcParams
from vhfi.dynamics.run_options import (ControllerParams, attitude_from, board_map_from, controller_params_from,
                                       imu_from, kwargs_from_table, mpc_from, option, push_from, safety_from,
                                       show_board_map, show_controller_params, show_changed, show_safety)

CONTROLLERS = ("id", "rl", "mpc", "stand")
FIXED_BASE_CONTROLLERS = ("id", "rl", "mpc")  # they track feet on a stand; "stand" stands a floating robot
RL_PREFIX = "rl:"  # controller = "rl:<policy folder>": the rl controller with that policy
KD_RULES = ("paper", "critical")
# SafetyParams fields a robot file gives when the run does not: [safety] in dynamics/robots/<name>.toml.
ROBOT_SAFETY = ("safe_damping_nms_per_rad", "joint_velocity_limit_rad_s")


def drives_bolt(robot: RobotFile) -> bool:
    """Whether the RL policy can drive this robot: Bolt's joints, task frame and home posture."""
    return (robot.joints, robot.task_frames, robot.home_rad) == (BOLT.joints, BOLT.task_frames, BOLT.home_rad)


def default_settle_s(duration_s: float) -> float:
    """The metrics' settle time when none is given: 0.5 s, or a quarter of a short run."""
    return min(0.5, duration_s / 4)


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Everything that decides a trajectory. Two equal configs give equal bits.

    Each field is a run option (run_options.option): its help, unit and flag live here, and `vhfi experiment`'s
    flags and a fleet file's [run] keys are generated from them.
    """

    robot: str = option("bolt", "the robot: a built-in robot's name (bolt, solo12, solo12-ground) or the path of a robot file "
                              "(docs/architecture.md, \"Robot files\")")  # fmt: skip
    controller: str = option("id", "id, rl, rl:<policy folder>, mpc, stand (a floating robot), or a user controller "
                                   "'package.module:Class' (controllers/plugin.py)")  # fmt: skip
    controller_params: ControllerParams = option((), "a user controller's parameters, KEY=VALUE items "
                                                 "([run.controller_params]; read with RunConfig.param)",
                                                 parse=controller_params_from, show=show_controller_params,
                                                 flag="--controller-param")  # fmt: skip
    kp: float = option(500.0, "task-space stiffness Kp", unit="1/s^2")
    mpc: MpcParams = option(MpcParams(), "controller mpc: horizon, node step, iterations and weights, KEY=VALUE "
                            "items ([run.mpc]; dynamics/mpc_params.py)", parse=mpc_from, show=show_changed,
                            default_text="dynamics/mpc_params.py's")  # fmt: skip
    kd_rule: str = option("paper", "paper: Kd = sqrt(2 Kp); critical: 2 sqrt(Kp)")
    mode: str = option("interp", f"linearizer mode: {', '.join(MODES)}", flag="--modes")
    time_term: bool = option(False, "true: the law also expands in time, tau = A x + b + b_dot (t - t_k), b_dot = "
                                    "dtau/dt from the controller (any mode)")  # fmt: skip
    duration_s: float = option(5.0, "simulated seconds per run", unit="s", flag="--duration",
                               run_key=False)  # a fleet file sets it in [fleet] duration_s  # fmt: skip
    # A profile's name takes the robot file's parameters; a PlantProfile is taken as given.
    profile: PlantProfile | str = option("hardware", "plant profile: hardware or nominal, with the robot file's "
                                         "parameters", show=lambda p: getattr(p, "name", p))  # fmt: skip
    safety: SafetyParams = option(SafetyParams(), "board watchdog and SAFE law, KEY=VALUE items ([run.safety]); "
                                  "safe damping defaults to the robot file's", parse=safety_from, show=show_safety)  # fmt: skip
    # None: the robot file's map; joint names are checked against the robot's.
    board_map: BoardMap | None = option(None, "joints per board, board 0 first", parse=board_map_from,
                                        show=show_board_map, default_text="the robot file's map")  # fmt: skip
    controller_rate_hz: float = option(500.0, "controller rate (the paper's: ID 500, RL 200)", unit="Hz",
                                       flag="--rate")  # fmt: skip
    latency_ticks: int = option(HOST_LINK_LATENCY_TICKS, "host-link latency L", unit="ticks of 25 us")
    decimation: int = option(1, "board feedback decimation D (law rate 40 kHz / D)")
    hop_ticks: int = option(RING_HOP_TICKS, "ring hop delay H", unit="ticks of 25 us")
    velocity_filter: str = option("lpf", "board velocity estimate: lpf or diff")
    velocity_cutoff_hz: float = option(VELOCITY_CUTOFF_HZ, "velocity low-pass cutoff", unit="Hz")
    radius_m: float = option(0.04, "circle radius", unit="m", flag="--radius")
    frequency_hz: float = option(1.0, "circle frequency", unit="Hz", flag="--frequency")
    plane: str = option("xz", "circle plane: xz, yz or xy")
    attitude: AttitudeReference = option(AttitudeReference(), "controller stand: the base attitude reference, "
                                         "KEY=VALUE items ([run.attitude]): axis (roll or pitch), amplitude_rad, "
                                         "frequency_hz", parse=attitude_from, show=show_changed,
                                         default_text="roll, 10 degrees, 0.5 Hz")  # fmt: skip
    imu: ImuRunParams = option(ImuRunParams(), "a floating robot's IMU, KEY=VALUE items ([run.imu]): seed, "
                               "dropout_start_s, dropout_s (a window without samples)", parse=imu_from,
                               show=show_changed, default_text="seed 0, no dropout")  # fmt: skip
    payload_kg: float = option(0.0, "a point mass at the first task frame, in the plant only: the controller does "
                                    "not know of it", unit="kg")  # fmt: skip
    push: PushParams = option(PushParams(), "a force on a body for a while, KEY=VALUE items ([run.push]; "
                              "dynamics/disturbance.py): fx_n, fy_n, fz_n [N], start_s, duration_s [s], frame",
                              parse=push_from, show=show_changed, default_text="none")  # fmt: skip
    # Metrics ignore the start-up transient. None: default_settle_s(duration_s), read through settle_window_s,
    # so that replace(duration_s=...) keeps the rule rather than a value resolved for the old duration.
    settle_s: float | None = option(None, "seconds ignored by the metrics", unit="s", flag="--settle",
                                    cli_type=float, default_text="min(0.5, duration / 4)")  # fmt: skip
    urdf_path: str | None = option(None, "the robot's URDF, instead of its robot file's", flag="--urdf",
                                   default_text="the robot file's")  # fmt: skip
    policy_path: str | None = option(None, "controller rl: a folder written by `vhfi train rl`", flag="--policy")
    # Wall time, not simulated: it decides how long a lockstep fleet waits for a node that is gone, not the bits.
    lockstep_law_wait_s: float = option(10.0, "lockstep fleet: how long a board waits for a due law before it "
                                              "runs on without it (its law watchdog then decides)", unit="s")  # fmt: skip

    @classmethod
    def from_table(cls, table: Mapping, duration_s: float) -> "RunConfig":
        """A fleet file's [run] table (its [run.safety] sub-table included); an unknown key names the valid ones."""
        return cls(duration_s=duration_s, **kwargs_from_table(cls, table))

    def __post_init__(self) -> None:
        self._resolve_robot()
        if isinstance(self.controller, str) and self.controller.startswith(RL_PREFIX):
            if self.policy_path not in (None, self.controller[len(RL_PREFIX):]):
                raise self._bad("controller", "rl:<folder> or policy_path, not two different policies",
                                f"controller {self.controller!r} names a policy, and policy_path another "
                                f"({self.policy_path!r})")  # fmt: skip
            # One spelling from here on: controller "rl" with its policy_path, as the rest of vhfi reads it.
            object.__setattr__(self, "policy_path", self.controller[len(RL_PREFIX):])
            object.__setattr__(self, "controller", "rl")
        if is_user_controller(self.controller):
            load_controller_class(self.controller)  # a bad name or class fails here, not at the first tick
        elif self.controller not in CONTROLLERS:
            raise self._bad("controller", f"one of {', '.join(CONTROLLERS)}, or 'package.module:Class'",
                            f"unknown controller {self.controller!r}; valid: {', '.join(CONTROLLERS)}, "
                            "or a user controller 'package.module:Class'")  # fmt: skip
        if self.controller_params and not is_user_controller(self.controller):
            raise self._bad("controller_params", "none for a built-in controller",
                            f"controller {self.controller!r} takes no controller_params (got "
                            f"{show_controller_params(self.controller_params)}); they are for a user controller")  # fmt: skip
        if not isinstance(self.mpc, MpcParams):
            raise self._bad("mpc", "KEY=VALUE items or an MpcParams",
                            f"mpc must be an MpcParams (a [run.mpc] table or --mpc items are parsed into one), got "
                            f"{type(self.mpc).__name__}")  # fmt: skip
        if isinstance(self.payload_kg, bool) or not is_finite_non_negative(self.payload_kg):
            raise self._bad("payload_kg", "a finite number >= 0 [kg]",
                            f"payload_kg must be a finite number >= 0 [kg], got {self.payload_kg!r}")  # fmt: skip
        if not isinstance(self.push, PushParams):
            raise self._bad("push", "KEY=VALUE items or a PushParams",
                            f"push must be a PushParams (a [run.push] table or --push items are parsed into one), got "
                            f"{type(self.push).__name__}")  # fmt: skip
        if self.push.active and self.push.end_tick > self.n_ticks:
            raise self._bad("push", f"a push that ends within the run's {self.duration_s:g} s",
                            f"push ends at {self.push.start_s + self.push.duration_s:g} s, after the run's "
                            f"{self.duration_s:g} s")  # fmt: skip
        if self.mpc != MpcParams() and self.controller != "mpc":
            raise self._bad("mpc", "the defaults unless the controller is mpc",
                            f"mpc parameters ({show_changed(self.mpc)}) are for controller 'mpc', not {self.controller!r}: "
                            "remove [run.mpc] (--mpc) or set controller = 'mpc'")  # fmt: skip
        if self.mode == LAW_RICCATI and self.controller != "mpc":
            raise self._bad("mode", "riccati only with controller mpc",
                            f"mode 'riccati' passes an MPC solver's own Riccati gains; controller {self.controller!r} "
                            "has none (use interp, which linearizes any controller)")  # fmt: skip
        if not isinstance(self.time_term, bool):
            raise self._bad("time_term", "true or false", f"time_term must be true or false, got {self.time_term!r}")
        if not is_finite_positive(self.kp):
            raise self._bad("kp", "a finite number > 0 [1/s^2]", f"kp must be a finite number > 0 [1/s^2], got {self.kp!r}")
        if self.kd_rule not in KD_RULES:
            raise self._bad("kd_rule", f"one of {', '.join(KD_RULES)}",
                            f"unknown kd_rule {self.kd_rule!r}; valid: {', '.join(KD_RULES)}")  # fmt: skip
        if self.mode not in MODES:
            raise self._bad("mode", f"one of {', '.join(MODES)}",
                            f"unknown mode {self.mode!r}; valid modes: {', '.join(MODES)}")  # fmt: skip
        if not is_finite_positive(self.duration_s):
            raise self._bad("duration_s", "a finite number > 0 [s]",
                            f"duration_s must be a finite number > 0, got {self.duration_s!r}")  # fmt: skip
        if self.settle_s is not None and not (
            is_finite_non_negative(self.settle_s) and self.settle_s < self.duration_s
        ):
            raise self._bad("settle_s", f"a number in [0, duration_s={self.duration_s}) [s]",
                            f"settle_s must be in [0, duration_s={self.duration_s}), got {self.settle_s!r}")  # fmt: skip
        if not is_finite_positive(self.lockstep_law_wait_s):
            raise self._bad("lockstep_law_wait_s", "a finite number > 0 [s]",
                            f"lockstep_law_wait_s must be a finite number > 0 [s], got {self.lockstep_law_wait_s!r}")  # fmt: skip
        if not is_int_at_least(self.latency_ticks, 1):
            raise self._bad("latency_ticks", "an integer >= 1 [ticks]",
                            f"host-link latency L must be an integer >= 1 tick, got {self.latency_ticks!r}")  # fmt: skip
        period = TICK_HZ / self.controller_rate_hz if self.controller_rate_hz > 0 else 0.0
        publish = self.firmware_config().publish_every_ticks
        if not (period >= publish and abs(period - round(period)) < 1e-9 and round(period) % publish == 0):
            raise self._bad("controller_rate_hz", f"a rate whose period is a whole multiple of {publish} ticks [Hz]",
                            f"controller_rate_hz={self.controller_rate_hz} must give a period that is a whole "
                            f"multiple of the {publish}-tick state publication (e.g. 1000, 500, 250, 200 Hz)")  # fmt: skip
        find_urdf(self.robot_file, self.urdf_path)  # a missing URDF fails here, not mid-run
        robot = self.robot_file
        self._check_floating(robot)
        if self.controller == "rl" and not drives_bolt(robot):
            raise self._bad("controller", "id or a user controller on this robot",
                            f"controller 'rl' drives Bolt only (its policy observes Bolt's 6 joints and right foot); "
                            f"robot {robot.name!r} takes id or a user controller")  # fmt: skip
        if self.controller == "rl":
            from vhfi.dynamics.controllers.policy import load_policy

            if self.policy_path is None:
                raise self._bad("policy_path", "a folder written by `vhfi train rl`",
                                "controller 'rl' needs policy_path: a folder written by `vhfi train rl`")  # fmt: skip
            load_policy(self.policy_path)  # a missing, corrupt or misfit policy fails here, not at the first tick

    def _check_floating(self, robot: RobotFile) -> None:
        """A floating robot stands with 'stand' (or a user's controller); a robot on a stand takes no stand options."""
        if not isinstance(self.attitude, AttitudeReference):
            raise self._bad("attitude", "KEY=VALUE items or an AttitudeReference",
                            f"attitude must be an AttitudeReference, got {type(self.attitude).__name__}")  # fmt: skip
        if not isinstance(self.imu, ImuRunParams):
            raise self._bad("imu", "KEY=VALUE items or an ImuRunParams",
                            f"imu must be an ImuRunParams, got {type(self.imu).__name__}")  # fmt: skip
        if robot.floating:
            self._check_imu_timing(robot)
        if robot.floating and self.controller in FIXED_BASE_CONTROLLERS:
            raise self._bad("controller", "stand or a user controller on a floating robot",
                            f"controller {self.controller!r} tracks feet on a stand; robot {robot.name!r} stands on the "
                            "ground: use controller 'stand', or a user controller")  # fmt: skip
        if not robot.floating:
            if self.controller == "stand":
                raise self._bad("controller", "a floating robot (a robot file with [ground]) for 'stand'",
                                f"controller 'stand' stands a floating robot on the ground; robot {robot.name!r} is on "
                                "a stand (try robot solo12-ground)")  # fmt: skip
            if self.mode in FLOATING_ONLY_MODES:
                raise self._bad("mode", "a mode of a robot on a stand",
                                f"mode {self.mode!r} zeroes the IMU's columns; robot {robot.name!r} has none")  # fmt: skip
            if self.imu != ImuRunParams():
                raise self._bad("imu", "the defaults on a robot without an IMU",
                                f"[run.imu] ({show_changed(self.imu)}) is for a floating robot; {robot.name!r} has no IMU")  # fmt: skip
        if self.attitude != AttitudeReference() and self.controller != "stand":
            raise self._bad("attitude", "the defaults unless the controller is stand",
                            f"an attitude reference ({show_changed(self.attitude)}) is for controller 'stand', not "
                            f"{self.controller!r}")  # fmt: skip

    def _check_imu_timing(self, robot: RobotFile) -> None:
        """The IMU's rate fits the executors, and its staleness bound is longer than its own healthy delay: a sample
        period, its latency, and the ring's hops to the farthest board."""
        from vhfi.dynamics.imu import ImuTiming

        timing = ImuTiming.of(robot.imu)
        healthy = timing.sample_every_ticks + timing.latency_ticks + self.hop_ticks * self.board_map.n_boards
        stale = int(round(self.safety.imu_stale_s * TICK_HZ))
        if stale <= healthy:
            raise self._bad("safety", f"imu_stale_s above {healthy / TICK_HZ:g} s",
                            f"[run.safety] imu_stale_s = {self.safety.imu_stale_s:g} s is not longer than the IMU's "
                            f"own delay on a healthy ring ({healthy} ticks: a sample period, its latency and the "
                            "ring's hops), so every board would find it stale")  # fmt: skip

    def _resolve_robot(self) -> None:
        """The robot's parts of the config: its profile parameters, safe damping and board map, when not given."""
        if isinstance(self.robot, os.PathLike):
            object.__setattr__(self, "robot", os.fspath(self.robot))
        if not isinstance(self.robot, str):
            raise self._bad("robot", "a robot's name or a robot file's path",
                            f"robot must be a built-in robot's name or a robot file's path, got {self.robot!r}")  # fmt: skip
        if not is_built_in_robot(self.robot):
            # One spelling per file, whatever the working directory: configs compare, and travel, by it.
            object.__setattr__(self, "robot", str(robot_path(self.robot)))
        if not isinstance(self.safety, SafetyParams):
            raise self._bad("safety", "KEY=VALUE items or a SafetyParams",
                            f"safety must be a SafetyParams (a [run.safety] table or --safety items are parsed into "
                            f"one), got {type(self.safety).__name__}")  # fmt: skip
        robot = self.robot_file  # a bad robot file fails here, naming its field
        if isinstance(self.profile, str):
            object.__setattr__(self, "profile", PlantProfile.for_robot(robot, self.profile))
        robots_own = {name: robot.uniform("safety", name) for name in ROBOT_SAFETY
                      if getattr(self.safety, name) is None}  # fmt: skip
        if robots_own:
            object.__setattr__(self, "safety", dataclasses.replace(self.safety, **robots_own))
        boards = BoardMap.of(robot) if self.board_map is None else self.board_map
        object.__setattr__(self, "board_map", BoardMap(tuple(boards.boards), robot.joints))

    @property
    def robot_file(self) -> RobotFile:
        """The robot this run drives (read once per process)."""
        return robot_of(self.robot)

    @property
    def n_joints(self) -> int:
        return self.robot_file.n_joints

    def _bad(self, field: str, expected: str, message: str) -> ConfigError:
        return ConfigError(message, field=field, value=getattr(self, field), expected=expected)

    def param(self, name: str, default=None):
        """A user controller's parameter from controller_params ([run.controller_params], --controller-param)."""
        return dict(self.controller_params).get(name, default)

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
            n_joints=self.n_joints,
            decimation=self.decimation,
            hop_ticks=self.hop_ticks,
            velocity_filter=self.velocity_filter,
            velocity_cutoff_hz=self.velocity_cutoff_hz,
            torque_limit_nm=self.profile.actuator.torque_limit_nm,
            law_timeout_ticks=max(1, int(round(self.law_timeout_s * TICK_HZ))),
            peer_stale_ticks=(default_peer_stale_ticks(self.hop_ticks, self.board_map.n_boards + self.robot_file.floating,
                                                       PEER_STALE_TICKS)
                              if s.peer_stale_s is None else max(1, int(round(s.peer_stale_s * TICK_HZ)))),
            safe_mode=s.safe_mode,
            safe_damping_nms_per_rad=s.safe_damping_nms_per_rad,
            joint_velocity_limit_rad_s=s.joint_velocity_limit_rad_s,
            imu=self.robot_file.floating,
            imu_stale_ticks=max(1, int(round(s.imu_stale_s * TICK_HZ))),
            imu_stale_action=s.imu_stale_action,
        )

    @property
    def law_timeout_s(self) -> float:
        """The boards' law watchdog [s]: [run.safety] law_timeout_s, else default_law_timeout_s(controller rate)."""
        given = self.safety.law_timeout_s
        return default_law_timeout_s(self.controller_rate_hz) if given is None else float(given)

    @property
    def settle_window_s(self) -> float:
        """Seconds the metrics ignore: settle_s when given, else default_settle_s(duration_s)."""
        return default_settle_s(self.duration_s) if self.settle_s is None else float(self.settle_s)

    def replace(self, **changes) -> "RunConfig":
        """A copy with changes. A new robot takes its own defaults for what this config took from the old one
        (profile parameters, SAFE damping and velocity limit, board map), and keeps what was set explicitly."""
        if "robot" in changes and changes["robot"] != self.robot:
            old = self.robot_file
            if "profile" not in changes and self.profile == PlantProfile.for_robot(old, self.profile.name):
                changes["profile"] = self.profile.name
            if "safety" not in changes:
                changes["safety"] = dataclasses.replace(self.safety, **{
                    name: None for name in ROBOT_SAFETY if getattr(self.safety, name) == old.uniform("safety", name)})
            if "board_map" not in changes and self.board_map.boards == old.boards:
                changes["board_map"] = None
        return dataclasses.replace(self, **changes)
