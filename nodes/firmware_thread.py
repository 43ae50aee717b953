"""A ring member's firmware thread (a board's, the IMU's): its compiled loop called until the run ends for it."""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Mapping

from vhfi.nodes.dataplane.atomics import WAIT_OK, WAIT_STOP, publish
from vhfi.nodes.dataplane.loops import RUN_HALTED
from vhfi.nodes.dataplane.mailbox import HOT_EXITED
from vhfi.nodes.plant_node import pid_alive


@dataclasses.dataclass
class ThreadCpu:
    """The CPU [s] a ring member's two threads spent over the run, reported apart so that the fleet's CPU splits
    into the 40 kHz loops and the command path (the fleet summary's cpu_split_s)."""

    firmware_s: float = 0.0  # the firmware thread's, written by run_firmware
    comm_s: float = 0.0  # the communication thread's, written by communicate

    def communicate(self, work: Callable[[], None]) -> None:
        """Run the communication thread's work and note its CPU."""
        cpu0_s = time.thread_time()
        work()
        self.comm_s = time.thread_time() - cpu0_s

    def fields(self) -> dict[str, float]:
        """The result's keys; the rest of the process's CPU is Zenoh's threads, law and arm callbacks included."""
        return {"firmware_thread_cpu_s": self.firmware_s, "comm_thread_cpu_s": self.comm_s}


def run_firmware(run_once: Callable[[], int], plant_pid: Callable[[], int], mailbox, who: str,
                 log: logging.Logger, cpu: ThreadCpu,
                 more_reasons: Mapping[int, str] | None = None) -> str:  # fmt: skip
    """Call run_once (the compiled loop, resuming where it returned) until the run is over for this member; why
    it ended. A silent plant that is still alive is only slow: the loop is called again. Whatever happens, the
    thread's CPU goes into cpu and the mailbox hears HOT_EXITED last, so that the communication thread drains
    and stops."""
    cpu0_s = time.thread_time()
    try:
        while True:
            status = run_once()
            if status == WAIT_OK:
                return "finished"
            if status == WAIT_STOP:
                return "plant stopped"
            if status == RUN_HALTED:
                return "stopped by signal"
            if more_reasons and status in more_reasons:
                log.error("%s: %s", who, more_reasons[status])
                return more_reasons[status]
            if not pid_alive(plant_pid()):
                log.error("%s: the plant process is gone; exiting", who)
                return "plant gone"
    except Exception as exc:  # noqa: BLE001 - reported in the result, and the comm thread must stop
        log.exception("%s: firmware thread failed", who)
        return f"firmware thread failed: {exc!r}"
    finally:
        cpu.firmware_s = time.thread_time() - cpu0_s
        publish(mailbox.ctr, mailbox.sleepers, HOT_EXITED, 1)
