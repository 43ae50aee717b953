"""The fleet over two Linux network namespaces, robot and pi, joined by a veth pair: each host's share started
by its own `vhfi fleet up --host`, as on two machines."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time

import pytest

from .fleet_helpers import kill_leftovers, processes_mentioning

ROBOT_IP, PI_IP = "10.77.0.1", "10.77.0.2"

FLEET = """
[fleet]
name = "two-hosts"
robot = "bolt"
clock = "realtime"
duration_s = {duration}
health_timeout_s = 120.0

[run]
kp = 1000.0
mode = "interp"

[hosts.robot]
zenoh_listen = "tcp/{robot_ip}:7447"
peer_listen = "tcp/{robot_ip}:0"

[hosts.pi]
zenoh_listen = "tcp/{pi_ip}:7447"
zenoh_connect = ["tcp/{robot_ip}:7447"]
peer_listen = "tcp/{pi_ip}:0"

[[node]]
id = "plant"
kind = "plant"
host = "robot"
stop_order = 40
{boards}
[[node]]
id = "controller"
kind = "controller"
host = "pi"
stop_order = 20

[[node]]
id = "linearizer"
kind = "linearizer"
host = "pi"
stop_order = 10
"""

BOARD = """
[[node]]
id = "board{b}"
kind = "board"
host = "robot"
depends_on = ["plant"]
stop_order = 30
args = {{ board_id = {b} }}
"""


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True)


@pytest.fixture
def two_namespaces():
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("network namespaces need root and iproute2 (`ip`)")
    tag = f"{os.getpid() % 100000}"
    robot, pi = f"vhfi-r{tag}", f"vhfi-p{tag}"
    if _ip("netns", "add", robot).returncode != 0:
        pytest.skip("this machine does not permit network namespaces")
    try:
        _ip("netns", "add", pi)
        for cmd in (
            ("link", "add", f"vr{tag}", "type", "veth", "peer", "name", f"vp{tag}"),
            ("link", "set", f"vr{tag}", "netns", robot),
            ("link", "set", f"vp{tag}", "netns", pi),
            ("-n", robot, "addr", "add", f"{ROBOT_IP}/24", "dev", f"vr{tag}"),
            ("-n", pi, "addr", "add", f"{PI_IP}/24", "dev", f"vp{tag}"),
            ("-n", robot, "link", "set", f"vr{tag}", "up"),
            ("-n", pi, "link", "set", f"vp{tag}", "up"),
            ("-n", robot, "link", "set", "lo", "up"),
            ("-n", pi, "link", "set", "lo", "up"),
        ):
            res = _ip(*cmd)
            assert res.returncode == 0, (cmd, res.stderr)
        yield robot, pi
    finally:
        _ip("netns", "del", pi)
        _ip("netns", "del", robot)


def _run_two_hosts(two_namespaces, tmp_path, duration_s: float, during=None) -> dict:
    """Each host's share in its namespace; ``during(tag)`` runs while the fleet does. Returns the robot's summary."""
    robot_ns, pi_ns = two_namespaces
    fleet = tmp_path / "two-hosts.toml"
    fleet.write_text(FLEET.format(duration=duration_s, robot_ip=ROBOT_IP, pi_ip=PI_IP,
                                  boards="".join(BOARD.format(b=b) for b in range(3))))  # fmt: skip
    procs = {}
    try:
        for host, ns in (("robot", robot_ns), ("pi", pi_ns)):
            cmd = ["ip", "netns", "exec", ns, sys.executable, "-m", "vhfi.nodes.cli", "fleet", "up", str(fleet),
                   "--host", host, "--run-dir", str(tmp_path / host), "--json", str(tmp_path / f"{host}.json")]  # fmt: skip
            log = open(tmp_path / f"{host}.log", "w")
            procs[host] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        if during is not None:
            deadline = time.monotonic() + 180
            while not (tmp_path / "robot" / "go").exists() and time.monotonic() < deadline:
                time.sleep(0.1)
            during()
        for host, p in procs.items():
            p.wait(timeout=240)
            assert p.returncode == 0, (host, (tmp_path / f"{host}.log").read_text()[-3000:])
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, 9)
                p.wait()
        for host in ("robot", "pi"):
            kill_leftovers(tmp_path / host)
    time.sleep(0.2)
    assert not processes_mentioning(str(tmp_path)), "processes left behind"
    return json.loads((tmp_path / "robot.json").read_text())


def test_the_fleet_runs_across_two_namespaces_and_tracks(two_namespaces, tmp_path):
    robot = _run_two_hosts(two_namespaces, tmp_path, 4.0)
    assert robot["completed"], robot["events"]
    for b in range(3):
        board = robot["boards"][f"board{b}"]
        assert board["mode"] == "armed" and board["laws_applied"] > 100, board
    assert robot["latency_us"]["samples"] > 100
    controller = json.loads((tmp_path / "pi" / "results" / "controller.json").read_text())
    assert controller["evaluations"] > 100


def test_a_200_ms_cut_of_the_pi_link_latches_safe_then_the_linearizer_rearms(two_namespaces, tmp_path):
    _robot_ns, pi_ns = two_namespaces
    veth = next(line.split(":")[1].strip().split("@")[0] for line in _ip("-n", pi_ns, "-o", "link").stdout.splitlines()
                if ": vp" in line)  # fmt: skip

    def cut():
        time.sleep(2.5)  # armed and tracking
        assert _ip("-n", pi_ns, "link", "set", veth, "down").returncode == 0
        time.sleep(0.2)
        assert _ip("-n", pi_ns, "link", "set", veth, "up").returncode == 0

    robot = _run_two_hosts(two_namespaces, tmp_path, 8.0, during=cut)
    assert robot["completed"], "the plant and the robot host keep running through the cut"
    for b in range(3):
        board = robot["boards"][f"board{b}"]
        assert board["health"]["safe_latches"] >= 1, board  # the law watchdog fired during the cut
        assert board["mode"] == "armed", board  # and tracking resumed without a restart
    linearizer = json.loads((tmp_path / "pi" / "results" / "linearizer.json").read_text())
    assert linearizer["rearms"] >= 3, linearizer
