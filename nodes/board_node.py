"""One uOmodri board as a process: the shared firmware tick on shared memory, laws over Zenoh.

Lockstep: before its tick a, the board waits for the law due at a (the
schedule is known: every controller period, L ticks after the state it came
from). Realtime: a law takes effect at the first tick after it arrives.
"""

from __future__ import annotations

import logging
import os
import queue
import time

import numpy as np

from vhfi.boards.bank import BoardBank
from vhfi.boards.state import F_LAW_STATE_TICK, F_N_SWAPS, MODE_NAMES, REASON_NAMES, F_MODE, F_REASON
from vhfi.dynamics.robot import N_JOINTS
from vhfi.schema import (
    ArmCommand,
    BoardState,
    FeedbackLaw,
    Health,
    Inbox,
    board_arm_key,
    board_health_key,
    board_law_key,
    board_state_key,
    encode,
    liveliness_key,
)

from .dataplane.atomics import WAIT_OK, WAIT_STOP
from .dataplane.layout import PLANT_PID, STOP, link_fields, link_path, pid_index, plant_fields, plant_path
from .dataplane.loops import board_loop
from .dataplane.shm import ShmRegion
from .plant_node import pid_alive
from .qos import HOUSEKEEPING, state_qos
from .runtime import NodeContext, first_seq

log = logging.getLogger("vhfi.board")

REALTIME_CHUNK_TICKS = 8  # 200 µs: how often a realtime board looks at its inbox
LAW_WAIT_S = 10.0  # lockstep: give up on a due law after this long (its sender is gone)
HEALTH_EVERY_TICKS = 4000  # 10 Hz


class BoardNode:
    def __init__(self, ctx: NodeContext):
        self.ctx = ctx
        self.b = int(ctx.args["board_id"])
        self.cfg = ctx.run
        self.fw = self.cfg.firmware_config()
        B = self.fw.n_boards
        self.bank = BoardBank(self.fw, local_ids=[self.b])
        self.out = ShmRegion(link_path(ctx.run_id, self.b), link_fields(N_JOINTS, B, self.fw.hop_ticks), owner=True)
        self.out["sent"][:] = -1
        self.out["tick"][:] = -1
        stop = self.ctx.stop_event.is_set
        self.plant = ShmRegion.attach(plant_path(ctx.run_id), plant_fields(N_JOINTS, B), stop=stop)
        pred = self.fw.predecessor(self.b)
        self.inl = ShmRegion.attach(link_path(ctx.run_id, pred), link_fields(N_JOINTS, B, self.fw.hop_ticks), stop=stop)
        self.ctr = self.plant["ctr"]
        self.ctr[pid_index(B, self.b)] = os.getpid()
        self.inbox_law = Inbox(FeedbackLaw, board_id=self.b, n_joints=N_JOINTS, name=f"board{self.b}/law")
        self.inbox_arm = Inbox(ArmCommand, board_id=self.b, name=f"board{self.b}/arm")
        self.inbox = queue.SimpleQueue()  # (inbox, payload bytes), filled by Zenoh's thread
        self.laws_by_apply: dict[int, FeedbackLaw] = {}
        self.arms_received = 0
        self.law_transit_us: list[float] = []
        self.sample_wall_ns: dict[int, int] = {}
        self.latency_us: list[float] = []
        self.swaps_seen = 0
        self.law_waits_given_up = 0
        self.seq = first_seq()
        self.loop_s = 0.0  # wall time inside the compiled loop (the rest is Python and Zenoh)
        self.law_wait_s = 0.0  # lockstep: wall time waiting for due laws
        mem = self.bank.mem
        self.args = (
            self.ctr, self.plant["sleepers"], self.plant["enc"], self.plant["tau"], self.fw.hop_ticks,
            mem.int_params, mem.float_params, mem.joint_index, mem.status, mem.q_prev_rad, mem.v_est_rad_s,
            mem.known_x, mem.known_tick, mem.tau_cmd_nm, mem.law_A, mem.law_b, mem.pend_A, mem.pend_b, mem.pub_x,
            self.inl["x"], self.inl["tick"], self.inl["sent"], self.out["x"], self.out["tick"], self.out["sent"],
        )  # fmt: skip

    # -- Zenoh side (runs on Zenoh's thread) ---------------------------------
    # Callbacks only queue the bytes: decoding holds the GIL, and the main
    # thread must not wait behind it.
    def on_law(self, sample) -> None:
        self.inbox.put((self.inbox_law, sample.payload.to_bytes()))

    def on_arm(self, sample) -> None:
        self.inbox.put((self.inbox_arm, sample.payload.to_bytes()))

    # -- main loop ------------------------------------------------------------
    def drain(self, next_tick: int) -> None:
        """Handle everything that has arrived."""
        while True:
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                return
            self.handle(*item, next_tick=next_tick)

    def handle(self, inbox, payload: bytes, next_tick: int) -> None:
        """Arms at their tick; laws by apply tick (lockstep) or at next_tick (realtime)."""
        msg = inbox.accept(payload)  # rejected input is counted there and never applied
        if msg is None:
            return
        if isinstance(msg, ArmCommand):
            # Lockstep: the command's tick, so both executors arm at the same tick.
            at_tick = msg.tick if self.ctx.clock == "lockstep" else next_tick
            (self.bank.request_arm if msg.arm else self.bank.request_disarm)(self.b, at_tick=at_tick)
            self.arms_received += 1
        elif self.ctx.clock == "lockstep":
            self.law_transit_us.append((time.time_ns() - msg.wall_ns) / 1e3)
            self.laws_by_apply[msg.apply_tick] = msg
        else:
            self.install(msg, apply_tick=next_tick)

    def install(self, law: FeedbackLaw, apply_tick: int) -> None:
        if not self.bank.install_law(self.b, law.A_rows, law.b_nm, apply_tick, law.seq, law.state_tick):
            log.warning("board %d: law seq %d rejected by the firmware boundary", self.b, law.seq)

    def wait_for_law(self, apply_tick: int) -> None:
        deadline = time.monotonic() + LAW_WAIT_S
        # The first law comes with its arm command, on another key: wait for both.
        while apply_tick not in self.laws_by_apply or self.arms_received == 0:
            if self.ctx.stop_event.is_set() or self.ctr[STOP] != 0 or time.monotonic() > deadline:
                self.law_waits_given_up += 1
                log.warning("board %d: law due at tick %d never came; running on (watchdog decides)", self.b, apply_tick)
                return
            try:
                item = self.inbox.get(timeout=0.05)
            except queue.Empty:
                continue
            self.handle(*item, next_tick=apply_tick)
        self.install(self.laws_by_apply.pop(apply_tick), apply_tick)
        for stale in [a for a in self.laws_by_apply if a < apply_tick]:
            del self.laws_by_apply[stale]

    def publish_state(self, session_pub, k: int) -> None:
        tick, q, v = self.bank.published(self.b)
        st = self.bank.mem.status[self.b]
        mode = MODE_NAMES[st[F_MODE]]
        msg = BoardState(
            sender=f"board{self.b}", seq=self.seq, tick=tick, board_id=self.b,
            joint_index=tuple(int(j) for j in self.fw.joint_index[self.b]), q_rad=q, v_rad_s=v,
            tau_nm=self.bank.torque_nm(self.b), mode=mode,
            safe_reason=REASON_NAMES[st[F_REASON]] if mode == "safe" else "",
            law_seq=int(self.bank.status(self.b).law_seq),
        )  # fmt: skip
        self.seq += 1
        session_pub.put(encode(msg))

    def health(self) -> Health:
        status = self.bank.status(self.b)
        counters = {f"law_{k}": v for k, v in self.inbox_law.rejected.items()}
        counters.update({f"arm_{k}": v for k, v in self.inbox_arm.rejected.items()})
        counters.update({f"firmware_{k}": v for k, v in status.rejected.items()})
        counters.update({"laws_applied": status.laws_applied, "safe_latches": status.safe_latches,
                         "saturated": status.saturated_ticks, "law_waits_given_up": self.law_waits_given_up})  # fmt: skip
        return Health(sender=f"board{self.b}", seq=self.seq, tick=max(status.last_tick, 0), node=f"board{self.b}",
                      status="safe" if status.mode == "safe" else "ok", counters=counters, mode=status.mode,
                      safe_reason=status.safe_reason or None)  # fmt: skip

    def run(self) -> int:
        ctx, cfg, b = self.ctx, self.cfg, self.b
        board_loop(b, 0, 0, *self.args)  # compile before declaring ready
        publish = self.fw.publish_every_ticks
        period, latency = cfg.controller_period_ticks, cfg.latency_ticks
        k_last = cfg.last_tick
        with ctx.open_session() as session:
            token = session.liveliness().declare_token(liveliness_key(ctx.robot, "board", b))
            pub_state = session.declare_publisher(board_state_key(ctx.robot, b), **state_qos(ctx.clock))
            pub_health = session.declare_publisher(board_health_key(ctx.robot, b), **HOUSEKEEPING)
            subs = [
                session.declare_subscriber(board_law_key(ctx.robot, b), self.on_law),
                session.declare_subscriber(board_arm_key(ctx.robot, b), self.on_arm),
            ]
            ctx.mark_ready()
            exit_reason = "finished"
            t_start = time.perf_counter()
            if not ctx.wait_go():
                exit_reason = "never started"
                k_last = -1
            k = 0
            next_due = latency  # the first law comes from the state of tick 0
            while k <= k_last:
                if ctx.clock == "lockstep" and next_due == k:
                    t_wait = time.perf_counter()
                    self.wait_for_law(k)
                    self.law_wait_s += time.perf_counter() - t_wait
                    next_due += period
                self.drain(k)
                end = min(-(-k // publish) * publish, k_last)
                if ctx.clock == "lockstep" and next_due > k:
                    end = min(end, next_due - 1)
                if ctx.clock == "realtime":
                    end = min(end, k + REALTIME_CHUNK_TICKS - 1)
                t_loop = time.perf_counter()
                done, status = board_loop(b, k, end - k + 1, *self.args)
                self.loop_s += time.perf_counter() - t_loop
                k += done
                if status == WAIT_STOP:
                    exit_reason = "plant stopped"
                    break
                if ctx.stop_event.is_set():
                    exit_reason = "stopped by signal"
                    break
                if status != WAIT_OK:
                    if not pid_alive(int(self.ctr[PLANT_PID])):
                        exit_reason = "plant gone"
                        log.error("board %d: the plant process is gone; exiting", b)
                        break
                    continue
                last = k - 1
                if last % publish == 0:
                    self.sample_wall_ns[last] = time.time_ns()
                    self.publish_state(pub_state, last)
                    if last % HEALTH_EVERY_TICKS == 0:
                        pub_health.put(encode(self.health()))
                self.note_swaps()
            self.run_s = time.perf_counter() - t_start
            ctx.write_result(self.result(exit_reason))
            for sub in subs:
                sub.undeclare()
            token.undeclare()
        for region in (self.inl, self.plant, self.out):
            region.close()
        return 0

    def note_swaps(self) -> None:
        """Latency from a state sample to the law built from it being active here."""
        st = self.bank.mem.status[self.b]
        if st[F_N_SWAPS] != self.swaps_seen:
            self.swaps_seen = int(st[F_N_SWAPS])
            sampled = self.sample_wall_ns.pop(int(st[F_LAW_STATE_TICK]), None)
            if sampled is not None:
                self.latency_us.append((time.time_ns() - sampled) / 1e3)
            for old in [t for t in self.sample_wall_ns if t < st[F_LAW_STATE_TICK]]:
                del self.sample_wall_ns[old]

    def result(self, exit_reason: str) -> dict:
        status = self.bank.status(self.b)
        lat = np.asarray(self.latency_us)
        return {
            "board_id": self.b,
            "loop_s": self.loop_s,
            "law_wait_s": self.law_wait_s,
            "law_transit_us_p50": float(np.median(self.law_transit_us)) if self.law_transit_us else None,
            "run_s": getattr(self, "run_s", None),
            "exit_reason": exit_reason,
            "mode": status.mode,
            "safe_reason": status.safe_reason,
            "safe_tick": status.safe_tick,
            "laws_applied": status.laws_applied,
            "last_tick": status.last_tick,
            "health": dict(self.health().counters),
            "inbox_law_rejected": self.inbox_law.rejected,
            "inbox_arm_rejected": self.inbox_arm.rejected,
            "latency_us": lat.tolist()[-20000:],
        }


def main(ctx: NodeContext) -> int:
    node = BoardNode(ctx)
    ctx.install_signal_handlers()
    return node.run()
