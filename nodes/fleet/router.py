"""The launcher's Zenoh router: its host's endpoint for the other hosts, a loopback one for its own nodes."""

from __future__ import annotations

import zenoh

from vhfi.nodes.fleet.errors import FleetRunError
from vhfi.nodes.fleet.spec import FleetSpec
from vhfi.nodes.sched import set_thread_command_path
from vhfi.nodes.security.host_config import certs_dir_for, host_config
from vhfi.nodes.transport.config import make_config


def router_listen(spec: FleetSpec, host: str | None) -> list[str]:
    """This launcher's router: its host's endpoint and a loopback one for its own nodes, else the fleet's."""
    if host in spec.hosts:
        h = spec.hosts[host]
        return [h.zenoh_listen, h.local_listen]
    return [spec.zenoh_listen]


def node_connect(spec: FleetSpec, host: str | None) -> str:
    """Where this launcher's nodes join its router: on loopback, so they never need the host's TLS identity."""
    return spec.hosts[host].local_listen if host in spec.hosts else spec.zenoh_listen


def start_router(spec: FleetSpec, host: str | None, certs: str | None) -> zenoh.Session:
    """Open the router; it relays command-path traffic, so its threads must not queue behind the 40 kHz loops."""
    set_thread_command_path(True)
    try:
        return open_router(spec, host, certs)
    finally:
        set_thread_command_path(False)


def open_router(spec: FleetSpec, host: str | None, certs: str | None) -> zenoh.Session:
    listen = router_listen(spec, host)
    try:
        if host in spec.hosts:
            conf = host_config(spec, host, "router", certs_dir_for(spec, certs), listen=listen)
        else:
            conf = make_config("router", listen=listen)
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        extra = ""
        if host in spec.hosts:
            h = spec.hosts[host]
            extra = f"; its zenoh_config {h.zenoh_config}" if h.zenoh_config else ""
            extra += f"; certificates from {certs_dir_for(spec, certs)}" if h.uses_tls else ""
        raise FleetRunError(f"cannot start the router of {host or 'this fleet'} on {', '.join(listen)} (the fleet "
                            f"file's zenoh_listen{extra}): {exc}") from None  # fmt: skip
