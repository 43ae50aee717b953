"""`vhfi router --listen tcp/ADDR:PORT [--connect ...]`: a Zenoh router as a Python session.

There is no zenohd package on the registries this project installs from, and a router is what lets hosts
find each other without multicast: every node connects to it, and it gossips their addresses.
"""

from __future__ import annotations

import signal
import threading

import zenoh
from rich.console import Console

from vhfi.schema.errors import VhfiError

from .zenoh_config import make_config

console = Console(stderr=True)


class RouterError(VhfiError):
    """The router could not start; the message names the endpoint."""


def cmd_router(args) -> int:
    listen = args.listen or ["tcp/127.0.0.1:7447"]
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session = zenoh.open(make_config("router", listen=listen, connect=args.connect, config_file=args.config))
    except zenoh.ZError as exc:
        raise RouterError(f"cannot start a router listening on {', '.join(listen)}: {exc}") from None
    try:
        console.print(f"vhfi router: listening on {', '.join(listen)}; Ctrl-C stops it")
        stop.wait(args.duration)
    finally:
        session.close()
    return 0
