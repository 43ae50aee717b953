"""A ring member's firmware thread (a board's, the IMU's): its compiled loop called until the run ends for it."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from typing import TypeVar

from vhfi.nodes.dataplane.atomics import WAIT_OK, WAIT_STOP, publish
from vhfi.nodes.dataplane.loops import RUN_HALTED
from vhfi.nodes.dataplane.mailbox import HOT_EXITED
from vhfi.nodes.plant_node import pid_alive

T = TypeVar("T")


def with_thread_cpu_s(work: Callable[[], T]) -> tuple[T, float]:
    """work()'s result, and the CPU [s] the calling thread spent in it: a ring member reports its firmware
    thread's and its communication thread's apart, so that the fleet's CPU splits into the 40 kHz loops and
    the command path (the fleet summary's cpu_split_s)."""
    cpu0_s = time.thread_time()
    result = work()
    return result, time.thread_time() - cpu0_s


def run_firmware(run_once: Callable[[], int], plant_pid: Callable[[], int], mailbox, who: str,
                 log: logging.Logger, more_reasons: Mapping[int, str] | None = None) -> str:  # fmt: skip
    """Call run_once (the compiled loop, resuming where it returned) until the run is over for this member; why
    it ended. A silent plant that is still alive is only slow: the loop is called again. Whatever happens, the
    mailbox hears HOT_EXITED last, so that the communication thread drains and stops."""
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
        publish(mailbox.ctr, mailbox.sleepers, HOT_EXITED, 1)
