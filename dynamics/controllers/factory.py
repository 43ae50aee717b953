"""The controller a RunConfig names: inverse dynamics, the learned policy, the MPC, or a user's class."""

from __future__ import annotations

from vhfi.dynamics.controllers.base import TorqueController
from vhfi.dynamics.controllers.plugin import is_user_controller, make_user_controller
from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.plant_profile import PlantProfile
from vhfi.dynamics.reference import CircleReference
from vhfi.dynamics.robot import pinocchio_model
from vhfi.dynamics.run_config import RunConfig


def make_controller(cfg: RunConfig) -> TorqueController:
    if cfg.controller == "id":
        from vhfi.dynamics.controllers.inverse_dynamics import InverseDynamicsController

        robot = cfg.robot_file
        model = pinocchio_model(cfg.urdf_path, robot=robot)
        references = CircleReference.for_task_frames(robot, cfg.radius_m, cfg.frequency_hz, cfg.plane, model=model)
        return InverseDynamicsController(kp=cfg.kp, kd_rule=cfg.kd_rule, references=references, model=model,
                                         rate_hz=cfg.controller_rate_hz, robot=robot)  # fmt: skip
    if cfg.controller == "mpc":
        from vhfi.dynamics.controllers.mpc import MpcController, jacobian_for_mode

        robot = cfg.robot_file
        model = pinocchio_model(cfg.urdf_path, robot=robot)
        references = CircleReference.for_task_frames(robot, cfg.radius_m, cfg.frequency_hz, cfg.plane, model=model)
        # The rotors' reflected inertia as the robot file gives it, never a perturbed plant's (sensitivity sweeps).
        armature_kgm2 = PlantProfile.for_robot(robot, "nominal").actuator.reflected_inertia_kgm2
        return MpcController(cfg.mpc, references, model, robot, rate_hz=cfg.controller_rate_hz,
                             armature_kgm2=armature_kgm2, jacobian=jacobian_for_mode(cfg.mode))  # fmt: skip
    if cfg.controller == "stand":
        from vhfi.dynamics.controllers.jacobian import with_jacobian
        from vhfi.dynamics.controllers.stand import StandingController, floating_model

        robot = cfg.robot_file
        armature_kgm2 = PlantProfile.for_robot(robot, "nominal").actuator.reflected_inertia_kgm2
        model = floating_model(robot, cfg.urdf_path, armature_kgm2=armature_kgm2)
        # τ only: A by the controller API's fallback, finite differences with θ on SO(3) (controllers/jacobian.py).
        return with_jacobian(StandingController(robot, cfg.kp, cfg.kd_rule, cfg.attitude, cfg.controller_rate_hz,
                                                model=model))  # fmt: skip
    if cfg.controller == "rl":
        from vhfi.dynamics.controllers.policy import PolicyController, load_policy

        weights, _meta = load_policy(cfg.policy_path)
        reference = CircleReference.through_home_foot(cfg.radius_m, cfg.frequency_hz, cfg.plane,
                                                      model=pinocchio_model(cfg.urdf_path, robot=cfg.robot_file))  # fmt: skip
        return PolicyController(weights, reference, rate_hz=cfg.controller_rate_hz)
    if is_user_controller(cfg.controller):
        return make_user_controller(cfg)
    raise ConfigError(f"unknown controller {cfg.controller!r}")
