"""The MuJoCo model of a robot (Bolt by default) in its two plant profiles, built with MjSpec.

``hardware``: per joint a rotor dof (reflected inertia as armature) joined to
the link by a fixed tendon acting as the belt spring-damper, friction on the
rotor, a torque limit, and a motor-side encoder. ``nominal``: rigid bodies
only, motors on the link joints. Both share the URDF's link inertias.

Layout of qpos/qvel (fixed, relied on by the plant's views), n the robot's joints:
links [0:n] in the robot file's joint order, then rotors [n:2n] (hardware only). A floating robot
(a robot file with [ground]) has its free base first: qpos [0:7] (position, quaternion w x y z), qvel [0:6]
(linear velocity in the world, angular velocity in the base frame); then the links and rotors as above. It
stands on a ground plane, each contact frame a ball; its IMU site carries a gyroscope and an accelerometer.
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
FREE_QPOS, FREE_QVEL = 7, 6  # a free joint's coordinates: position + quaternion, linear + angular velocity
IMU_SITE = "imu"
GYRO_SENSOR, ACCEL_SENSOR = "imu_gyro", "imu_accelerometer"
FLOOR_CONTYPE, FOOT_CONAFFINITY = 1, 1  # feet touch the floor, never each other (no leg geometry at all)


def base_qpos(robot: RobotFile) -> int:
    """qpos entries before the links: a floating robot's free joint, else none."""
    return FREE_QPOS if robot.floating else 0


def base_qvel(robot: RobotFile) -> int:
    return FREE_QVEL if robot.floating else 0


def build_model(profile: PlantProfile, urdf_path=None, timestep_s: float = TICK_S,
                robot: RobotFile | None = None, payload_kg: float = 0.0) -> mujoco.MjModel:  # fmt: skip
    """Compile a robot (Bolt when None) for one profile. On a stand contacts are off; a floating robot stands on
    a ground plane on its contact frames (_add_ground).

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
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    if robot.floating:
        _add_ground(spec, robot, urdf)
    else:
        spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)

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
    _check_layout(model, profile, robot)
    return model


def _add_ground(spec: mujoco.MjSpec, robot: RobotFile, urdf) -> None:
    """The free base, the floor, a ball at each contact frame, and the IMU's site and sensors on the base."""
    ground = robot.ground
    base = spec.body(ground.base_frame)
    if base is None:
        raise ModelError(f"URDF {urdf} has no body {ground.base_frame!r} (robot {robot.name}'s ground.base_frame)")
    base.add_freejoint(name=f"{ground.base_frame}_free")
    mu = ground.friction_coefficient.value
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1], contype=FLOOR_CONTYPE,
                            conaffinity=0, friction=[mu, 0.005, 0.0001])  # fmt: skip
    for frame in ground.contact_frames:
        body = spec.body(frame)
        if body is None:
            raise ModelError(f"URDF {urdf} has no body {frame!r} (a contact frame of robot {robot.name})")
        body.add_geom(name=f"{frame}_ball", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[ground.foot_radius_m.value, 0, 0],
                      contype=0, conaffinity=FOOT_CONAFFINITY, friction=[mu, 0.005, 0.0001], mass=0)  # fmt: skip
    base.add_site(name=IMU_SITE, pos=[0, 0, 0])
    for name, kind in ((GYRO_SENSOR, mujoco.mjtSensor.mjSENS_GYRO), (ACCEL_SENSOR, mujoco.mjtSensor.mjSENS_ACCELEROMETER)):
        spec.add_sensor(name=name, type=kind, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=IMU_SITE)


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


def _check_layout(model: mujoco.MjModel, profile: PlantProfile, robot: RobotFile) -> None:
    n, b_q, b_v = robot.n_joints, base_qpos(robot), base_qvel(robot)
    dofs = 2 * n if profile.has_rotors else n
    if model.nq != b_q + dofs or model.nv != b_v + dofs or model.nu != n:
        raise ModelError(f"compiled model has nq={model.nq}, nv={model.nv}, nu={model.nu}; expected nq={b_q + dofs}, "
                         f"nv={b_v + dofs}, nu={n}")  # fmt: skip
    for i, name in enumerate(robot.joints):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if model.jnt_qposadr[jid] != b_q + i or model.jnt_dofadr[jid] != b_v + i:
            raise ModelError(f"joint {name} is not at qpos[{b_q + i}]; the plant's views rely on this layout")
        if profile.has_rotors:
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{name}_rotor")
            if model.jnt_qposadr[jid] != b_q + n + i:
                raise ModelError(f"rotor of {name} is not at qpos[{b_q + n + i}]")


def motor_side_joint_slice(profile: PlantProfile, n_joints: int = N_JOINTS, first: int = 0) -> slice:
    """Where the encoders read in qpos: rotors on hardware, links on nominal; first: qpos before the links."""
    return slice(first + n_joints, first + 2 * n_joints) if profile.has_rotors else slice(first, first + n_joints)


def home_qpos(profile: PlantProfile, q_rad: np.ndarray, base_pose: np.ndarray | None = None) -> np.ndarray:
    """qpos with links at q and rotors aligned to them (belts unstretched); base_pose (7,), a floating robot's
    position and quaternion, first."""
    q = np.asarray(q_rad, dtype=float)
    joints = np.concatenate([q, q]) if profile.has_rotors else q.copy()
    return joints if base_pose is None else np.concatenate([np.asarray(base_pose, dtype=float), joints])
