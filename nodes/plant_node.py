"""The plant process: the MuJoCo robot at 40 kHz, owner of the shared encoder/torque memory (and a floating
robot's IMU site readings)."""

from __future__ import annotations

import hashlib
import logging
import os
import time

import numpy as np

from vhfi.boards.config import TICK_S
from vhfi.dynamics.disturbance import Pusher
from vhfi.dynamics.plant import Plant
from vhfi.schema import Telemetry, encode, liveliness_key, telemetry_key

from vhfi.nodes.dataplane.atomics import WAIT_STOP, WAIT_TIMEOUT
from vhfi.dynamics.inprocess.fused import PlantHandles
from vhfi.nodes.dataplane.layout import (
    DONE0,
    PLANT_PID,
    PLANT_TICK,
    STOP,
    PlantShm,
    dead_index,
    pid_index,
    plant_fields_of,
    plant_path,
)
from vhfi.nodes.dataplane.loops import plant_loop
from vhfi.nodes.dataplane.shm import ShmRegion
from vhfi.nodes.plant_pacing import Pacer, time_dilation
from vhfi.nodes.transport.qos import HOUSEKEEPING
from vhfi.nodes.context import NodeContext

log = logging.getLogger("vhfi.plant")


def pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(") ")[-1][0] != "Z"
    except OSError:
        return False


def main(ctx: NodeContext) -> int:
    cfg = ctx.run
    fw = cfg.firmware_config()
    n_boards, n_members = fw.n_boards, fw.n_members
    floating = cfg.robot_file.floating
    plant = Plant.of_run(cfg)
    region = ShmRegion(plant_path(ctx.run_id), plant_fields_of(fw), owner=True)
    ctr, tau = region["ctr"], region["tau"]
    ctr[:] = 0
    ctr[PLANT_TICK] = -1
    ctr[DONE0 : DONE0 + n_members] = -1
    ctr[PLANT_PID] = os.getpid()
    if floating:  # what the IMU measures at the reset, before tick 0, and where its filter starts
        region["imu_raw"][0, :3], region["imu_raw"][0, 3:] = plant.gyro_rad_s, plant.accel_m_s2
        region["base0_quat_wxyz"][:] = plant.base_quat_wxyz
    live = np.ones(n_members, dtype=np.int64)
    ctx.install_signal_handlers(on_stop=lambda: ctr.__setitem__(STOP, 1))
    run = plant_loop()
    handles, shm = PlantHandles.of(plant), PlantShm.of(region)
    run(0, 0, handles, shm, live)  # compile before declaring ready

    pusher = Pusher(cfg.push, plant.model, plant.data, cfg.robot_file.task_frames[0])
    publish = fw.publish_every_ticks
    n_total = cfg.n_ticks
    n_chunks = n_total // publish + 1
    q_log = np.zeros((n_chunks, cfg.n_joints))
    v_log = np.zeros((n_chunks, cfg.n_joints))
    quat_log = np.zeros((n_chunks, 4)) if floating else None  # the base's true attitude, as in-process
    died = []
    imu_died = None  # a floating robot's IMU process, when it went: {"tick": k}
    pacer = Pacer(TICK_S, overrun_after_s=publish * TICK_S)  # late by more than one 1 ms chunk: an overrun

    with ctx.open_session() as session:
        token = session.liveliness().declare_token(liveliness_key(ctx.robot, "plant", 0))
        telemetry = session.declare_publisher(telemetry_key(ctx.robot, "plant", 0), **HOUSEKEEPING)
        ctx.mark_ready()
        if not ctx.wait_go():
            ctr[STOP] = 1
            region.close()
            return 1
        pacer.start()
        cpu0, thread_cpu0 = time.process_time(), time.thread_time()
        k, i, seq = 0, 0, 0
        chunk = (0, 1)
        stopped = False
        while True:
            k0, n = chunk
            pusher.before_chunk(k0)  # as the in-process executor does, between the same chunks
            while n > 0:
                done, status, who = run(k0, n, handles, shm, live)
                k0, n = k0 + done, n - done
                if status == WAIT_STOP:
                    stopped = True
                    break
                if status == WAIT_TIMEOUT:
                    # A member is silent: if its process is gone, go on without it.
                    pid = int(ctr[pid_index(n_members, who)])
                    if not pid_alive(pid):
                        live[who] = 0
                        ctr[dead_index(n_members, who)] = 1
                        if who < n_boards:
                            tau[:, list(fw.joint_index[who])] = 0.0  # a dead driver drives nothing
                            died.append({"board": who, "tick": k0})
                            log.error("board %d (pid %d) is gone at tick %d; stepping on without it", who, pid, k0)
                        else:  # board 0 hears nobody any more: its only input link is the IMU's (stale_peer)
                            imu_died = {"tick": k0}
                            log.error("the IMU (pid %d) is gone at tick %d; stepping on without it", pid, k0)
            if stopped:
                break
            k = chunk[0] + chunk[1] - 1
            q_log[i] = plant.q_link_rad
            v_log[i] = plant.v_link_rad_s
            if quat_log is not None:
                quat_log[i] = plant.base_quat_wxyz
            i += 1
            if ctx.clock == "realtime":
                pacer.after_chunk(k)
            if k % 4000 == 0:
                wall = pacer.elapsed_s()
                telemetry.put(encode(Telemetry(sender="plant", seq=seq, tick=k, node="plant",
                                               values={"rtf": (k + 1) * TICK_S / max(wall, 1e-9)})))  # fmt: skip
                seq += 1
            if k + publish > n_total:
                break
            chunk = (k + 1, publish)
        wall = pacer.elapsed_s()
        ctr[STOP] = 1  # releases every board's wait
        sim_s = (k + 1) * TICK_S
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(q_log[:i]).tobytes())
        h.update(np.ascontiguousarray(v_log[:i]).tobytes())
        if quat_log is not None:  # as Trajectory.sha256 hashes a floating robot's run
            h.update(np.ascontiguousarray(quat_log[:i]).tobytes())
        ctx.write_result({
            "ticks": int(k + 1),
            "sim_s": sim_s,
            "wall_s": wall,
            "rtf": sim_s / wall if wall > 0 else None,
            # The loop's own thread (Zenoh's threads not counted), read inside the process's interval: never more.
            "loop_thread_cpu_s": time.thread_time() - thread_cpu0,
            "loop_cpu_s": time.process_time() - cpu0,
            "trajectory_sha256": h.hexdigest(),
            "log_samples": int(i),
            "overruns": pacer.overruns,
            "time_dilation": time_dilation(wall, sim_s),
            "boards_died": died,
            **({"imu_died": imu_died} if floating else {}),
            "stopped_early": stopped,
            "q_final_rad": plant.q_link_rad.tolist(),
        })  # fmt: skip
        base = {} if quat_log is None else {"base_quat_wxyz": quat_log[:i]}
        np.savez(ctx.run_dir / "results" / "trajectory.npz", q_rad=q_log[:i], v_rad_s=v_log[:i], **base)
        token.undeclare()
    region.close()
    return 0
