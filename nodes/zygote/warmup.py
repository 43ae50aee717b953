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

from vhfi.boards.jit_cache import FLUSHED
from vhfi.dynamics.run_config import RunConfig

from vhfi.nodes.context import NodeContext
from vhfi.nodes.dataplane.layout import link_fields, link_path, plant_fields, plant_path, run_root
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
    elif kind == "plant":
        _warm_plant(cfg)
    elif kind == "controller":
        _import_controller(cfg)


def _private_context(kind: str, cfg: RunConfig, args: dict) -> NodeContext:
    run_id = f"zygote-{os.getpid()}"
    return NodeContext(run_dir=pathlib.Path(tempfile.gettempdir()), node_id=f"warm-{kind}", kind=kind, args=args,
                       robot="warm-up", run_id=run_id, clock="lockstep", duration_s=cfg.duration_s, run=cfg,
                       zenoh_connect=[])  # fmt: skip


def _warm_board(board_node, cfg: RunConfig) -> None:
    ctx = _private_context("board", cfg, {"board_id": 0})
    fw = cfg.firmware_config()
    B = fw.n_boards
    regions = [ShmRegion(plant_path(ctx.run_id), plant_fields(fw.n_joints, B), owner=True),
               ShmRegion(link_path(ctx.run_id, fw.predecessor(0)), link_fields(fw.n_joints, B, fw.hop_ticks), owner=True)]
    node = None
    try:
        node = board_node.BoardNode(ctx)
        node.compile()
        # The communication thread's calls for a law and an arm command, on this throwaway mailbox.
        A, b = np.zeros((len(fw.joint_index[0]), fw.n_state)), np.zeros(len(fw.joint_index[0]))
        node.bank.check_law(0, A, b, cfg.latency_ticks)
        node.mb.post_law(A, b, cfg.latency_ticks, 0, 0)
        node.mb.post_arm(1, 0)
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
    B = cfg.firmware_config().n_boards
    region = ShmRegion(plant_path(ctx.run_id), plant_fields(cfg.n_joints, B), owner=True)
    try:
        plant = Plant.of_run(cfg)
        plant_loop()(0, 0, PlantHandles.of(plant), PlantShm.of(region), np.ones(B, dtype=np.int64))  # no tick
    finally:
        region.close()
        _remove_dir(run_root(ctx.run_id))


def _import_controller(cfg: RunConfig) -> None:
    """Only imports: building a controller may start thread pools (torch), which a fork would break."""
    if cfg.controller == "id":
        importlib.import_module("vhfi.dynamics.controllers.inverse_dynamics")
    elif cfg.controller == "rl":
        importlib.import_module("vhfi.dynamics.controllers.policy")


def _remove_dir(path: pathlib.Path) -> None:
    try:
        path.rmdir()
    except OSError:
        pass
