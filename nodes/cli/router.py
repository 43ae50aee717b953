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

from vhfi.nodes.transport.config import make_config

console = Console(stderr=True)


class RouterError(VhfiError):
    """The router could not start: `problem` says why, `listen` holds the endpoints it tried, if any."""

    def __init__(self, problem: str, *, listen: list[str] | tuple[str, ...] = ()) -> None:
        self.problem = problem
        self.listen = tuple(listen)
        super().__init__(problem)


def _host_router_config(args) -> tuple[zenoh.Config, list[str]]:
    """--fleet F --host H: the router that host's launcher would run (endpoints, access control, TLS)."""
    from vhfi.nodes.fleet.launcher import router_listen
    from vhfi.nodes.fleet.spec import FleetSpecError, load_fleet
    from vhfi.nodes.security.host_config import certs_dir_for, host_config

    if args.listen or args.connect or args.config:
        raise RouterError("--fleet takes the endpoints and the config from the fleet file; drop --listen, "
                          "--connect and --config")  # fmt: skip
    spec = load_fleet(args.fleet)
    if args.host not in spec.hosts or spec.hosts[args.host].zenoh_listen is None:
        runs = sorted(h for h, t in spec.hosts.items() if t.zenoh_listen)
        raise FleetSpecError(spec.source, f"--host {args.host!r} has no router; hosts with one: {runs}")
    listen = router_listen(spec, args.host)
    return host_config(spec, args.host, "router", certs_dir_for(spec, args.certs), listen=listen), listen


def cmd_router(args) -> int:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if args.fleet:
        conf, listen = _host_router_config(args)
    else:
        listen = args.listen or ["tcp/127.0.0.1:7447"]
        conf = make_config("router", listen=listen, connect=args.connect, config_file=args.config)
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        raise RouterError(f"cannot start a router listening on {', '.join(listen)}: {exc}", listen=listen) from None
    try:
        console.print(f"vhfi router: listening on {', '.join(listen)}; Ctrl-C stops it")
        stop.wait(args.duration)
    finally:
        session.close()
    return 0
