"""The controller process: τ(x; t) and A = ∂τ/∂x on the newest full published state."""

from __future__ import annotations

import logging
import queue
import time

import msgpack

import numpy as np

from vhfi.dynamics.executor import make_controller
from vhfi.dynamics.parameters import TICK_S
from vhfi.dynamics.robot import N_JOINTS
from vhfi.schema import BoardState, Inbox, Linearization, encode, linearization_key, liveliness_key, topic_pattern

from .qos import COMMAND
from .runtime import NodeContext, first_seq, set_thread_command_path

log = logging.getLogger("vhfi.controller")


def _due(payload: bytes, period: int, last_tick: int) -> bool:
    """Cheap look at the tick; anything odd goes on to the strict decoder, which rejects it."""
    try:
        tick = msgpack.unpackb(payload, raw=False).get("tick")
    except Exception:  # noqa: BLE001 - malformed input is the strict decoder's to count
        return True
    if not isinstance(tick, int):
        return True
    return tick % period == 0 and tick > last_tick


def main(ctx: NodeContext) -> int:
    cfg = ctx.run
    fw = cfg.firmware_config()
    n_boards = fw.n_boards
    controller = make_controller(cfg)
    period = cfg.controller_period_ticks
    inbox = Inbox(BoardState, n_joints=N_JOINTS, name="controller/state")
    arrivals: queue.SimpleQueue = queue.SimpleQueue()
    ctx.install_signal_handlers()

    def on_state(sample) -> None:
        arrivals.put(sample.payload.to_bytes())  # decoded on the main thread: the GIL stays free

    by_tick: dict[int, dict[int, BoardState]] = {}
    x = np.zeros(2 * N_JOINTS)
    seq, evaluated, compute_us, transit_us = first_seq(), 0, [], []
    cpu = {"wait": 0.0, "decode": 0.0, "evaluate": 0.0}
    last_tick = -1
    set_thread_command_path(True)  # the whole process is command path
    with ctx.open_session() as session:
        pub = session.declare_publisher(linearization_key(ctx.robot), **COMMAND)
        sub = session.declare_subscriber(topic_pattern(ctx.robot, "board", "state"), on_state)
        token = session.liveliness().declare_token(liveliness_key(ctx.robot, "controller", 0))
        ctx.mark_ready()
        ctx.wait_go()
        while not ctx.stop_event.is_set():
            c0 = time.thread_time()
            try:
                payload = arrivals.get(timeout=0.1)
            except queue.Empty:
                cpu["wait"] += time.thread_time() - c0
                continue
            c1 = time.thread_time()
            cpu["wait"] += c1 - c0
            if not _due(payload, period, last_tick):
                continue  # a 1 kHz sample between our 500 Hz evaluations: not worth a strict decode
            msg = inbox.accept(payload)
            cpu["decode"] += time.thread_time() - c1
            if msg is None:
                continue
            transit_us.append((time.time_ns() - msg.wall_ns) / 1e3)
            if msg.tick % period or msg.tick <= last_tick:
                continue
            states = by_tick.setdefault(msg.tick, {})
            states[msg.board_id] = msg
            if len(states) < n_boards:
                continue
            # Complete: run on it, and forget anything older (realtime may skip).
            k = msg.tick
            for old in [t for t in by_tick if t <= k]:
                del by_tick[old]
            for s in states.values():
                x[list(s.joint_index)] = s.q_rad
                x[[N_JOINTS + j for j in s.joint_index]] = s.v_rad_s
            t0 = time.perf_counter()
            c2 = time.thread_time()
            tau, A = controller.evaluate(k * TICK_S, x)
            dt_us = (time.perf_counter() - t0) * 1e6
            cpu["evaluate"] += time.thread_time() - c2
            compute_us.append(dt_us)
            pub.put(encode(Linearization(sender="controller", seq=seq, tick=k, state_tick=k, x=x, tau_nm=tau, A=A,
                                         controller=cfg.controller, compute_us=dt_us)))  # fmt: skip
            seq += 1
            evaluated += 1
            last_tick = k
        ctx.write_result({"evaluations": evaluated, "compute_us_p50": float(np.median(compute_us)) if compute_us else None,
                          "main_thread_cpu_s": cpu,
                          "state_transit_us_p50": float(np.median(transit_us)) if transit_us else None,
                          "rejected": inbox.rejected})  # fmt: skip
        sub.undeclare()
        token.undeclare()
    return 0
