"""`vhfi doctor FLEETFILE --host LABEL`: can this host reach the others, and do the fleet's keys flow?

Each check prints one line: ok, or what is wrong and what to do about it. Exit code 0 when every check
passed, 1 otherwise. The checks, in order: the certificates, the host's Zenoh config, TCP reachability
of every endpoint this host connects to, and (with a running fleet) which nodes' liveliness tokens and
which keys arrive within --wait seconds, seen with this host's own identity.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import pathlib
import socket
import ssl
import time

import zenoh
from rich.console import Console

from vhfi.schema import liveliness_key

from vhfi.nodes.cli.deploy import endpoint_address, endpoint_port
from vhfi.nodes.fleet.spec import FleetSpecError, load_fleet
from vhfi.nodes.security.certs import CA_KEY, CertError, HostFiles, inspect_host
from vhfi.nodes.security.host_config import certs_dir_for, host_config
from vhfi.nodes.transport.config import make_config

CONNECT_TIMEOUT_S = 2.0
POST_HANDSHAKE_WAIT_S = 0.5


@dataclasses.dataclass
class Check:
    name: str
    ok: bool
    detail: str


def check_certs(spec, host: str, certs_dir) -> list[Check]:
    h = spec.hosts[host]
    if not h.uses_tls:
        return [Check("tls", False, f"[hosts.{host}] uses no tls/ endpoints: its links to other hosts are plain "
                                    "TCP, unauthenticated; use tls/ endpoints (docs/security.md)")]  # fmt: skip
    if certs_dir is None:
        return [Check("certificates", False, "no certificates set: pass --certs DIR, set VHFI_CERTS or [fleet] certs")]
    files = HostFiles.in_dir(certs_dir, host)
    out = []
    ca_key = pathlib.Path(certs_dir) / CA_KEY
    if ca_key.exists():
        out.append(Check("CA key", False, f"{ca_key} is on this host: whoever reads it can make any host's "
                                          "certificate; keep it only where `vhfi deploy certs` runs"))  # fmt: skip
    try:
        rep = inspect_host(files)
    except CertError as exc:
        return out + [Check("certificates", False, str(exc))]
    out.append(Check("certificate name", rep.common_name == host,
                 f"common name {rep.common_name!r}" + ("" if rep.common_name == host else f", expected {host!r}: "
                                                        "the other hosts' access control matches on it")))  # fmt: skip
    out.append(Check("certificate chain", rep.signed_by_ca, "signed by the fleet CA" if rep.signed_by_ca else
                     f"{files.cert} is not signed by {files.ca_cert}: copy this host's folder again from the "
                     "machine that ran `vhfi deploy certs`"))  # fmt: skip
    out.append(Check("private key", rep.key_matches, "matches the certificate" if rep.key_matches else
                     f"{files.key} does not belong to {files.cert}"))  # fmt: skip
    days = (rep.not_after - datetime.datetime.now(datetime.timezone.utc)).days
    out.append(Check("certificate validity", days > 0, f"expires in {days} days ({rep.not_after:%Y-%m-%d})"
                     if days > 0 else f"expired on {rep.not_after:%Y-%m-%d}: run `vhfi deploy certs` again"))  # fmt: skip
    addr = endpoint_address(h.zenoh_listen or "")
    if addr is not None:
        named = addr in rep.sans
        out.append(Check("certificate address", named, f"names {addr}" if named else
                         f"does not name {addr} (it names {', '.join(rep.sans)}): the others will refuse this host; "
                         f"run `vhfi deploy certs` again after changing the address"))  # fmt: skip
    return out


def check_reachable(endpoint: str, files: HostFiles | None) -> Check:
    """TCP to the endpoint; for tls/ with this host's identity, the handshake too: the far end must show a
    certificate from the fleet CA that names the address, and accept ours."""
    addr, port = endpoint_address(endpoint), endpoint_port(endpoint)
    if addr is None or port is None:
        return Check(f"reach {endpoint}", False, "cannot read an address and port from this endpoint")
    try:
        with socket.create_connection((addr, port), timeout=CONNECT_TIMEOUT_S) as sock:
            if not endpoint.startswith("tls/") or files is None:
                return Check(f"reach {endpoint}", True, "TCP connection accepted")
            ctx = ssl.create_default_context(cafile=str(files.ca_cert))
            ctx.load_cert_chain(str(files.cert), str(files.key))
            with ctx.wrap_socket(sock, server_hostname=addr) as tls:
                peer = dict(x[0] for x in tls.getpeercert()["subject"]).get("commonName", "?")
                # In TLS 1.3 the far end judges our certificate after our side of the handshake is done: a
                # refusal arrives as an alert on the first read. A router that accepted us sends nothing
                # until we speak, so the read times out.
                tls.settimeout(POST_HANDSHAKE_WAIT_S)
                try:
                    data = tls.recv(1)
                except (TimeoutError, socket.timeout):
                    return Check(f"reach {endpoint}", True, f"mutual TLS done: the far end is {peer!r} and "
                                                            "accepted this host's certificate")  # fmt: skip
                if data:
                    return Check(f"reach {endpoint}", True, f"TLS done with {peer!r}; it spoke first")
                return Check(f"reach {endpoint}", False, f"{peer!r} closed the link after the handshake: it "
                                                         "does not accept this host's certificate")  # fmt: skip
    except ssl.SSLCertVerificationError as exc:
        return Check(f"reach {endpoint}", False, f"the far end's certificate is refused ({exc.verify_message}): "
                                                 "not from this fleet's CA, or not naming this address; a "
                                                 "TLS-intercepting proxy on the way looks like this too")  # fmt: skip
    except ssl.SSLError as exc:
        return Check(f"reach {endpoint}", False, f"TLS failed ({exc.reason or exc}): the far end does not accept "
                                                 "this host's certificate, or is no TLS listener")  # fmt: skip
    except socket.gaierror as exc:
        return Check(f"reach {endpoint}", False, f"cannot resolve {addr!r}: {exc.strerror or exc}")
    except ConnectionRefusedError:
        return Check(f"reach {endpoint}", False, "connection refused: the host answers but nothing listens there; "
                                                 "is its `vhfi fleet up ... --host` running?")  # fmt: skip
    except (TimeoutError, socket.timeout):
        return Check(f"reach {endpoint}", False, f"no answer within {CONNECT_TIMEOUT_S:g} s: wrong address, a "
                                                 "firewall, or the link is down")  # fmt: skip
    except OSError as exc:
        return Check(f"reach {endpoint}", False, f"{exc.strerror or exc}: no route to that address")


def _open_watch_session(spec, host: str, certs_dir) -> tuple[zenoh.Session | None, str]:
    """A host that runs nodes looks through its own router (what its nodes see), if its launcher runs;
    otherwise, and on a watching host, it joins the other hosts' routers with its own TLS identity."""
    h = spec.hosts[host]
    attempts: list[tuple[str, zenoh.Config]] = []
    errors: list[str] = []
    if spec.nodes_for_host(host) or not h.zenoh_connect:
        attempts.append((f"{h.local_listen} (this host's router)", make_config("client", connect=[h.local_listen])))
    if h.zenoh_connect:
        try:
            attempts.append((", ".join(h.zenoh_connect), host_config(spec, host, "client", certs_dir)))
        except CertError as exc:
            if not attempts:
                return None, str(exc)
            errors.append(str(exc))
    for where, conf in attempts:
        conf.insert_json5("connect/timeout_ms", str(int(CONNECT_TIMEOUT_S * 1000)))
        try:
            return zenoh.open(conf), where
        except zenoh.ZError as exc:
            errors.append(f"{where}: {exc}")
    return None, f"cannot open a Zenoh session as {host!r}: " + "; ".join(errors)


def check_keys(spec, host: str, certs_dir, wait_s: float) -> list[Check]:
    """Join the fleet as this host and see who is alive and which keys arrive."""
    session, where = _open_watch_session(spec, host, certs_dir)
    if session is None:
        return [Check("session", False, where)]
    keys: dict[str, int] = {}
    try:
        sub = session.declare_subscriber(f"vhfi/{spec.robot}/**", lambda s: keys.__setitem__(
            _family(str(s.key_expr)), keys.get(_family(str(s.key_expr)), 0) + 1))  # fmt: skip
        time.sleep(wait_s)
        alive = {str(r.ok.key_expr) for r in session.liveliness().get(f"vhfi/{spec.robot}/**", timeout=2.0)
                 if r.ok is not None}  # fmt: skip
        sub.undeclare()
    finally:
        session.close()
    out = [Check("session", True, f"joined the fleet as {host!r} through {where}")]
    hosts_up = sorted(k.split("/")[3] for k in alive if k.startswith(f"vhfi/{spec.robot}/fleet/"))
    expected_hosts = spec.hosts_of_nodes()
    missing_hosts = [x for x in expected_hosts if x not in hosts_up]
    out.append(Check("launchers", not missing_hosts, f"ready: {', '.join(hosts_up) or 'none'}" +
                     (f"; not ready: {', '.join(missing_hosts)}" if missing_hosts else "")))  # fmt: skip
    expected_nodes = {n.id: _node_token(spec, n) for n in spec.nodes if n.kind != "monitor"}
    missing = sorted(nid for nid, key in expected_nodes.items() if key not in alive)
    out.append(Check("nodes alive", not missing, "every node holds its liveliness token" if not missing else
                     f"no token from {', '.join(missing)} (not started, or its host's link is down)"))  # fmt: skip
    flowing = ", ".join(f"{k} {n / wait_s:.0f}/s" for k, n in sorted(keys.items()))
    out.append(Check("keys flow", bool(keys), flowing or f"nothing arrived in {wait_s:g} s"))
    return out


def _family(key: str) -> str:
    """vhfi/bolt/board/2/state -> board/*/state"""
    parts = key.split("/")
    return "/".join((parts[2], "*", *parts[4:])) if len(parts) >= 5 else key


def _node_token(spec, node) -> str:
    index = node.args.get("board_id", 0) if node.kind == "board" else 0
    return liveliness_key(spec.robot, node.kind, index)


def cmd_doctor(args) -> int:
    spec = load_fleet(args.fleet_file)
    if args.host not in spec.hosts:
        raise FleetSpecError(spec.source, f"--host {args.host!r} has no [hosts.<label>] table; hosts: "
                             f"{sorted(spec.hosts)}")  # fmt: skip
    certs_dir = certs_dir_for(spec, args.certs)
    h = spec.hosts[args.host]
    checks = check_certs(spec, args.host, certs_dir)
    if h.zenoh_config is not None:
        try:
            zenoh.Config.from_file(str(h.zenoh_config))
            checks.append(Check("zenoh config", True, str(h.zenoh_config)))
        except zenoh.ZError as exc:
            checks.append(Check("zenoh config", False, f"{h.zenoh_config}: {exc}"))
    files = HostFiles.in_dir(certs_dir, args.host) if certs_dir is not None and h.uses_tls else None
    if files is not None and not all(p.is_file() for p in (files.ca_cert, files.cert, files.key)):
        files = None
    checks += [check_reachable(ep, files) for ep in h.zenoh_connect]
    checks += check_keys(spec, args.host, certs_dir, args.wait)
    console = Console()
    for c in checks:
        console.print(f"[{'green' if c.ok else 'red'}]{'ok  ' if c.ok else 'FAIL'}[/] {c.name}: {c.detail}",
                      highlight=False)  # fmt: skip
    if args.json:
        with open(args.json, "w") as f:
            json.dump([dataclasses.asdict(c) for c in checks], f, indent=2)
    return 0 if all(c.ok for c in checks) else 1
