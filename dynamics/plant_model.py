"""The MuJoCo model of a robot (Bolt by default) in its two plant profiles, built with MjSpec.

``hardware``: per joint a rotor dof (reflected inertia as armature) joined to
the link by a fixed tendon acting as the belt spring-damper, friction on the
rotor, a torque limit, and a motor-side encoder. ``nominal``: rigid bodies
only, motors on the link joints. Both share the URDF's link inertias.

Layout of qpos/qvel (fixed, relied on by the plant's views), n the robot's joints:
links [0:n] in the robot file's joint order, then rotors [n:2n] (hardware only).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from vhfi.dynamics.errors import ModelError
from vhfi.boards.config import TICK_S
from vhfi.dynamics.plant_profile import PROFILES, PlantProfile
from vhfi.dynamics.robot import BOLT, N_JOINTS
from vhfi.dynamics.robot_file import RobotFile, find_urdf

__all__ = ["PROFILES", "PlantProfile", "build_model", "home_qpos", "motor_side_joint_slice"]
PAYLOAD_RADIUS_M = 0.01  # a payload's inertia is a 1 cm sphere's: a point mass, for the dynamics

def build_model(profile: PlantProfile, urdf_path=None, timestep_s: float = TICK_S,
                robot: RobotFile | None = None, payload_kg: float = 0.0) -> mujoco.MjModel:  # fmt: skip
    """Compile a robot (Bolt when None) for one profile. Contacts are off: the robot hangs on a stand.

    urdf_path overrides the robot file's URDF (RunConfig.urdf_path). payload_kg: a point mass at the robot's
    first task frame, in the plant only (RunConfig.payload_kg): the controllers' models do not know of it.
    """
    robot = BOLT if robot is None else robot
    urdf = find_urdf(robot, urdf_path)
    try:
        spec = mujoco.MjSpec.from_file(str(urdf))
    except Exception as exc:
        raise ModelError(f"MuJoCo could not parse {urdf}: {exc}") from exc

    # Only inertias matter on a stand; dropping meshes keeps the model free of
    # package:// paths and collision work.
    for geom in list(spec.geoms):
        spec.delete(geom)
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    spec.option.timestep = timestep_s
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER

    for frame in robot.task_frames:  # a site per task frame, for viewers (no dynamics)
        body = spec.body(frame)
        if body is None:
            raise ModelError(f"URDF {urdf} has no body {frame!r} (a task frame of robot {robot.name})")
        body.add_site(name=f"{frame}_site", pos=[0, 0, 0])
    if payload_kg > 0:
        # A point mass (a tiny sphere's inertia) fixed at the frame: MuJoCo fuses it into the frame's body.
        inertia = 0.4 * payload_kg * PAYLOAD_RADIUS_M**2
        spec.body(robot.task_frames[0]).add_body(name="payload", mass=payload_kg, inertia=[inertia] * 3,
                                                 explicitinertial=True)  # fmt: skip

    joints = [spec.joint(name) for name in robot.joints]
    if any(j is None for j in joints):
        raise ModelError(f"URDF {urdf} lacks one of the joints {robot.joints}")

    if profile.has_rotors:
        _add_rotors_and_belts(spec, joints, profile)
    else:
        for joint in joints:
            spec.add_actuator(
                name=f"{joint.name}_motor",
                target=joint.name,
                trntype=mujoco.mjtTrn.mjTRN_JOINT,
            )
    model = spec.compile()
    _check_layout(model, profile, robot.joints)
    return model


def _add_rotors_and_belts(spec: mujoco.MjSpec, joints, profile: PlantProfile) -> None:
    a, t, f = profile.actuator, profile.transmission, profile.friction
    limit = a.torque_limit_nm
    for joint in joints:
        # The rotor is its own 1-dof body; armature carries J_rotor * N^2, so
        # the body's own (tiny) inertia and placement do not matter.
        rotor = spec.worldbody.add_body(name=f"{joint.name}_rotor", mass=1e-6, inertia=[1e-12, 1e-12, 1e-12])
        rotor.explicitinertial = True
        rotor.add_joint(
            name=f"{joint.name}_rotor",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, 1],
            armature=a.reflected_inertia_kgm2,
            frictionloss=f.coulomb_nm,
            damping=f.viscous_nms_per_rad,
        )
        belt = spec.add_tendon(
            name=f"{joint.name}_belt",
            stiffness=[t.belt_stiffness_nm_per_rad, 0, 0],
            damping=[t.belt_damping_nms_per_rad, 0, 0],
            springlength=[0.0, 0.0],
        )
        belt.wrap_joint(f"{joint.name}_rotor", 1.0)
        belt.wrap_joint(joint.name, -1.0)
        spec.add_actuator(
            name=f"{joint.name}_motor",
            target=f"{joint.name}_rotor",
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            forcelimited=True,
            forcerange=[-limit, limit],
        )


def _check_layout(model: mujoco.MjModel, profile: PlantProfile, joint_names: tuple[str, ...]) -> None:
    n = len(joint_names)
    expected_nq = 2 * n if profile.has_rotors else n
    if model.nq != expected_nq or model.nv != expected_nq or model.nu != n:
        raise ModelError(f"compiled model has nq={model.nq}, nu={model.nu}; expected nq={expected_nq}, nu={n}")
    for i, name in enumerate(joint_names):
        if model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)] != i:
            raise ModelError(f"joint {name} is not at qpos[{i}]; the plant's views rely on this layout")
        if profile.has_rotors:
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{name}_rotor")
            if model.jnt_qposadr[jid] != n + i:
                raise ModelError(f"rotor of {name} is not at qpos[{n + i}]")


def motor_side_joint_slice(profile: PlantProfile, n_joints: int = N_JOINTS) -> slice:
    """Where the encoders read in qpos: rotors on hardware, links on nominal."""
    return slice(n_joints, 2 * n_joints) if profile.has_rotors else slice(0, n_joints)


def home_qpos(profile: PlantProfile, q_rad: np.ndarray) -> np.ndarray:
    """qpos with links at q and rotors aligned to them (belts unstretched)."""
    q = np.asarray(q_rad, dtype=float)
    return np.concatenate([q, q]) if profile.has_rotors else q.copy()
