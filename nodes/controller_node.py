"""The controller process: τ(x; t) and A = ∂τ/∂x on the newest full published state.

The state is every board's BoardState of one tick, and for a floating robot the IMU member's ImuState of the
same tick: x = (θ, q, ω, v) in the run's layout (boards/state_layout.py), as the in-process executor builds it."""

from __future__ import annotations

import logging
import threading
import time

import msgspec
import numpy as np

from vhfi.dynamics.controllers.factory import make_controller
from vhfi.dynamics.controllers.jacobian import (check_rate_budget, controller_result, jacobian_source, torque_rate,
                                                torque_rate_source)  # fmt: skip
from vhfi.dynamics.errors import ControllerStepFailed
from vhfi.dynamics.linearizer import output_problem
from vhfi.boards.config import TICK_S
from vhfi.schema import BoardState, ImuState, Inbox, imu_state_key, linearization_key, liveliness_key, topic_pattern
from vhfi.schema.checks import MAX_TEXT_CHARS
from vhfi.schema.command_encoder import LinearizationEncoder

from vhfi.nodes.transport.qos import COMMAND
from vhfi.nodes.context import NodeContext, first_seq
from vhfi.nodes.sched import set_thread_command_path

log = logging.getLogger("vhfi.controller")


class _TickOnly(msgspec.Struct):
    """The one field the pre-filter reads; msgspec skips the others without building them."""

    tick: int


_TICK_DECODER = msgspec.msgpack.Decoder(_TickOnly)


def _due(payload: bytes, period: int, last_tick: int) -> bool:
    """Cheap look at the tick; anything odd goes on to the strict decoder, which rejects it."""
    try:
        tick = _TICK_DECODER.decode(payload).tick
    except Exception:  # noqa: BLE001 - malformed input (msgspec's errors, RecursionError) is the strict decoder's
        return True
    return tick % period == 0 and tick > last_tick


IMU = "imu"  # the IMU member's key among a tick's states (boards are keyed by board id)


class ControllerLoop:
    """Everything the controller does with one BoardState (or ImuState) payload; called from the subscriber's
    callback.

    Working in the callback saves a thread hand-off per message on the command path's critical loop
    (state -> linearization -> law -> board): on a 2-core machine each wake-up of another thread costs
    about as much as the work. Callbacks may come from more than one thread, hence the lock.
    """

    def __init__(self, cfg, pub, go_path=None):
        self.cfg = cfg
        self.pub = pub
        fw = cfg.firmware_config()
        self.layout = fw.layout
        self.n_boards = fw.n_boards
        self.n_members = fw.n_members  # the boards, and a floating robot's IMU
        self.controller = make_controller(cfg)
        self.period = cfg.controller_period_ticks
        self.n_joints = n = cfg.n_joints
        self.inbox = Inbox(BoardState, n_joints=n, name="controller/state")
        self.inbox_imu = Inbox(ImuState, name="controller/imu")
        self.by_tick: dict[int, dict[int | str, BoardState | ImuState]] = {}
        self.x = np.zeros(self.layout.n_state)
        self.encoder = LinearizationEncoder("controller")
        self.seq, self.evaluated, self.compute_us, self.transit_us = first_seq(), 0, [], []
        self.cpu = {"decode": 0.0, "evaluate": 0.0}
        self.last_tick = -1
        self.withheld = 0  # outputs the wire cannot carry (NaN, shape): only their reason is sent
        self.lock = threading.Lock()
        self.running = False  # from the go: before it, states are dropped unread
        self.stopped = False
        self.go_path = go_path  # the launcher's go file, looked at when a state comes before we saw the go

    def on_payload(self, payload: bytes) -> None:
        """A board's state."""
        if self._started():
            with self.lock:
                self._step(payload, self.inbox)

    def on_imu_payload(self, payload: bytes) -> None:
        """The IMU member's θ and ω (a floating robot)."""
        if self._started():
            with self.lock:
                self._step(payload, self.inbox_imu)

    def _started(self) -> bool:
        if not self.running:
            # Boards publish once they see the go, which may be before this process's poll does: a state
            # dropped here would stall lockstep for its law. Any state means the go exists; look.
            if self.stopped or self.go_path is None or not self.go_path.exists():
                return False
            self.running = True
        return True

    def _step(self, payload: bytes, inbox: Inbox) -> None:
        c1 = time.thread_time()
        if not _due(payload, self.period, self.last_tick):
            return  # a 1 kHz sample between our 500 Hz evaluations: not worth a strict decode
        msg = inbox.accept(payload)
        self.cpu["decode"] += time.thread_time() - c1
        if msg is None:
            return
        self.transit_us.append((time.time_ns() - msg.wall_ns) / 1e3)
        if msg.tick % self.period or msg.tick <= self.last_tick:
            return
        states = self.by_tick.setdefault(msg.tick, {})
        states[IMU if isinstance(msg, ImuState) else msg.board_id] = msg
        if len(states) < self.n_members:
            return
        # Complete: run on it, and forget anything older (realtime may skip).
        k = msg.tick
        for old in [t for t in self.by_tick if t <= k]:
            del self.by_tick[old]
        x, layout = self.x, self.layout
        for s in states.values():
            if isinstance(s, ImuState):
                x[layout.theta], x[layout.omega] = s.theta_rad, s.omega_rad_s
            else:
                x[[layout.q_column(j) for j in s.joint_index]] = s.q_rad
                x[[layout.v_column(j) for j in s.joint_index]] = s.v_rad_s
        t0 = time.perf_counter()
        c2 = time.thread_time()
        try:
            tau, A = self.controller.evaluate(k * TICK_S, x)
            tau_dot = torque_rate(self.controller, k * TICK_S, x) if self.cfg.time_term else None
            problem = None
        except ControllerStepFailed as exc:  # e.g. an MPC solve that failed: withheld, as a bad output is
            tau, A, tau_dot, problem = None, None, None, str(exc)
        dt_us = (time.perf_counter() - t0) * 1e6
        self.cpu["evaluate"] += time.thread_time() - c2
        self.compute_us.append(dt_us)
        self.evaluated += 1
        self.last_tick = k
        problem = problem or output_problem(x, tau, A, self.n_joints, tau_dot, layout.n_state)
        if problem is not None:
            # The linearizer rejects it in-process. Here the reason goes instead, so that the linearizer counts it
            # (once, for the fleet) and tells the boards no law comes for this state: lockstep boards stop waiting.
            self.withheld += 1
            log.warning("linearization at tick %d withheld: %s", k, problem)
            tau, A, tau_dot = np.zeros(self.n_joints), np.zeros((self.n_joints, layout.n_state)), None
        # The bytes of encode(Linearization(...)), without building the message.
        self.pub.put(self.encoder.encode(seq=self.seq, state_tick=k, x=x, tau_nm=tau, A=A,
                                         controller=self.cfg.controller, compute_us=dt_us,
                                         withheld=(problem or "")[:MAX_TEXT_CHARS], tau_dot_nm_s=tau_dot))  # fmt: skip
        self.seq += 1

    def result(self) -> dict:
        with self.lock:
            return {"evaluations": self.evaluated, "jacobian_source": jacobian_source(self.controller),
                    **({"torque_rate_source": torque_rate_source(self.controller)} if self.cfg.time_term else {}),
                    "compute_us_p50": float(np.median(self.compute_us)) if self.compute_us else None,
                    "callback_cpu_s": dict(self.cpu),
                    "state_transit_us_p50": float(np.median(self.transit_us)) if self.transit_us else None,
                    "withheld_linearizations": self.withheld, "rejected": self.inbox.rejected,
                    **({"rejected_imu": self.inbox_imu.rejected} if self.n_members > self.n_boards else {}),
                    **controller_result(self.controller)}  # fmt: skip


def main(ctx: NodeContext) -> int:
    cfg = ctx.run
    ctx.install_signal_handlers()
    set_thread_command_path(True)  # the whole process is command path
    with ctx.open_session() as session:
        pub = session.declare_publisher(linearization_key(ctx.robot), **COMMAND)
        loop = ControllerLoop(cfg, pub, go_path=ctx.go_path)
        if ctx.clock == "realtime":  # lockstep waits for every law; real time cannot
            # On an instance of its own: timing calls must not move the run's controller (an MPC's warm start).
            home = np.zeros(loop.layout.n_state)
            home[[loop.layout.q_column(j) for j in range(cfg.n_joints)]] = cfg.robot_file.home_rad
            cost_us = check_rate_budget(make_controller(cfg), home, time_term=cfg.time_term)
            log.info("one evaluation takes %.0f µs of the %.0f µs period", cost_us, 1e6 / cfg.controller_rate_hz)
        sub = session.declare_subscriber(topic_pattern(ctx.robot, "board", "state"),
                                         ctx.in_callback(lambda sample: loop.on_payload(sample.payload.to_bytes())))  # fmt: skip
        subs = [sub]
        if loop.n_members > loop.n_boards:
            subs.append(session.declare_subscriber(imu_state_key(ctx.robot), ctx.in_callback(
                lambda sample: loop.on_imu_payload(sample.payload.to_bytes()))))  # fmt: skip
        token = session.liveliness().declare_token(liveliness_key(ctx.robot, "controller", 0))
        ctx.mark_ready()
        ctx.wait_go()
        loop.running = True
        while not ctx.stop_event.wait(0.1):  # the work happens in Zenoh's callback (ControllerLoop)
            pass
        loop.stopped, loop.running = True, False
        for sub in subs:
            sub.undeclare()
        ctx.write_result(loop.result())
        token.undeclare()
    ctx.raise_callback_error()
    return 0
