"""Certificates and the shipped access-control files, on loopback: who may put what on which key."""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import socket
import stat
import time
from types import MappingProxyType

import pytest
import zenoh

from vhfi.nodes.deploy_cmd import endpoint_address
from vhfi.nodes.fleet.spec import load_fleet
from vhfi.nodes.security import certs
from vhfi.nodes.security.host_config import host_config, insert_tls

REPO = pathlib.Path(__file__).resolve().parents[1]
ALL_HOSTS = ("robot", "pi", "laptop")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cert_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    ca, key = certs.make_ca(d)
    for h in ALL_HOSTS:
        certs.make_host_cert(d, h, ["127.0.0.1"], ca, key)
    # Someone else's CA, issuing a certificate that claims to be the Pi.
    evil = tmp_path_factory.mktemp("evil")
    eca, ekey = certs.make_ca(evil)
    certs.make_host_cert(evil, "pi", ["127.0.0.1"], eca, ekey)
    return d, evil


def test_host_certificates_name_their_host_and_chain_to_the_ca(cert_dir):
    d, evil = cert_dir
    for h in ALL_HOSTS:
        files = certs.HostFiles.in_dir(d, h)
        report = certs.inspect_host(files)
        assert report.common_name == h
        assert "127.0.0.1" in report.sans and h in report.sans
        assert report.signed_by_ca and report.key_matches
        assert stat.S_IMODE(os.stat(files.key).st_mode) == 0o600
    forged = certs.HostFiles(ca_cert=d / "pi" / "ca.pem", cert=evil / "pi" / "pi.pem", key=evil / "pi" / "pi.key")
    assert not certs.inspect_host(forged).signed_by_ca
    mixed = certs.HostFiles(ca_cert=d / "pi" / "ca.pem", cert=d / "pi" / "pi.pem", key=d / "laptop" / "laptop.key")
    assert not certs.inspect_host(mixed).key_matches


def test_missing_certificates_are_a_clear_error(tmp_path):
    with pytest.raises(certs.CertError, match="vhfi deploy certs"):
        certs.HostFiles.in_dir(tmp_path, "pi").check_present()


def test_endpoint_addresses_for_the_certificates():
    assert endpoint_address("tls/10.77.0.1:7447") == "10.77.0.1"
    assert endpoint_address("tls/[fd00::1]:7447") == "fd00::1"
    assert endpoint_address("tls/robot.lab:7447") == "robot.lab"
    assert endpoint_address("tls/0.0.0.0:7447") is None


def _robot_spec(tls_port: int, local_port: int):
    """The shipped three-host fleet file with the robot's router moved onto loopback."""
    spec = load_fleet(REPO / "deploy" / "bolt-three-hosts.toml")
    robot = dataclasses.replace(spec.hosts["robot"], zenoh_listen=f"tls/127.0.0.1:{tls_port}",
                                local_listen=f"tcp/127.0.0.1:{local_port}")  # fmt: skip
    return dataclasses.replace(spec, hosts=MappingProxyType({**spec.hosts, "robot": robot}))


def _client(endpoint: str, files: certs.HostFiles | None, ca: pathlib.Path) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("connect/timeout_ms", "2000")
    if files is not None:
        insert_tls(conf, files)
    else:
        conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca)))
    return zenoh.open(conf)


COMMAND_KEYS = ("vhfi/bolt/board/0/law", "vhfi/bolt/board/1/arm")
STATE_KEY = "vhfi/bolt/board/0/state"
LIN_KEY = "vhfi/bolt/controller/0/linearization"


def test_the_robot_routers_access_control(cert_dir):
    """robot.json5 on a real router: the Pi may command, nobody else may; only the robot publishes state."""
    d, evil = cert_dir
    tls_port, local_port = free_port(), free_port()
    spec = _robot_spec(tls_port, local_port)
    router = zenoh.open(host_config(spec, "robot", "router", d, listen=[f"tls/127.0.0.1:{tls_port}",
                                                                       f"tcp/127.0.0.1:{local_port}"]))  # fmt: skip
    seen: list[tuple[str, bytes]] = []
    local = zenoh.open(zenoh.Config.from_json5(json.dumps({
        "mode": "peer", "scouting": {"multicast": {"enabled": False}},
        "connect": {"endpoints": [f"tcp/127.0.0.1:{local_port}"]}, "listen": {"endpoints": ["tcp/127.0.0.1:0"]}})))
    sessions = [router, local]
    try:
        local.declare_subscriber("vhfi/bolt/**", lambda s: seen.append((str(s.key_expr), s.payload.to_bytes())))
        time.sleep(0.5)
        tls = f"tls/127.0.0.1:{tls_port}"
        pi = _client(tls, certs.HostFiles.in_dir(d, "pi"), d / "pi" / "ca.pem")
        laptop = _client(tls, certs.HostFiles.in_dir(d, "laptop"), d / "laptop" / "ca.pem")
        sessions += [pi, laptop]
        laptop_got: list[str] = []
        laptop.declare_subscriber("vhfi/bolt/**", lambda s: laptop_got.append(str(s.key_expr)))
        time.sleep(0.5)
        for key in (*COMMAND_KEYS, STATE_KEY, LIN_KEY):
            pi.put(key, b"pi")
            laptop.put(key, b"laptop")
        local.put(STATE_KEY, b"robot")
        time.sleep(1.0)

        # Strangers never get a session: a certificate from another CA (even one claiming "pi"), no
        # certificate at all, and plain TCP on the TLS port.
        forged = certs.HostFiles(ca_cert=d / "pi" / "ca.pem", cert=evil / "pi" / "pi.pem", key=evil / "pi" / "pi.key")
        for files, endpoint in ((forged, tls), (None, tls), (None, f"tcp/127.0.0.1:{tls_port}")):
            with pytest.raises(zenoh.ZError):
                sessions.append(_client(endpoint, files, d / "pi" / "ca.pem"))
    finally:
        for s in reversed(sessions):
            s.close()
    by_sender = {(k, v) for k, v in seen}
    assert {(k, b"pi") for k in (*COMMAND_KEYS, LIN_KEY)} <= by_sender  # the Pi commands and reports
    assert (STATE_KEY, b"pi") not in by_sender  # but cannot pose as the robot
    assert not [kv for kv in seen if kv[1] == b"laptop"]  # the laptop put nothing anywhere
    assert STATE_KEY in laptop_got  # and reads what the robot publishes


def _vhfi(*args: str, cwd=None):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "vhfi.nodes.cli", *args], capture_output=True, text=True,
                          timeout=120, cwd=cwd or REPO)  # fmt: skip


def test_deploy_certs_writes_one_folder_per_host_and_keeps_its_ca(tmp_path):
    fleet = str(REPO / "deploy" / "bolt-three-hosts.toml")
    out = tmp_path / "certs"
    res = _vhfi("deploy", "certs", fleet, "--out", str(out), "--san", "pi=pi.lab")
    assert res.returncode == 0, res.stderr
    for h in ALL_HOSTS:
        assert sorted(p.name for p in (out / h).iterdir()) == sorted(["ca.pem", f"{h}.pem", f"{h}.key"])
    assert "10.77.0.1" in certs.inspect_host(certs.HostFiles.in_dir(out, "robot")).sans
    assert "pi.lab" in certs.inspect_host(certs.HostFiles.in_dir(out, "pi")).sans
    ca_before = (out / "ca.pem").read_bytes()
    assert _vhfi("deploy", "certs", fleet, "--out", str(out)).returncode == 0
    assert (out / "ca.pem").read_bytes() == ca_before  # new host certificates, same CA: deployed hosts still trust
    bad = _vhfi("deploy", "certs", fleet, "--out", str(out), "--san", "robotx=1.2.3.4")
    assert bad.returncode == 2 and "expected LABEL=ADDR" in bad.stderr and "Traceback" not in bad.stderr


def test_doctor_says_what_is_missing(tmp_path):
    res = _vhfi("doctor", str(REPO / "deploy" / "bolt-three-hosts.toml"), "--host", "pi", "--certs",
                str(tmp_path / "none"), "--wait", "0.1", "--json", str(tmp_path / "d.json"))  # fmt: skip
    assert res.returncode == 1
    checks = {c["name"]: c for c in json.loads((tmp_path / "d.json").read_text())}
    assert not checks["certificates"]["ok"] and "vhfi deploy certs" in checks["certificates"]["detail"]
    assert not checks["session"]["ok"]


def test_fleet_up_without_certificates_is_one_clear_error(tmp_path):
    res = _vhfi("fleet", "up", str(REPO / "deploy" / "bolt-three-hosts.toml"), "--host", "pi", "--certs",
                str(tmp_path / "none"), "--run-dir", str(tmp_path / "run"))  # fmt: skip
    assert res.returncode == 2 and "missing TLS files" in res.stderr and "Traceback" not in res.stderr
    laptop = _vhfi("fleet", "up", str(REPO / "deploy" / "bolt-three-hosts.toml"), "--host", "laptop",
                   "--run-dir", str(tmp_path / "run"))  # fmt: skip
    assert laptop.returncode == 2 and "vhfi monitor --fleet" in laptop.stderr


def test_host_tables_are_validated(tmp_path):
    from vhfi.nodes.fleet.spec import FleetSpecError, loads_fleet

    base = (REPO / "deploy" / "bolt-three-hosts.toml").read_text()
    no_listen = base.replace('zenoh_listen = "tls/10.77.0.2:7447"\n', "")
    with pytest.raises(FleetSpecError, match=r"\[hosts.pi\]: missing field 'zenoh_listen'"):
        loads_fleet(no_listen, source=str(REPO / "deploy" / "f.toml"))
    with pytest.raises(FleetSpecError, match="does not exist"):
        loads_fleet(base, source=str(tmp_path / "f.toml"))  # zenoh/robot.json5 is not beside this file


def test_relay_rejects_a_bad_address():
    res = _vhfi("relay", "--listen", "nowhere", "--to", "127.0.0.1:1")
    assert res.returncode == 2 and "expected HOST:PORT" in res.stderr
