"""A floating robot's IMU as a process: the ring's last member, as the master board's IMU is on Solo-12.

Two threads, as a board has (nodes/board_node.py):
- the firmware thread runs the compiled 40 kHz loop (dataplane/imu_loop.py): it measures the plant's IMU site
  from shared memory, runs the attitude filter, takes its samples onto the ring, and forwards θ and ω to
  board 0 along the ring links;
- the communication thread publishes what the member holds every 1 ms (ImuState, for the controller and the
  monitor) and its counters (Health, 10 Hz).

It takes no commands: nothing on the wire reaches its firmware, so a bad sample can only come from the IMU
itself, and the member's checks (boards/tick.py, imu_tick) count and refuse it there.
"""

from __future__ import annotations

import logging
import os
import threading
import time

from vhfi.boards.bank import UNIT_QUAT, BoardBank
from vhfi.dynamics.errors import ConfigError
from vhfi.schema import Health, ImuState, encode, health_key, imu_state_key, liveliness_key
from vhfi.schema.keys import NODE_IMU
from vhfi.schema.modes import STATUS_OK

from vhfi.nodes.dataplane.atomics import atomic_load
from vhfi.nodes.dataplane.imu_loop import RUN_NOISE_EXHAUSTED, ImuLoopMemory, imu_run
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
from vhfi.nodes.dataplane.loops import new_run_state
from vhfi.nodes.dataplane.mailbox import HOT_EXITED, SAMPLES_DROPPED, Mailbox
from vhfi.nodes.dataplane.shm import ShmRegion
from vhfi.nodes.firmware_thread import ThreadCpu, run_firmware
from vhfi.nodes.transport.qos import HOUSEKEEPING, state_qos
from vhfi.nodes.context import NodeContext, first_seq
from vhfi.nodes.sched import release_thread_pin, set_thread_command_path

log = logging.getLogger("vhfi.imu")

SENDER = "imu"
HEALTH_EVERY_TICKS = 4000  # 10 Hz
SAMPLE_WAIT_MS = 20  # the communication thread looks at its stop flag at least this often


class ImuNode:
    def __init__(self, ctx: NodeContext):
        self.ctx = ctx
        self.cfg = ctx.run
        self.fw = fw = self.cfg.firmware_config()
        if not fw.imu:
            raise ConfigError(f"an imu node needs a floating robot; {self.cfg.robot_file.name} is on a stand and its "
                              "ring has no IMU member: remove the node from the fleet file")  # fmt: skip
        self.realtime = ctx.clock == "realtime"
        self.me = fw.imu_member
        self.bank = BoardBank(fw, local_ids=[])  # the ring's memory; the member's rows are imu_tick's
        self.out = ShmRegion(link_path(ctx.run_id, self.me), link_fields_of(fw), owner=True)
        self.out["sent"][:] = -1
        self.out["tick"][:] = -1
        stop = ctx.stop_event.is_set
        self.plant = ShmRegion.attach(plant_path(ctx.run_id), plant_fields_of(fw), stop=stop)
        self.inl = ShmRegion.attach(link_path(ctx.run_id, fw.predecessor(self.me)), link_fields_of(fw), stop=stop)
        self.ctr = self.plant["ctr"]
        self.ctr[pid_index(fw.n_members, self.me)] = os.getpid()
        self.mb = Mailbox(fw.n_state)
        self.run_state = new_run_state(0)
        self.seq = first_seq()
        self.published = 0
        self.exit_reason = "never started"
        self.thread_cpu = ThreadCpu()
        self.memory = dict(plant=PlantShm.of(self.plant), fw=self.bank.mem, inl=ring_link(self.inl),
                           outl=ring_link(self.out), mb=self.mb.memory)  # fmt: skip

    def compile(self) -> None:
        """Load (or compile) the loop and the communication thread's calls before ready: no tick runs."""
        imu_run(-1, self.realtime, self.run_state.copy(), imu=ImuLoopMemory.of_run(self.cfg, UNIT_QUAT),
                **self.memory)  # fmt: skip
        self.mb.wait_samples(0)
        self.mb.take_sample()
        self.health(0)

    # -- firmware thread -----------------------------------------------------------
    def firmware_thread(self, k_last: int, imu: ImuLoopMemory) -> None:
        noise_out = "the IMU's noise table ran out (a run longer than its last tick)"
        self.exit_reason = run_firmware(lambda: imu_run(k_last, self.realtime, self.run_state, imu=imu, **self.memory),
                                        lambda: int(self.ctr[PLANT_PID]), self.mb, "imu", log, self.thread_cpu,
                                        {RUN_NOISE_EXHAUSTED: noise_out})  # fmt: skip

    # -- communication thread ----------------------------------------------------
    def counters(self) -> dict[str, int]:
        """The member's samples taken and refused by reason, and the 1 kHz states the mailbox had no room for."""
        return {**self.bank.imu_counts(), "samples_dropped": int(self.mb.ctr[SAMPLES_DROPPED])}

    def health(self, tick: int) -> Health:
        return Health(sender=SENDER, seq=self.seq, tick=max(tick, 0), node=SENDER, status=STATUS_OK,
                      counters=self.counters())  # fmt: skip

    def communicate(self, pub_state, pub_health, firmware: threading.Thread) -> None:
        while True:
            self.mb.wait_samples(SAMPLE_WAIT_MS)
            exited = bool(atomic_load(self.mb.ctr, HOT_EXITED))  # read before draining: then the drain sees all
            while (sample := self.mb.take_sample()) is not None:
                theta, omega = sample.values[0:3], sample.values[3:6]
                pub_state.put(encode(ImuState(sender=SENDER, seq=self.seq, tick=sample.tick, theta_rad=theta,
                                              omega_rad_s=omega, stamp_tick=sample.law_seq)))  # fmt: skip
                self.seq += 1
                self.published += 1
                if sample.tick % HEALTH_EVERY_TICKS == 0:
                    pub_health.put(encode(self.health(sample.tick)))
            if self.ctx.stop_event.is_set():
                self.mb.halt()
            if exited:
                firmware.join()
                return

    def run(self) -> int:
        ctx, cfg = self.ctx, self.cfg
        self.compile()
        with ctx.open_session() as session:
            token = session.liveliness().declare_token(liveliness_key(ctx.robot, NODE_IMU, 0))
            pub_state = session.declare_publisher(imu_state_key(ctx.robot), **state_qos(ctx.clock))
            pub_health = session.declare_publisher(health_key(ctx.robot, NODE_IMU, 0), **HOUSEKEEPING)
            # The run's emulator and noise table before the go, so that a realtime run's first tick finds it ready.
            imu = ImuLoopMemory.of_run(cfg, UNIT_QUAT)
            ctx.mark_ready()
            t_start = time.perf_counter()
            if ctx.wait_go():
                # The plant wrote the reset's attitude before it declared ready: the filter starts there.
                imu.start_at(self.plant["base0_quat_wxyz"])
                firmware = threading.Thread(target=self.firmware_thread, args=(cfg.last_tick, imu), name="imu-firmware")
                firmware.start()
                set_thread_command_path(True)  # θ and ω feed the controller
                release_thread_pin()
                self.thread_cpu.communicate(lambda: self.communicate(pub_state, pub_health, firmware))
            self.run_s = time.perf_counter() - t_start
            ctx.write_result(self.result())
            token.undeclare()
        for region in (self.inl, self.plant, self.out):
            region.close()
        return 0

    def result(self) -> dict:
        return {"member": self.me, "exit_reason": self.exit_reason, "run_s": getattr(self, "run_s", None),
                "states_published": self.published, **self.counters(), **self.thread_cpu.fields()}  # fmt: skip


def main(ctx: NodeContext) -> int:
    node = ImuNode(ctx)
    ctx.install_signal_handlers()
    return node.run()
