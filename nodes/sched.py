"""Where and how urgently a node's threads run: cores, priority, and the CPUs' wake-up latency.

Pinning and priority place the command path ahead of the 40 kHz loops
(set_thread_command_path, pin_by_kind). The PM QoS request keeps the CPUs out
of deep idle while a node runs (hold_cpu_latency).

Waking a halted core is slow, and on a virtual machine the host may have run
something else on it meanwhile: measured on the 2-core development VM, the
controller's `evaluate` costs 28 µs of CPU when called back to back and about
200 µs when called every 2 ms, the core halting in between. Holding
/dev/cpu_dma_latency at 0 µs (as cyclictest does) keeps idle cores polling
instead; the same call then costs about 50 µs. The request lasts exactly as
long as the file stays open, so it ends with the process, however it ends.
"""

from __future__ import annotations

import logging
import os
import struct

from vhfi.schema.errors import ConfigError

log = logging.getLogger("vhfi.sched")

PM_QOS_DEVICE = "/dev/cpu_dma_latency"
ENV = "VHFI_CPU_LATENCY_US"  # "off", or the longest wake-up latency to allow [µs]; default 0
LATENCY_EXPECTED = "'off' or a whole number of microseconds >= 0"


def requested_latency_us() -> int | None:
    """The wake-up latency this process should ask for, from VHFI_CPU_LATENCY_US; None for off."""
    raw = os.environ.get(ENV, "0").strip()
    if raw == "off":
        return None
    try:
        value = int(raw)
    except ValueError:
        raise ConfigError(field=ENV, value=raw, expected=LATENCY_EXPECTED) from None
    if value < 0:
        raise ConfigError(field=ENV, value=raw, expected=LATENCY_EXPECTED)
    return value


def hold_cpu_latency(latency_us: int | None) -> int | None:
    """Open the PM QoS request; returns its fd (keep it open), or None if off or not permitted."""
    if latency_us is None:
        return None
    try:
        fd = os.open(PM_QOS_DEVICE, os.O_WRONLY)
    except OSError as exc:  # not root, or no such device (containers, macOS)
        log.info("cpu wake-up latency left to the kernel (%s: %s)", PM_QOS_DEVICE, exc.strerror)
        return None
    os.write(fd, struct.pack("=i", latency_us))
    return fd


COMMAND_PATH_NICE = -10


COMMAND_PATH_RT_PRIORITY = 10


def set_thread_command_path(enable: bool = True) -> str:
    """Put the calling thread (and the threads it starts later) on the command path's priority.

    The command path (controller, linearizer, and the Zenoh threads that carry
    states and laws) runs in short bursts and must not wait behind the four
    40 kHz loops that keep both cores busy. SCHED_FIFO when permitted (root or
    CAP_SYS_NICE; the kernel's RT throttling still bounds it), else a lower
    nice value, else nothing. Returns what was applied.
    """
    if os.environ.get("VHFI_PRIORITY", "1") != "1":
        return "default"
    if not enable:
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except (PermissionError, OSError):
            pass
        set_thread_nice(0)
        return "default"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(COMMAND_PATH_RT_PRIORITY))
        return "fifo"
    except (PermissionError, OSError, AttributeError):
        return "nice" if set_thread_nice(COMMAND_PATH_NICE) else "default"


def set_thread_nice(nice: int) -> bool:
    """Set the calling thread's nice value (Linux: nice is per thread; new threads inherit it).

    The command path (controller, linearizer, and the Zenoh threads that carry
    laws into a board) runs in short bursts and must not wait behind the four
    40 kHz loops that keep both cores busy: it runs at COMMAND_PATH_NICE, and
    the 40 kHz loops at the default. Needs CAP_SYS_NICE; without it nothing
    changes and the fleet is only slower.
    """
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
        return True
    except (PermissionError, OSError):
        return False


def pin_by_kind(kind: str) -> set[int] | None:
    """Place the node on cores: the plant alone on one, the boards together on another.

    Four 40 kHz loops hand the tick around 40 000 times a second. Boards that
    share one core hand it over with a cheap sched_yield; spread over both,
    each hand-off is a cross-core wake-up. The short command-path bursts go
    with the plant, which yields while it waits for the boards.
    """
    global _cpus_before_pin
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return None
    _cpus_before_pin = set(cpus)
    target = {cpus[-1]} if kind in ("board", "imu") else {cpus[0]}  # the IMU is a ring member as the boards are
    os.sched_setaffinity(0, target)
    return target


_cpus_before_pin: set[int] | None = None


def release_thread_pin() -> None:
    """Let the calling thread run on every core the process had before pin_by_kind (Linux: per thread)."""
    if _cpus_before_pin is not None:
        os.sched_setaffinity(0, _cpus_before_pin)
