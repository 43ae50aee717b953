"""A ring member's firmware thread (a board's, the IMU's): its compiled loop called until the run ends for it."""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping

from vhfi.nodes.dataplane.atomics import WAIT_OK, WAIT_STOP, publish
from vhfi.nodes.dataplane.loops import RUN_HALTED
from vhfi.nodes.dataplane.mailbox import HOT_EXITED
from vhfi.nodes.plant_node import pid_alive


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
