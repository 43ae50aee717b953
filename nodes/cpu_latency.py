"""Keep the CPUs out of deep idle while a node runs: the kernel's PM QoS request.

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

log = logging.getLogger("vhfi.cpu_latency")

PM_QOS_DEVICE = "/dev/cpu_dma_latency"
ENV = "VHFI_CPU_LATENCY_US"  # "off", or the longest wake-up latency to allow [µs]; default 0


def requested_latency_us() -> int | None:
    """The wake-up latency this process should ask for, from VHFI_CPU_LATENCY_US; None for off."""
    raw = os.environ.get(ENV, "0").strip()
    if raw == "off":
        return None
    try:
        value = int(raw)
    except ValueError:
        raise ValueError(f"{ENV}={raw!r}: expected 'off' or a whole number of microseconds >= 0") from None
    if value < 0:
        raise ValueError(f"{ENV}={raw!r}: expected 'off' or a whole number of microseconds >= 0")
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
