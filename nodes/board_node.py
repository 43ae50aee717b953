"""One uOmodri board as a process: the shared firmware tick on shared memory, laws over Zenoh.

Two threads, as on the board itself, where the control interrupt never waits
for the SPI link:
- the firmware thread runs the compiled 40 kHz loop for the whole run, without
  the GIL (`dataplane/loops.py: board_run`);
- the communication thread (this module's Python, with Zenoh's callbacks)
  validates laws and arm commands into the mailbox, and publishes the 1 kHz
  samples the firmware thread leaves there (`dataplane/mailbox.py`).

Lockstep: before its tick a, the board waits for the law due at a (the
schedule is known: every controller period, L ticks after the state it came
from). Realtime: a law takes effect at the first tick after it arrives.
"""

from __future__ import annotations

import logging
import os
import threading
import time

import numpy as np

from vhfi.boards.bank import BoardBank
from vhfi.boards.ring import ring_stale_ticks
from vhfi.boards.state import ARM_ARM, ARM_DISARM, MODE_NAMES, REASON_NAMES
from vhfi.schema.modes import MODE_SAFE, STATUS_OK, STATUS_SAFE
from vhfi.schema import (
    LAW_WITHHELD,
    ArmCommand,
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

from vhfi.schema.state_encoder import BoardStateEncoder

from vhfi.nodes.board_record import AppliedLawRecord, LatencyPairing
from vhfi.nodes.dataplane.atomics import FUTEX_TIMEOUT_NS, atomic_load
from vhfi.nodes.dataplane.layout import (
    PLANT_PID,
    PlantShm,
    link_fields_of,
    link_path,
    pid_index,
    plant_fields_of,
    plant_path,
    ring_link,
)
from vhfi.nodes.dataplane.loops import board_run, new_run_state
from vhfi.nodes.dataplane.mailbox import (
    ARM_NEXT_TICK,
    HOT_EXITED,
    LAW_WAITS_GIVEN_UP,
    LAWS_SUPERSEDED,
    SAMPLES_DROPPED,
    SWAPS_DROPPED,
    Mailbox,
)
from vhfi.nodes.dataplane.shm import ShmRegion
from vhfi.nodes.firmware_thread import ThreadCpu, run_firmware
from vhfi.nodes.transport.qos import HOUSEKEEPING, state_qos
from vhfi.nodes.context import LINEARIZER_SENDER, NodeContext, first_seq
from vhfi.nodes.sched import release_thread_pin, set_thread_command_path

log = logging.getLogger("vhfi.board")

HEALTH_EVERY_TICKS = 4000  # 10 Hz
SAMPLE_WAIT_MS = 20  # the communication thread looks at its stop flag at least this often
MAILBOX_FULL_WAIT_S = 0.001
LATENCY_WINDOW = 1000  # Health reports latency percentiles over the last second of laws


class BoardNode:
    def __init__(self, ctx: NodeContext):
        self.ctx = ctx
        self.b = int(ctx.args["board_id"])
        self.cfg = ctx.run
        self.fw = self.cfg.firmware_config()
        self.realtime = ctx.clock == "realtime"
        self.bank = BoardBank(self.fw, local_ids=[self.b])
        self.out = ShmRegion(link_path(ctx.run_id, self.b), link_fields_of(self.fw), owner=True)
        self.out["sent"][:] = -1
        self.out["tick"][:] = -1
        stop = self.ctx.stop_event.is_set
        self.plant = ShmRegion.attach(plant_path(ctx.run_id), plant_fields_of(self.fw), stop=stop)
        pred = self.fw.predecessor(self.b)  # board 0's is a floating robot's IMU member
        self.inl = ShmRegion.attach(link_path(ctx.run_id, pred), link_fields_of(self.fw), stop=stop)
        self.ctr = self.plant["ctr"]
        self.ctr[pid_index(self.fw.n_members, self.b)] = os.getpid()
        self.mb = Mailbox(self.fw.n_state)
        # Its BoardState bytes, as encode(BoardState(...)) gives them, without building one per sample.
        self.state_encoder = BoardStateEncoder(f"board{self.b}", self.b, tuple(int(j) for j in self.fw.joint_index[self.b]))
        # Commands from the linearizer only: order is then one sender's seq, and a law posing under another
        # name is counted (unexpected_sender), never staged.
        self.inbox_law = Inbox(FeedbackLaw, board_id=self.b, n_joints=self.fw.n_joints, floating=self.fw.imu,
                               name=f"board{self.b}/law", senders={LINEARIZER_SENDER})  # fmt: skip
        self.inbox_arm = Inbox(ArmCommand, board_id=self.b, name=f"board{self.b}/arm", senders={LINEARIZER_SENDER})
        self._law_lock = threading.Lock()
        self._arm_lock = threading.Lock()
        self.mailbox_full = 0
        self.laws_withheld = 0  # apply ticks the linearizer said no law comes for
        self.law_transit_us: list[float] = []
        self.latency = LatencyPairing()
        self.applied_laws = AppliedLawRecord()
        self.seq = first_seq()
        self.exit_reason = "never started"
        self.thread_cpu = ThreadCpu()
        # The status row keeps the latest latch only; the first is what a fault test checks against the watchdog.
        self.first_safe: tuple[int, str] | None = None  # (safe_tick, safe_reason)
        # The firmware thread's resumable loop state (the first law is due L ticks in).
        # The wait sleeps in futex waits of about 1 ms (atomics.FUTEX_TIMEOUT_NS).
        law_wait_sleeps = max(1, round(self.cfg.lockstep_law_wait_s * 1e9 / FUTEX_TIMEOUT_NS))
        self.run_state = new_run_state(self.cfg.latency_ticks, law_wait_sleeps)
        # What the compiled loop takes beyond the board, the clock and the state; by name, never by position.
        self.memory = dict(plant=PlantShm.of(self.plant), fw=self.bank.mem, inl=ring_link(self.inl),
                           outl=ring_link(self.out), mb=self.mb.memory)  # fmt: skip

    # -- Zenoh's threads: validate into the mailbox ------------------------------
    def on_law(self, sample) -> None:
        with self._law_lock:
            msg = self.inbox_law.accept(sample.payload.to_bytes())  # rejected input is counted and never applied
            if msg is None:
                return
            if msg.mode == LAW_WITHHELD:
                # No law for this apply tick: never staged; the current law stays and the watchdog decides.
                self.laws_withheld += 1
                if not self.realtime:
                    self.mb.post_withheld(msg.apply_tick)  # lockstep: stop waiting for it
                return
            if not self.bank.check_law(self.b, msg.A_rows, msg.b_nm, msg.apply_tick, msg.b_dot_nm_s, msg.state_tick,
                                       msg.base_quat_wxyz, msg.b_no_imu_nm):  # fmt: skip
                return  # the firmware limits; the Inbox checked order
            self.law_transit_us.append((time.time_ns() - msg.wall_ns) / 1e3)
            self.applied_laws.note_accepted(msg.seq, msg.sender, msg.A_rows, msg.b_nm, msg.b_dot_nm_s)
            while not self.mb.post_law(msg.A_rows, msg.b_nm, msg.apply_tick, msg.seq, msg.state_tick, msg.b_dot_nm_s,
                                       msg.base_quat_wxyz, msg.b_no_imu_nm):  # fmt: skip
                if self.realtime or self.ctx.stop_event.is_set():
                    self.mailbox_full += 1  # a stuck firmware thread; the law watchdog will act
                    return
                time.sleep(MAILBOX_FULL_WAIT_S)  # lockstep: every law must reach the firmware

    def on_arm(self, sample) -> None:
        with self._arm_lock:
            msg = self.inbox_arm.accept(sample.payload.to_bytes())
            if msg is None:
                return
            # Lockstep: the command's tick, so both executors arm at the same tick.
            at_tick = ARM_NEXT_TICK if self.realtime else msg.tick
            if not self.mb.post_arm(ARM_ARM if msg.arm else ARM_DISARM, at_tick):
                self.mailbox_full += 1

    # -- firmware thread -----------------------------------------------------------
    def firmware_thread(self, k_last: int) -> None:
        period = self.cfg.controller_period_ticks
        self.exit_reason = run_firmware(
            lambda: board_run(self.b, k_last, self.realtime, period, self.run_state, **self.memory),
            lambda: int(self.ctr[PLANT_PID]), self.mb, f"board {self.b}", log, self.thread_cpu)  # fmt: skip

    # -- communication thread ----------------------------------------------------
    def publish_sample(self, pub_state, pub_health, sample) -> None:
        tick, q, v, tau = sample.tick, sample.q_rad, sample.v_rad_s, sample.tau_nm
        self.latency.note_sample(tick, sample.wall_ns)
        mode = MODE_NAMES[sample.mode]
        if mode == MODE_SAFE and self.first_safe is None:
            status = self.bank.status(self.b)  # re-arming takes a Health round trip: still this latch
            self.first_safe = (status.safe_tick, status.safe_reason)
        reason = REASON_NAMES[sample.reason] if mode == MODE_SAFE else ""
        pub_state.put(self.state_encoder.encode(self.seq, tick, q, v, tau, mode, reason, sample.law_seq))
        self.seq += 1
        if tick % HEALTH_EVERY_TICKS == 0:
            pub_health.put(encode(self.health()))

    def note_swaps(self) -> None:
        """The firmware's swaps: latency from a state sample to the law built from it being active here (one
        clock, one process), and the record of the laws applied."""
        for swap in self.mb.take_swaps():
            self.latency.note_swap(swap.state_tick, swap.wall_ns)
            self.applied_laws.note_swap(swap.seq, swap.state_tick, swap.tick)

    def ring_stale_ticks(self, last_tick: int) -> int:
        """How old the oldest peer board's state this board holds is, in ticks (the ring's delay when healthy); a
        floating robot's IMU part is imu_age_ticks, whose stamp is when its sample was measured."""
        return ring_stale_ticks(self.bank.mem.known_tick[self.b, : self.fw.n_boards], self.b, last_tick)

    def health(self) -> Health:
        status = self.bank.status(self.b)
        counters = {f"law_{k}": v for k, v in self.inbox_law.rejected.items()}
        counters.update({f"arm_{k}": v for k, v in self.inbox_arm.rejected.items()})
        counters.update({f"firmware_{k}": v for k, v in status.rejected.items()})
        counters.update({"laws_applied": status.laws_applied, "safe_latches": status.safe_latches,
                         "saturated": status.saturated_ticks,
                         "law_waits_given_up": int(self.mb.ctr[LAW_WAITS_GIVEN_UP]),
                         "samples_dropped": int(self.mb.ctr[SAMPLES_DROPPED]),
                         "laws_superseded": int(self.mb.ctr[LAWS_SUPERSEDED]), "mailbox_full": self.mailbox_full,
                         "laws_withheld": self.laws_withheld,
                         "swaps_dropped": int(self.mb.ctr[SWAPS_DROPPED])})  # fmt: skip
        counters["ring_stale_ticks"] = self.ring_stale_ticks(status.last_tick)
        if self.fw.imu:
            counters["imu_fallback_evaluations"] = status.imu_fallback_evaluations
            heard = int(self.bank.mem.known_tick[self.b, self.fw.imu_member])
            if heard >= 0:  # absent until the IMU's first sample reached this board
                counters["imu_age_ticks"] = max(status.last_tick - heard, 0)
        if self.latency.latency_us:
            recent = np.asarray(self.latency.latency_us[-LATENCY_WINDOW:])
            counters["latency_p50_us"], counters["latency_p99_us"] = (int(v) for v in np.percentile(recent, [50, 99]))
        return Health(sender=f"board{self.b}", seq=self.seq, tick=max(status.last_tick, 0), node=f"board{self.b}",
                      status=STATUS_SAFE if status.mode == MODE_SAFE else STATUS_OK, counters=counters, mode=status.mode,
                      safe_reason=status.safe_reason or None)  # fmt: skip

    def compile(self) -> None:
        """Load (or compile) the firmware loop and the communication thread's calls before ready: a call that
        runs no tick and changes nothing (the zygote also calls it, on throwaway memory, before it forks)."""
        board_run(self.b, -1, self.realtime, self.cfg.controller_period_ticks, self.run_state.copy(), **self.memory)
        self.mb.wait_samples(0)
        self.mb.take_sample()
        self.mb.take_swaps()
        self.health()

    def run(self) -> int:
        ctx, cfg, b = self.ctx, self.cfg, self.b
        self.compile()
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
            t_start = time.perf_counter()
            if ctx.wait_go():
                firmware = threading.Thread(target=self.firmware_thread, args=(k_last,), name=f"board{b}-firmware")
                firmware.start()
                # This thread is on the command path now: states feed the controller;
                set_thread_command_path(True)
                # and off the boards' core, so that it can run whenever a core is free.
                release_thread_pin()
                self.thread_cpu.communicate(lambda: self.communicate(pub_state, pub_health, firmware))
            self.run_s = time.perf_counter() - t_start
            ctx.write_result(self.result())
            for sub in subs:
                sub.undeclare()
            token.undeclare()
        for region in (self.inl, self.plant, self.out):
            region.close()
        return 0

    def communicate(self, pub_state, pub_health, firmware: threading.Thread) -> None:
        while True:
            self.mb.wait_samples(SAMPLE_WAIT_MS)
            # Read before draining: once the firmware thread has exited, the drain below sees all it wrote
            # (a swap logged on the last tick with no sample after it included).
            exited = bool(atomic_load(self.mb.ctr, HOT_EXITED))
            self.drain(pub_state, pub_health)
            if self.ctx.stop_event.is_set():
                self.mb.halt()
            if exited:
                firmware.join()
                return

    def drain(self, pub_state, pub_health) -> None:
        """Publish every sample the firmware thread left, and note every swap it logged."""
        while (sample := self.mb.take_sample()) is not None:
            self.publish_sample(pub_state, pub_health, sample)
        self.note_swaps()

    def result(self) -> dict:
        status = self.bank.status(self.b)
        lat = np.asarray(self.latency.latency_us)
        return {
            "board_id": self.b,
            "law_transit_us_p50": float(np.median(self.law_transit_us)) if self.law_transit_us else None,
            "run_s": getattr(self, "run_s", None),
            **self.thread_cpu.fields(),
            "exit_reason": self.exit_reason,
            "mode": status.mode,
            "safe_reason": status.safe_reason,
            "safe_tick": status.safe_tick,
            "first_safe_tick": self.first_safe[0] if self.first_safe else None,
            "first_safe_reason": self.first_safe[1] if self.first_safe else None,
            "laws_applied": status.laws_applied,
            "laws_withheld": self.laws_withheld,
            "last_tick": status.last_tick,
            "health": dict(self.health().counters),
            "inbox_law_rejected": self.inbox_law.rejected,
            "inbox_arm_rejected": self.inbox_arm.rejected,
            "latency_us": lat.tolist()[-20000:],
            "applied_laws": self.applied_laws.to_json(),
        }


def main(ctx: NodeContext) -> int:
    node = BoardNode(ctx)
    ctx.install_signal_handlers()
    return node.run()
