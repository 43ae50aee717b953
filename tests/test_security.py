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

from vhfi.nodes.cli.deploy import endpoint_address
from vhfi.nodes.cli.doctor import check_reachable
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


def _on_loopback(host: str, tls_port: int, local_port: int, zenoh_config: bool = True):
    """The shipped three-host fleet file with `host`'s router moved onto loopback."""
    spec = load_fleet(REPO / "deploy" / "bolt-three-hosts.toml")
    h = dataclasses.replace(spec.hosts[host], zenoh_listen=f"tls/127.0.0.1:{tls_port}", zenoh_connect=(),
                            local_listen=f"tcp/127.0.0.1:{local_port}",
                            zenoh_config=spec.hosts[host].zenoh_config if zenoh_config else None)  # fmt: skip
    return dataclasses.replace(spec, hosts=MappingProxyType({**spec.hosts, host: h}))


class LoopbackRouter:
    """A host's router as its launcher opens it, on loopback, with one of its local nodes subscribed to all."""

    def __init__(self, d: pathlib.Path, host: str, zenoh_config: bool = True):
        self.tls_port, local_port = free_port(), free_port()
        self.tls = f"tls/127.0.0.1:{self.tls_port}"
        self.spec = _on_loopback(host, self.tls_port, local_port, zenoh_config)
        self.sessions = [zenoh.open(host_config(self.spec, host, "router", d,
                                                listen=[self.tls, f"tcp/127.0.0.1:{local_port}"]))]  # fmt: skip
        self.seen: list[tuple[str, bytes]] = []
        self.local = zenoh.open(zenoh.Config.from_json5(json.dumps({
            "mode": "peer", "scouting": {"multicast": {"enabled": False}},
            "connect": {"endpoints": [f"tcp/127.0.0.1:{local_port}"]}, "listen": {"endpoints": ["tcp/127.0.0.1:0"]}})))
        self.sessions.append(self.local)
        self.local.declare_subscriber("vhfi/bolt/**", lambda s: self.seen.append((str(s.key_expr), s.payload.to_bytes())))

    def client(self, files: certs.HostFiles | None, ca: pathlib.Path, endpoint: str | None = None,
               conf: zenoh.Config | None = None) -> zenoh.Session:  # fmt: skip
        session = zenoh.open(conf) if conf is not None else _client(endpoint or self.tls, files, ca)
        self.sessions.append(session)
        return session

    def everyone_puts(self, d: pathlib.Path, host: str, local_key: str, local_payload: bytes,
                      expected: set[tuple[str, bytes]], laptop_expected: set[tuple[str, bytes]] = frozenset()
                      ) -> list[tuple[str, bytes]]:  # fmt: skip
        """`host` and the laptop put ALL_KEYS (payload: their name), a local node puts one key, round after
        round until the local node has received `expected` and the laptop `laptop_expected` (the routes that
        must work: the negative checks mean something only then); returns what the
        laptop received. The laptop puts first in every round. A session also hears its own puts, hence
        the payloads."""
        peer = self.client(certs.HostFiles.in_dir(d, host), d / host / "ca.pem")
        laptop = self.client(certs.HostFiles.in_dir(d, "laptop"), d / "laptop" / "ca.pem")
        laptop_got: list[tuple[str, bytes]] = []
        laptop.declare_subscriber("vhfi/bolt/**", lambda s: laptop_got.append((str(s.key_expr), s.payload.to_bytes())))
        put_all(lambda: [laptop.put(k, b"laptop") for k in ALL_KEYS] + [peer.put(k, host.encode()) for k in ALL_KEYS]
                + [self.local.put(local_key, local_payload)],
                lambda: expected <= set(self.seen) and laptop_expected <= set(laptop_got))  # fmt: skip
        return laptop_got

    def close(self) -> None:
        for s in reversed(self.sessions):
            s.close()


def put_all(put_round, done, rounds: int = 100, wait_s: float = 0.05) -> None:
    """Put a round of messages until done() (what must arrive has); fail after `rounds` rounds."""
    for _ in range(rounds):
        put_round()
        time.sleep(wait_s)
        if done():
            return
    raise AssertionError(f"the expected messages never arrived in {rounds} rounds")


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
ALL_KEYS = (*COMMAND_KEYS, STATE_KEY, LIN_KEY)


def test_the_robot_routers_access_control(cert_dir):
    """robot.json5 on a real router: the Pi may command, nobody else may; only the robot publishes state."""
    d, evil = cert_dir
    router = LoopbackRouter(d, "robot")
    try:
        laptop_got = router.everyone_puts(d, "pi", STATE_KEY, b"robot", {(k, b"pi") for k in (*COMMAND_KEYS, LIN_KEY)},
                                          laptop_expected={(STATE_KEY, b"robot")})  # fmt: skip

        # Strangers never get a session: a certificate from another CA (even one claiming "pi"), no
        # certificate at all, and plain TCP on the TLS port. Each trusts the fleet's real (public) CA.
        forged = certs.HostFiles(ca_cert=d / "pi" / "ca.pem", cert=evil / "pi" / "pi.pem", key=evil / "pi" / "pi.key")
        for files, endpoint in ((forged, router.tls), (None, router.tls), (None, f"tcp/127.0.0.1:{router.tls_port}")):
            with pytest.raises(zenoh.ZError):
                router.client(files, d / "pi" / "ca.pem", endpoint)
        # `vhfi doctor` tells the two apart: the far end accepts the Pi's certificate, not the forged one.
        assert check_reachable(router.tls, certs.HostFiles.in_dir(d, "pi")).ok
        refused = check_reachable(router.tls, forged)
        assert not refused.ok and "does not accept" in refused.detail, refused
    finally:
        router.close()
    by_sender = set(router.seen)
    assert {(k, b"pi") for k in (*COMMAND_KEYS, LIN_KEY)} <= by_sender  # the Pi commands and reports
    assert (STATE_KEY, b"pi") not in by_sender  # but cannot pose as the robot
    assert not [kv for kv in router.seen if kv[1] == b"laptop"]  # the laptop put nothing anywhere
    assert (STATE_KEY, b"robot") in laptop_got  # and reads what the robot publishes


def test_the_pi_routers_access_control(cert_dir):
    """pi.json5: the robot host may publish board state to the Pi, and never command; the laptop gets nothing."""
    d, _ = cert_dir
    router = LoopbackRouter(d, "pi")
    try:
        # The route that works here: the robot's state reaches the Pi's nodes.
        laptop_got = router.everyone_puts(d, "robot", LIN_KEY, b"pi", {(STATE_KEY, b"robot")})
    finally:
        router.close()
    assert {k for k, v in router.seen if v == b"robot"} == {STATE_KEY}  # state in, no commands, no linearization
    assert not [kv for kv in router.seen if kv[1] == b"laptop"]
    assert not [kv for kv in laptop_got if kv[1] != b"laptop"]  # the Pi serves no laptop at all


def test_the_laptops_own_config_sends_nothing_but_interest(cert_dir):
    """laptop.json5 on the laptop's session, against a router without access control."""
    d, _ = cert_dir
    router = LoopbackRouter(d, "robot", zenoh_config=False)
    try:
        spec = load_fleet(REPO / "deploy" / "bolt-three-hosts.toml")
        laptop_spec = dataclasses.replace(spec, hosts=MappingProxyType({**spec.hosts, "laptop": dataclasses.replace(
            spec.hosts["laptop"], zenoh_connect=(router.tls,))}))  # fmt: skip
        laptop = router.client(None, d, conf=host_config(laptop_spec, "laptop", "client", d))
        got: list[tuple[str, bytes]] = []
        laptop.declare_subscriber("vhfi/bolt/**", lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
        # The laptop puts first in every round; its subscription working shows the route is up.
        put_all(lambda: [laptop.put(k, b"laptop") for k in ALL_KEYS] + [router.local.put(STATE_KEY, b"robot")],
                lambda: (STATE_KEY, b"robot") in got)  # fmt: skip
    finally:
        router.close()
    assert not [kv for kv in router.seen if kv[1] == b"laptop"]
    assert (STATE_KEY, b"robot") in got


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
