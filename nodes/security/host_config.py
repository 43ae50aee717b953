"""One host's Zenoh config: its json5 file (access control), its endpoints, and its TLS identity.

Inside a host, nodes are peers on loopback and trust each other. Between hosts, only the launchers'
routers talk, over TLS with mutual authentication; each router's access control (in the host's json5)
decides what the other hosts may put, declare and receive. The certificates' common names are the
host labels, and the access control matches on them.
"""

from __future__ import annotations

import json
import os
import pathlib

import zenoh

from vhfi.nodes.transport.config import make_config
from vhfi.nodes.security.certs import CertError, HostFiles

CERTS_ENV = "VHFI_CERTS"


def certs_dir_for(spec, override: str | None = None) -> pathlib.Path | None:
    """--certs, else VHFI_CERTS, else the fleet file's [fleet] certs."""
    chosen = override or os.environ.get(CERTS_ENV)
    if chosen:
        return pathlib.Path(chosen).resolve()
    return spec.certs


def insert_tls(conf: zenoh.Config, files: HostFiles) -> None:
    """This host's identity on both ends of its TLS links, and the fleet CA as the only one trusted."""
    files.check_present()
    tls = {
        "root_ca_certificate": str(files.ca_cert),
        "listen_private_key": str(files.key),
        "listen_certificate": str(files.cert),
        "connect_private_key": str(files.key),
        "connect_certificate": str(files.cert),
        "enable_mtls": True,  # a listener refuses a client without a certificate from the fleet CA
        "verify_name_on_connect": True,  # the host connected to must be the address its certificate names
        "close_link_on_expiration": True,
    }
    for key, value in tls.items():
        conf.insert_json5(f"transport/link/tls/{key}", json.dumps(value))


def host_tls_files(spec, host: str, certs_dir: pathlib.Path | None) -> HostFiles | None:
    """The host's TLS files, checked present; None when its links use no TLS."""
    if not spec.hosts[host].uses_tls:
        return None
    if certs_dir is None:
        raise CertError(f"{spec.source}: [hosts.{host}] uses tls/ endpoints but no certificates are set: pass "
                        f"--certs DIR, set {CERTS_ENV}, or set [fleet] certs (make them with "
                        f"`vhfi deploy certs {spec.source} --out DIR`)")  # fmt: skip
    files = HostFiles.in_dir(certs_dir, host)
    files.check_present()
    return files


def host_config(spec, host: str, mode: str, certs_dir: pathlib.Path | None,
                listen: list[str] | None = None) -> zenoh.Config:  # fmt: skip
    """The config of host `host`'s router (mode "router") or watcher (mode "client"), from the fleet file."""
    h = spec.hosts[host]
    conf = make_config(mode, connect=list(h.zenoh_connect) or None, listen=listen,
                       config_file=str(h.zenoh_config) if h.zenoh_config else None)  # fmt: skip
    files = host_tls_files(spec, host, certs_dir)
    if files is not None:
        insert_tls(conf, files)
    return conf
