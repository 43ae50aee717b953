"""The linearizer process: the only one allowed to command boards (FeedbackLaw, arm/disarm)."""

from __future__ import annotations

import logging
import queue
import threading
import time

import numpy as np

from vhfi.dynamics.linearizer import LinearizationRejected, Linearizer
from vhfi.dynamics.robot import N_JOINTS
from vhfi.schema import (
    LAW_WITHHELD,
    ArmCommand,
    Health,
    FeedbackLaw,
    Inbox,
    Linearization,
    board_arm_key,
    board_law_key,
    encode,
    linearization_key,
    liveliness_key,
    topic_pattern,
)

from vhfi.nodes.transport.qos import COMMAND
from vhfi.nodes.context import NodeContext, first_seq
from vhfi.nodes.sched import set_thread_command_path

log = logging.getLogger("vhfi.linearizer")


REARM_REASONS = ("law_timeout",)
REARM_HOLDOFF_S = 0.1


def _take_states(states: queue.SimpleQueue, inbox: Inbox, safe_reason: dict[int, str]) -> None:
    while True:
        try:
            msg = inbox.accept(states.get_nowait())
        except queue.Empty:
            return
        if msg is None:
            continue
        board_id = int(msg.node.removeprefix("board"))
        if msg.mode == "safe":
            safe_reason[board_id] = msg.safe_reason or ""
        else:
            safe_reason.pop(board_id, None)


def main(ctx: NodeContext) -> int:
    cfg = ctx.run
    fw = cfg.firmware_config()
    lin = Linearizer(fw.joint_index, cfg.mode, cfg.latency_ticks)
    inbox = Inbox(Linearization, n_joints=N_JOINTS, name="linearizer/linearization")
    ctx.install_signal_handlers()

    # Board health (10 Hz) tells the linearizer which boards sit in SAFE, and why.
    state_inbox = Inbox(Health, name="linearizer/health")
    board_safe_reason: dict[int, str] = {}
    rearmed_at_s: dict[int, float] = {}

    def on_state(sample) -> None:
        states.put(sample.payload.to_bytes())

    states: queue.SimpleQueue = queue.SimpleQueue()

    seq, laws_sent, laws_withheld, armed = first_seq(), 0, 0, False
    transit_us: list[float] = []
    rearms = 0
    lock = threading.Lock()
    commanding = False  # from the go until the disarm, under the lock: nothing is commanded outside it
    set_thread_command_path(True)  # the whole process is command path
    with ctx.open_session() as session:
        law_pubs = [session.declare_publisher(board_law_key(ctx.robot, b), **COMMAND) for b in range(fw.n_boards)]
        arm_pubs = [session.declare_publisher(board_arm_key(ctx.robot, b), **COMMAND) for b in range(fw.n_boards)]

        def arm_all(arm: bool, tick: int) -> None:
            nonlocal seq
            for b, pub in enumerate(arm_pubs):
                pub.put(encode(ArmCommand(sender="linearizer", seq=seq, tick=tick, board_id=b, arm=arm)))
                seq += 1

        def withhold_all(state_tick: int) -> None:
            nonlocal seq, laws_withheld
            apply_tick = state_tick + lin.latency_ticks
            for b, pub in enumerate(law_pubs):
                rows = len(fw.joint_index[b])
                pub.put(encode(FeedbackLaw(
                    sender="linearizer", seq=seq, tick=state_tick, board_id=b, A_rows=np.zeros((rows, fw.n_state)),
                    b_nm=np.zeros(rows), apply_tick=apply_tick, state_tick=state_tick, mode=LAW_WITHHELD)))  # fmt: skip
                seq += 1
                laws_withheld += 1

        def on_linearization(sample) -> None:
            """One Linearization in, one FeedbackLaw per board out, in the callback: a thread hand-off here
            would cost as much as the work (see ControllerLoop in controller_node)."""
            nonlocal seq, laws_sent, armed, rearms
            payload = sample.payload.to_bytes()
            with lock:
                if not commanding:  # before the go, or a callback still running after the disarm
                    return
                msg = inbox.accept(payload)
                if msg is None:
                    return
                transit_us.append((time.time_ns() - msg.wall_ns) / 1e3)
                try:
                    if msg.withheld:  # the controller refused its output: its reason is the rejection, counted here
                        raise lin.reject(msg.state_tick, msg.withheld)
                    laws = lin.build(msg.x, msg.tau_nm, msg.A, msg.state_tick)
                except LinearizationRejected as exc:
                    # No law goes out, and the boards' law watchdog decides (as in-process). The boards hear that
                    # none comes for this apply tick, so a lockstep board runs on instead of waiting for it.
                    log.warning("%s", exc)
                    withhold_all(msg.state_tick)
                    return
                if not armed:
                    # Armed for the tick the first law applies; boards in lockstep wait for both.
                    arm_all(True, laws[0].apply_tick)
                    armed = True
                _take_states(states, state_inbox, board_safe_reason)
                now = time.monotonic()
                for b, reason in list(board_safe_reason.items()):
                    # Only a lapse of laws is ours to repair: a stale peer or a limit
                    # violation is a hardware matter for the operator.
                    if reason in REARM_REASONS and now - rearmed_at_s.get(b, -1e9) > REARM_HOLDOFF_S:
                        arm_pubs[b].put(encode(ArmCommand(sender="linearizer", seq=seq, tick=laws[0].apply_tick,
                                                          board_id=b, arm=True)))  # fmt: skip
                        seq += 1
                        rearms += 1
                        rearmed_at_s[b] = now
                        log.warning("re-arming board %d after %s", b, reason)
                        del board_safe_reason[b]
                for law, pub in zip(laws, law_pubs):
                    pub.put(encode(FeedbackLaw(sender="linearizer", seq=seq, tick=law.state_tick, board_id=law.board_id,
                                               A_rows=law.A_rows, b_nm=law.b_nm, apply_tick=law.apply_tick,
                                               state_tick=law.state_tick, mode=law.mode)))  # fmt: skip
                    seq += 1
                    laws_sent += 1

        sub = session.declare_subscriber(linearization_key(ctx.robot), ctx.in_callback(on_linearization))
        sub_state = session.declare_subscriber(topic_pattern(ctx.robot, "board", "health"), on_state)
        token = session.liveliness().declare_token(liveliness_key(ctx.robot, "linearizer", 0))
        ctx.mark_ready()
        ctx.wait_go()
        with lock:
            commanding = True
        while not ctx.stop_event.wait(0.1):
            pass
        with lock:  # a callback still running finishes its laws first; none commands after the disarm
            commanding = False
            # Stopping: boards go to their safe law before anything else stops.
            if armed:
                arm_all(False, 0)
        sub.undeclare()
        ctx.write_result({"rearms": rearms, "linearization_transit_us_p50": float(np.median(transit_us)) if transit_us else None,
                          "laws_sent": laws_sent, "laws_withheld": laws_withheld, **lin.rejections.as_dict(),
                          "rejected": inbox.rejected})
        sub_state.undeclare()
        token.undeclare()
    ctx.raise_callback_error()
    return 0
