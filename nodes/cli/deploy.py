"""`vhfi deploy certs FLEETFILE --out DIR`: the fleet's CA and one certificate per host label."""

from __future__ import annotations

import pathlib
import re

from rich.console import Console

from vhfi.nodes.fleet.spec import FleetSpecError, load_fleet
from vhfi.nodes.security import certs

_HOST_OF = re.compile(r"^[a-z]+/(?:\[(?P<v6>[^\]]+)\]|(?P<host>[^:/]+)):\d+")


def endpoint_address(endpoint: str) -> str | None:
    """tls/10.0.0.2:7447 -> 10.0.0.2 (None for wildcard or unparsable)."""
    m = _HOST_OF.match(endpoint)
    if not m:
        return None
    addr = m.group("v6") or m.group("host")
    return None if addr in ("0.0.0.0", "::") else addr


def endpoint_port(endpoint: str) -> int | None:
    """tls/10.0.0.2:7447 -> 7447 (None if unparsable)."""
    m = _HOST_OF.match(endpoint)
    return int(m.group(0).rsplit(":", 1)[1]) if m else None


def cmd_deploy(args) -> int:
    spec = load_fleet(args.fleet_file)
    if not spec.hosts:
        raise FleetSpecError(spec.source, "no [hosts.<label>] tables; certificates are per host")
    extra: dict[str, list[str]] = {}
    for item in args.san:
        label, sep, addr = item.partition("=")
        if not sep or label not in spec.hosts or not addr:
            raise FleetSpecError(f"--san {item!r}", f"expected LABEL=ADDR with LABEL one of {sorted(spec.hosts)}")
        extra.setdefault(label, []).append(addr)
    out = pathlib.Path(args.out)
    if (out / certs.CA_KEY).exists() and not args.force:
        ca_cert, ca_key = certs.load_ca(out)  # sign the hosts again with the CA already deployed
    else:
        ca_cert, ca_key = certs.make_ca(out, valid_days=args.days)
    console = Console()
    for label, host in spec.hosts.items():
        addresses = [a for a in (endpoint_address(ep) for ep in (host.zenoh_listen or "",)) if a]
        files = certs.make_host_cert(out, label, addresses + extra.get(label, []), ca_cert, ca_key, args.days)
        console.print(f"{label}: {files.cert} (names: {', '.join([label, *addresses, *extra.get(label, [])])})")
    console.print(f"CA: {out / certs.CA_CERT}; its key {out / certs.CA_KEY} signs new hosts: keep it off the "
                  "robot network. Copy each host's folder to that host.")  # fmt: skip
    return 0
