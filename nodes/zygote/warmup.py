"""What the zygote loads before it forks: each node kind's modules and compiled loops, on throwaway memory.

A warm-up only saves time: a node forked without it (or after it failed) imports and loads the same code
itself, and gives the same bits. It must leave the zygote single-threaded (no Zenoh session, no torch op,
no BLAS pool) and must touch no fleet's shared memory: it uses a private run id of its own.
"""

from __future__ import annotations

import importlib
import os
import pathlib
import tempfile

import numpy as np

from vhfi.boards.bank import UNIT_QUAT
from vhfi.boards.jit_cache import FLUSHED
from vhfi.dynamics.run_config import RunConfig

from vhfi.nodes.context import NodeContext
from vhfi.nodes.dataplane.layout import link_fields_of, link_path, plant_fields_of, plant_path, run_root
from vhfi.nodes.dataplane.shm import ShmRegion
from vhfi.nodes.node_main import MODULES


def import_kind(kind: str) -> None:
    """Import kind's node module (and so the compiled loops' modules, which flush their stale caches)."""
    importlib.import_module(MODULES[kind])


def compiling() -> list[str]:
    """The compiled functions whose cache was missing or stale at import: their first call compiles."""
    return list(FLUSHED)


def warm(kind: str, cfg: RunConfig) -> None:
    """Import kind's node module and, for the 40 kHz processes, load (or compile) their loops."""
    module = importlib.import_module(MODULES[kind])
    if kind == "board":
        _warm_board(module, cfg)
    elif kind == "imu":
        _warm_imu(module, cfg)
    elif kind == "plant":
        _warm_plant(cfg)
    elif kind == "controller":
        _import_controller(cfg)
    elif kind == "linearizer":
        _warm_linearizer(module, cfg)


def _private_context(kind: str, cfg: RunConfig, args: dict) -> NodeContext:
    run_id = f"zygote-{os.getpid()}"
    return NodeContext(run_dir=pathlib.Path(tempfile.gettempdir()), node_id=f"warm-{kind}", kind=kind, args=args,
                       robot="warm-up", run_id=run_id, clock="lockstep", duration_s=cfg.duration_s, run=cfg,
                       zenoh_connect=[])  # fmt: skip


def _warm_board(board_node, cfg: RunConfig) -> None:
    fw = cfg.firmware_config()

    def exercise(node) -> None:
        node.compile()
        # The communication thread's calls for a law and an arm command, on this throwaway mailbox.
        A, b = np.zeros((len(fw.joint_index[0]), fw.n_state)), np.zeros(len(fw.joint_index[0]))
        quat = UNIT_QUAT if fw.imu else None  # a floating robot's law carries its attitude
        b_no_imu = b if fw.imu else None
        node.bank.check_law(0, A, b, cfg.latency_ticks, base_quat=quat, b_no_imu_nm=b_no_imu)
        node.mb.post_law(A, b, cfg.latency_ticks, 0, 0, base_quat=quat, b_no_imu_nm=b_no_imu)
        node.mb.post_arm(1, 0)

    _warm_member("board", cfg, {"board_id": 0}, 0, board_node.BoardNode, exercise)


def _warm_imu(imu_node, cfg: RunConfig) -> None:
    fw = cfg.firmware_config()
    if fw.imu:  # (the fleet's spec refuses an imu node on a stand: nothing to load there)
        _warm_member("imu", cfg, {}, fw.imu_member, imu_node.ImuNode, lambda node: node.compile())


def _warm_member(kind: str, cfg: RunConfig, args: dict, member: int, make_node, exercise) -> None:
    """Build a ring member's node on a private plant region and predecessor link, run exercise(node), and remove
    every region whatever happened."""
    ctx = _private_context(kind, cfg, args)
    fw = cfg.firmware_config()
    regions = [ShmRegion(plant_path(ctx.run_id), plant_fields_of(fw), owner=True),
               ShmRegion(link_path(ctx.run_id, fw.predecessor(member)), link_fields_of(fw), owner=True)]
    node = None
    try:
        node = make_node(ctx)
        exercise(node)
    finally:
        if node is not None:
            regions += [node.out, node.inl, node.plant]
        for region in regions:
            region.close()
        _remove_dir(run_root(ctx.run_id))


def _warm_plant(cfg: RunConfig) -> None:
    from vhfi.dynamics.inprocess.fused import PlantHandles
    from vhfi.dynamics.plant import Plant
    from vhfi.nodes.dataplane.layout import PlantShm
    from vhfi.nodes.dataplane.loops import plant_loop

    ctx = _private_context("plant", cfg, {})
    fw = cfg.firmware_config()
    region = ShmRegion(plant_path(ctx.run_id), plant_fields_of(fw), owner=True)
    try:
        plant = Plant.of_run(cfg)
        plant_loop()(0, 0, PlantHandles.of(plant), PlantShm.of(region), np.ones(fw.n_members, dtype=np.int64))  # no tick
    finally:
        region.close()
        _remove_dir(run_root(ctx.run_id))


def _import_controller(cfg: RunConfig) -> None:
    """Imports, and for the ID controller one evaluation: building the others may start thread pools (torch),
    which a fork would break."""
    if cfg.controller == "id":
        # Pinocchio starts no thread: one evaluation at home loads the fixed-order products it calls, per layout.
        from vhfi.dynamics.controllers.factory import make_controller

        robot = cfg.robot_file
        make_controller(cfg).evaluate(0.0, np.concatenate((robot.home_rad, np.zeros(robot.n_joints))))
    elif cfg.controller == "stand":
        importlib.import_module("vhfi.dynamics.controllers.stand")
    elif cfg.controller == "rl":
        importlib.import_module("vhfi.dynamics.controllers.policy")


class _Discard:
    """A publisher that sends nothing: the warm-up has no Zenoh session."""

    def put(self, payload: bytes) -> None:
        pass


def _warm_linearizer(linearizer_node, cfg: RunConfig) -> None:
    """One zero linearization through the node's own path (decode, build, encode): the fixed-order products load
    for the very array types the node passes them, a floating robot's strided and read-only ones included."""
    from vhfi.schema.command_encoder import LinearizationEncoder

    n_joints, n_state = cfg.robot_file.n_joints, cfg.firmware_config().n_state
    pubs = [_Discard()] * cfg.firmware_config().n_boards
    loop = linearizer_node.LinearizerLoop(cfg, pubs, pubs)
    loop.start()
    loop.on_payload(LinearizationEncoder("controller").encode(
        seq=1, state_tick=0, x=np.zeros(n_state), tau_nm=np.zeros(n_joints), A=np.zeros((n_joints, n_state)),
        controller=cfg.controller, compute_us=0.0,
        tau_dot_nm_s=np.zeros(n_joints) if cfg.time_term else None))  # fmt: skip
    if loop.laws_sent == 0:
        raise RuntimeError(f"the linearizer's warm-up built no law ({loop.result()})")


def _remove_dir(path: pathlib.Path) -> None:
    try:
        path.rmdir()
    except OSError:
        pass
