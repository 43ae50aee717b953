"""`vhfi render`: runs drawn offscreen with MuJoCo, one panel per linearizer mode, side by side, to a GIF.

Each run is the in-process executor's (its 1 kHz log of the link angles), so what is drawn is what the
experiments measure. The robot is drawn from its URDF's meshes (package:// paths resolved against the
URDF's folders), with the reference circle of each task frame as dots and its current point in red; the
clip plays slower than real time (--slowdown) so that a 100 Hz shake can be seen.
"""

from __future__ import annotations

import os
import pathlib

# Offscreen rendering on a machine with no display; a user's own choice (glfw, osmesa) is kept. MuJoCo reads
# it when first imported: a program that imported mujoco before this module sets MUJOCO_GL itself.
os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image, ImageDraw  # noqa: E402

from vhfi.dynamics.errors import ConfigError  # noqa: E402
from vhfi.dynamics.inprocess.executor import Trajectory  # noqa: E402
from vhfi.dynamics.inprocess.experiment import run_many  # noqa: E402
from vhfi.dynamics.reference import CircleReference  # noqa: E402
from vhfi.dynamics.robot_file import RobotFile, find_urdf  # noqa: E402
from vhfi.dynamics.run_config import RunConfig  # noqa: E402

CIRCLE_DOTS = 48
PANEL_LABEL_RGB = (255, 255, 255)


def visual_model(robot: RobotFile, urdf_path=None, height: int = 480, width: int = 640) -> mujoco.MjModel:
    """The robot's links with their meshes, rigid, no contacts, with an offscreen buffer of at least height x
    width pixels: for drawing only."""
    urdf = find_urdf(robot, urdf_path)
    spec = mujoco.MjSpec.from_file(str(urdf))
    spec.visual.global_.offheight = max(int(spec.visual.global_.offheight), height)
    spec.visual.global_.offwidth = max(int(spec.visual.global_.offwidth), width)
    for mesh in spec.meshes:
        resolved = _package_file(mesh.file, urdf)
        if resolved is None:
            raise ConfigError(f"cannot find the mesh {mesh.file!r} of {urdf}: a package:// path is looked up "
                              "in the URDF's parent folders by the package's name")  # fmt: skip
        mesh.file = resolved
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    return spec.compile()


def _package_file(name: str, urdf: pathlib.Path) -> str | None:
    if not name.startswith("package://"):
        return name
    package, _, rest = name[len("package://"):].partition("/")
    for folder in pathlib.Path(urdf).resolve().parents:
        if folder.name == package and (folder / rest).is_file():
            return str(folder / rest)
    return None


class PanelRenderer:
    """One run's frames: the robot at the logged link angles, the circle's dots, a label."""

    def __init__(self, model: mujoco.MjModel, robot: RobotFile, references, height: int, width: int):
        self.model, self.data = model, mujoco.MjData(model)
        self.renderer = mujoco.Renderer(model, height, width)
        self.references = references
        self.qpos_of = np.array([model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)]
                                 for j in robot.joints])  # fmt: skip
        self.camera = mujoco.MjvCamera()
        self.camera.lookat[:] = [0.0, 0.0, -0.18]
        self.camera.distance, self.camera.azimuth, self.camera.elevation = 0.85, 90.0, -10.0  # from the side
        phases = np.linspace(0.0, 1.0, CIRCLE_DOTS, endpoint=False)
        self.dots_m = [ref.positions_m(phases / ref.frequency_hz) if ref.frequency_hz > 0 else ref.positions_m([0.0])
                       for ref in references]  # fmt: skip

    def frame(self, q_rad: np.ndarray, t_s: float, label: str) -> Image.Image:
        self.data.qpos[self.qpos_of] = q_rad
        mujoco.mj_forward(self.model, self.data)
        self.renderer.update_scene(self.data, self.camera)
        scene = self.renderer.scene
        for ref, dots in zip(self.references, self.dots_m):
            for p in dots:
                _add_sphere(scene, p, 0.003, (0.3, 0.8, 1.0, 1.0))
            _add_sphere(scene, ref.position_m(t_s), 0.007, (1.0, 0.2, 0.2, 1.0))
        image = Image.fromarray(self.renderer.render())
        ImageDraw.Draw(image).text((8, 6), label, fill=PANEL_LABEL_RGB)
        return image

    def close(self) -> None:
        self.renderer.close()


def _add_sphere(scene: mujoco.MjvScene, pos_m, radius_m: float, rgba) -> None:
    if scene.ngeom >= scene.maxgeom:
        return
    mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, np.array([radius_m, 0.0, 0.0]),
                        np.asarray(pos_m, dtype=float), np.eye(3).flatten(), np.asarray(rgba, dtype=np.float32))  # fmt: skip
    scene.ngeom += 1


def render_runs(configs: list[RunConfig], path: pathlib.Path, *, slowdown: float = 20.0, fps: float = 25.0,
                height: int = 360, width: int = 360, workers: int | None = None) -> dict:  # fmt: skip
    """Run each config in-process and write the GIF: one panel per run, left to right. Returns what was drawn."""
    for cfg in configs:
        if cfg.robot_file.floating:
            raise ConfigError(f"vhfi render draws a robot on a stand; {cfg.robot_file.name} stands on the ground, whose "
                              "base pose it does not draw yet")  # fmt: skip
    if not (slowdown > 0 and fps > 0 and height > 0 and width > 0):
        raise ConfigError(f"slowdown, fps and the panel size must be > 0, got {slowdown!r}, {fps!r}, {height}x{width}")
    runs = [(cfg, r.trajectory) for cfg, r in zip(configs, run_many(configs, workers=workers))]
    base = configs[0]
    robot = base.robot_file
    model = visual_model(robot, base.urdf_path, height, width)
    references = CircleReference.for_task_frames(robot, base.radius_m, base.frequency_hz, base.plane)
    delay_ms = max(20, 10 * round(100.0 / fps))  # a GIF stores delays in 10 ms steps; viewers clamp below 20
    step_s = delay_ms / 1000.0 / slowdown  # simulated seconds per frame, from the delay actually stored
    end_s = max(float(traj.t_s[-1]) for _, traj in runs)
    frames, panels = [], []
    try:
        panels += [PanelRenderer(model, robot, references, height, width) for _ in runs]
        for t_s in np.arange(0.0, end_s + 1e-12, step_s):
            row = [panel.frame(*_pose_at(traj, t_s), _label(cfg, traj, t_s)) for panel, (cfg, traj) in zip(panels, runs)]
            frame = Image.new("RGB", (width * len(row), height))
            for i, image in enumerate(row):
                frame.paste(image, (i * width, 0))
            frames.append(frame)
    finally:
        for panel in panels:
            panel.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=delay_ms, loop=0)
    return {"path": str(path), "frames": len(frames), "simulated_s": end_s, "slowdown": slowdown,
            "fps": 1000.0 / delay_ms,
            "runs": [{"mode": cfg.mode, "kp": cfg.kp, "aborted": traj.aborted, "abort_time_s": traj.abort_time_s}
                     for cfg, traj in runs]}  # fmt: skip


def _pose_at(traj: Trajectory, t_s: float) -> tuple[np.ndarray, float]:
    """The logged link angles at t_s, held at the last sample once a run has ended (an abort)."""
    i = min(max(int(np.searchsorted(traj.t_s, t_s, side="right")) - 1, 0), len(traj.t_s) - 1)  # never ahead
    return traj.q_rad[i], t_s


def _label(cfg: RunConfig, traj: Trajectory, t_s: float) -> str:
    text = f"{cfg.mode}  Kp {cfg.kp:g}  t = {t_s * 1000:5.1f} ms"
    if traj.aborted and traj.abort_time_s is not None and t_s >= traj.abort_time_s:
        text += f"  SAFE at {traj.abort_time_s * 1000:.0f} ms"
    return text


def cmd_render(args) -> int:
    from vhfi.nodes.cli.experiment import _write_json, console, parse_floats, parse_modes
    from vhfi.nodes.cli.run_flags import run_config_from_args

    modes = parse_modes(args.mode)
    base = run_config_from_args(args)
    kps = parse_floats(args.kp, "--kp")
    if len(kps) != 1:
        raise ConfigError(f"--kp takes one gain here, got {args.kp!r}", field="--kp", value=args.kp,
                          expected="one number [1/s^2]")  # fmt: skip
    configs = [base.replace(kp=kps[0], mode=mode) for mode in modes]
    console.print(f"running {len(configs)} runs of {base.duration_s:g} s, then drawing them...")
    out = render_runs(configs, pathlib.Path(args.out), slowdown=args.slowdown, fps=args.fps,
                      height=args.size, width=args.size, workers=args.workers)  # fmt: skip
    if args.json:
        _write_json(args.json, out)
    console.print(f"wrote {out['path']}: {out['frames']} frames, {out['simulated_s']:.3f} s simulated, "
                  f"{out['slowdown']:g}x slower than real time")  # fmt: skip
    return 0
