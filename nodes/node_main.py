"""Entry point of every fleet node process: `python -m vhfi.nodes.node_main --run-dir D --node ID`."""

from __future__ import annotations

import atexit
import importlib
import logging
import os
import sys

from vhfi.schema.errors import VhfiError

from vhfi.nodes.sched import hold_cpu_latency, requested_latency_us
from vhfi.nodes.context import NodeContext, setup_logging
from vhfi.nodes.sched import pin_by_kind

MODULES = {
    "plant": "vhfi.nodes.plant_node",
    "board": "vhfi.nodes.board_node",
    "imu": "vhfi.nodes.imu_node",
    "controller": "vhfi.nodes.controller_node",
    "linearizer": "vhfi.nodes.linearizer_node",
    "monitor": "vhfi.nodes.monitor_node",
}


def main(argv=None) -> int:
    ctx = NodeContext.from_argv(argv)
    setup_logging(ctx.node_id)
    # Zenoh's threads and ours share the GIL; the default 5 ms switch interval
    # would add milliseconds to every hand-over on the command path.
    sys.setswitchinterval(5e-4)
    if os.environ.get("VHFI_PIN", "1") == "1":
        pin_by_kind(ctx.kind)
    try:
        latency_fd = hold_cpu_latency(requested_latency_us())  # the request lasts while the fd is open
        if latency_fd is not None:
            atexit.register(os.close, latency_fd)
    except ValueError as exc:
        logging.error("%s", exc)
        return 2
    if ctx.kind not in MODULES:
        logging.error("unknown node kind %r; valid kinds: %s", ctx.kind, ", ".join(MODULES))
        return 2
    try:
        return importlib.import_module(MODULES[ctx.kind]).main(ctx)
    except VhfiError as exc:
        logging.error("%s", exc)
        return 2


if __name__ == "__main__":
    sys.exit(main())
