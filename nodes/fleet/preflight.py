"""What `vhfi fleet up` checks before it starts anything: the host label, the [run] table, the latency request,
and the protections of docs/security.md (warned about, not enforced)."""

from __future__ import annotations

from rich.console import Console

from vhfi.schema.errors import VhfiError

from vhfi.nodes.context import run_config_from_table
from vhfi.nodes.fleet.errors import FleetRunError
from vhfi.nodes.fleet.spec import FleetSpec, thaw
from vhfi.nodes.sched import requested_latency_us
from vhfi.nodes.security.certs import CA_KEY
from vhfi.nodes.security.host_config import certs_dir_for, host_tls_files

console = Console(stderr=True)


def preflight(spec: FleetSpec, host: str | None, certs: str | None, quiet: bool) -> None:
    """Raise FleetRunError for what would fail later on some node; warn about what runs unprotected."""
    where = str(spec.source)
    if spec.hosts and host is not None and host not in spec.hosts:
        raise FleetRunError(f"--host {host!r} has no [hosts.{host}] table; hosts: {sorted(spec.hosts)}", where=where)
    if host in spec.hosts and not spec.nodes_for_host(host):
        raise FleetRunError(f"host {host!r} runs no nodes; watch the fleet from it with "
                            f"`vhfi monitor --fleet {spec.source} --host {host}`", where=where)  # fmt: skip
    if host in spec.hosts:
        _warn(protection_warnings(spec, host), quiet)
        certs_dir = certs_dir_for(spec, certs)
        # The host's TLS files must be there (CertError otherwise), and the CA's key should not.
        if host_tls_files(spec, host, certs_dir) is not None and (certs_dir / CA_KEY).exists():
            _warn([f"the CA's private key {certs_dir / CA_KEY} is on this host; keep it only where "
                   "`vhfi deploy certs` runs"], quiet)  # fmt: skip
    try:
        requested_latency_us()  # every node reads it; a bad value fails here, before anything starts
        cfg = run_config_from_table(thaw(spec.run), spec.duration_s)  # and so does a bad [run] table
    except (ValueError, VhfiError) as exc:
        raise FleetRunError(str(exc), where=where) from None
    boards = sorted(n.args["board_id"] for n in spec.nodes if n.kind == "board")
    if len(boards) != cfg.board_map.n_boards:
        raise FleetRunError(f"the fleet has {len(boards)} board nodes, but robot {cfg.robot_file.name}'s board map has "
                            f"{cfg.board_map.n_boards} boards ({cfg.board_map.boards}); give one board node per "
                            "uOmodri, board_id 0 up", where=where)  # fmt: skip


def protection_warnings(spec: FleetSpec, host: str) -> list[str]:
    """What this host's share runs without: TLS, access control, a peer port on loopback only."""
    h = spec.hosts[host]
    warnings = []
    if not h.uses_tls:
        warnings.append(f"[hosts.{host}] links to the other hosts are plain TCP: anyone on the network can join "
                        "and command the boards; use tls/ endpoints and `vhfi deploy certs`")  # fmt: skip
    if h.zenoh_config is None:
        warnings.append(f"[hosts.{host}] has no zenoh_config: its router applies no access control")
    if not (h.peer_listen.startswith("tcp/127.") or h.peer_listen.startswith("tcp/[::1]")):
        warnings.append(f"[hosts.{host}] peer_listen {h.peer_listen} lets other machines link to this host's "
                        "nodes directly, past its router's access control")  # fmt: skip
    return warnings


def _warn(warnings: list[str], quiet: bool) -> None:
    for w in warnings:
        if not quiet:
            console.print(f"[yellow]warning: {w}")
