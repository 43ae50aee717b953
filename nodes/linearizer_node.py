"""The linearizer process: the only one allowed to command boards (FeedbackLaw, arm/disarm)."""

from __future__ import annotations

import logging
import queue
import threading
import time

import numpy as np

from vhfi.dynamics.linearizer import (ArmOrder, ArmPolicy, BoardLaw, LinearizationRejected, Linearizer,
                                      feedback_law_fields)  # fmt: skip
from vhfi.schema import (
    MODE_SAFE,
    ArmCommand,
    Health,
    Inbox,
    Linearization,
    board_arm_key,
    board_law_key,
    encode,
    linearization_key,
    liveliness_key,
    topic_pattern,
)
from vhfi.schema.command_encoder import FeedbackLawEncoder

from vhfi.nodes.transport.qos import COMMAND
from vhfi.nodes.context import LINEARIZER_SENDER, NodeContext, first_seq
from vhfi.nodes.sched import set_thread_command_path

log = logging.getLogger("vhfi.linearizer")
SENDER = LINEARIZER_SENDER


class LinearizerLoop:
    """Everything the linearizer does with one Linearization payload; called from the subscriber's callback.

    One Linearization in, one FeedbackLaw per board out (and the arm orders of the ArmPolicy before them), in
    the callback: a thread hand-off here would cost as much as the work (see ControllerLoop in
    controller_node). Board health (10 Hz) is queued by its own callback and read here, under the lock that
    also orders the callbacks against the go and the disarm: nothing is commanded outside them.
    """

    def __init__(self, cfg, law_pubs, arm_pubs, clock=time.monotonic, go_path=None):
        fw = cfg.firmware_config()
        floating = cfg.robot_file.floating
        self.lin = Linearizer(fw.joint_index, cfg.mode, cfg.latency_ticks, time_term=cfg.time_term, floating=floating)
        self.arm_policy = ArmPolicy(fw.n_boards)
        self.inbox = Inbox(Linearization, n_joints=fw.n_joints, floating=floating, name="linearizer/linearization")
        self.health_inbox = Inbox(Health, name="linearizer/health")
        self.health: queue.SimpleQueue = queue.SimpleQueue()
        self.law_pubs, self.arm_pubs = law_pubs, arm_pubs
        self.law_encoder = FeedbackLawEncoder(SENDER)
        self.clock = clock
        self.seq = first_seq()
        self.laws_sent = 0
        self.laws_withheld = 0
        self.transit_us: list[float] = []
        self.lock = threading.Lock()
        self.commanding = False  # from the go until the disarm, under the lock
        self.stopped = False
        self.go_path = go_path  # the launcher's go file, looked at when a linearization comes before we saw it

    # -- callbacks -------------------------------------------------------------------------------------------
    def on_health(self, payload: bytes) -> None:
        self.health.put(payload)

    def on_payload(self, payload: bytes) -> None:
        with self.lock:
            if not self.commanding and not self.stopped and self.go_path is not None and self.go_path.exists():
                self.commanding = True  # it came from a state sent after the go, which our poll has not seen yet
            if self.commanding:  # not before the go, nor for a callback still running after the disarm
                self._step(payload)

    # -- go and stop -----------------------------------------------------------------------------------------
    def start(self) -> None:
        with self.lock:
            self.commanding = True

    def stop(self) -> None:
        """A callback still running finishes its laws first; then the boards go to their safe law."""
        with self.lock:
            self.commanding, self.stopped = False, True
            for order in self.arm_policy.disarm_orders():
                self._send_arm(order)

    # -- work ------------------------------------------------------------------------------------------------
    def _step(self, payload: bytes) -> None:
        msg = self.inbox.accept(payload)
        if msg is None:
            return
        self.transit_us.append((time.time_ns() - msg.wall_ns) / 1e3)
        try:
            if msg.withheld:  # the controller refused its output: its reason is the rejection, counted here
                raise self.lin.reject(msg.state_tick, msg.withheld)
            laws = self.lin.build(msg.x, msg.tau_nm, msg.A, msg.state_tick, msg.tau_dot_nm_s)
        except LinearizationRejected as exc:
            # No law goes out, and the boards' law watchdog decides (as in-process). The boards hear that none
            # comes for this apply tick, so a lockstep board runs on instead of waiting for it.
            log.warning("%s", exc)
            withheld = self.lin.withheld_laws(msg.state_tick)
            self._send_laws(withheld)
            self.laws_withheld += len(withheld)
            return
        self._take_health()
        for order in self.arm_policy.orders_for(laws, self.clock()):
            if order.rearm_reason:
                log.warning("re-arming board %d after %s", order.board_id, order.rearm_reason)
            self._send_arm(order)
        self._send_laws(laws)
        self.laws_sent += len(laws)

    def _take_health(self) -> None:
        """Which boards sit in SAFE, and why, from the health queued since the last law."""
        while True:
            try:
                msg = self.health_inbox.accept(self.health.get_nowait())
            except queue.Empty:
                return
            if msg is not None:
                self.arm_policy.note_board(int(msg.node.removeprefix("board")), msg.mode == MODE_SAFE,
                                           msg.safe_reason or "")  # fmt: skip

    def _send_laws(self, laws: list[BoardLaw]) -> None:
        for law in laws:  # the bytes of encode(feedback_law(law, ...)), without building the message
            self.law_pubs[law.board_id].put(self.law_encoder.encode(seq=self.seq, **feedback_law_fields(law)))
            self.seq += 1

    def _send_arm(self, order: ArmOrder) -> None:
        self.arm_pubs[order.board_id].put(encode(ArmCommand(sender=SENDER, seq=self.seq, tick=order.at_tick,
                                                            board_id=order.board_id, arm=order.arm)))  # fmt: skip
        self.seq += 1

    def result(self) -> dict:
        with self.lock:
            return {"rearms": self.arm_policy.rearms,
                    "linearization_transit_us_p50": float(np.median(self.transit_us)) if self.transit_us else None,
                    "laws_sent": self.laws_sent, "laws_withheld": self.laws_withheld, **self.lin.rejections.as_dict(),
                    "rejected": self.inbox.rejected}  # fmt: skip


def main(ctx: NodeContext) -> int:
    robot, n_boards = ctx.robot, ctx.run.firmware_config().n_boards
    ctx.install_signal_handlers()
    set_thread_command_path(True)  # the whole process is command path
    with ctx.open_session() as session:
        law_pubs = [session.declare_publisher(board_law_key(robot, b), **COMMAND) for b in range(n_boards)]
        arm_pubs = [session.declare_publisher(board_arm_key(robot, b), **COMMAND) for b in range(n_boards)]
        loop = LinearizerLoop(ctx.run, law_pubs, arm_pubs, go_path=ctx.go_path)
        sub = session.declare_subscriber(linearization_key(robot),
                                         ctx.in_callback(lambda sample: loop.on_payload(sample.payload.to_bytes())))  # fmt: skip
        sub_health = session.declare_subscriber(topic_pattern(robot, "board", "health"),
                                                lambda sample: loop.on_health(sample.payload.to_bytes()))  # fmt: skip
        token = session.liveliness().declare_token(liveliness_key(robot, "linearizer", 0))
        ctx.mark_ready()
        ctx.wait_go()
        loop.start()
        while not ctx.stop_event.wait(0.1):  # the work happens in Zenoh's callback (LinearizerLoop)
            pass
        loop.stop()
        sub.undeclare()
        ctx.write_result(loop.result())
        sub_health.undeclare()
        token.undeclare()
    ctx.raise_callback_error()
    return 0
