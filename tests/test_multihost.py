"""The fleet over Linux network namespaces, as on separate machines: robot (plant, boards), pi (controller,
linearizer) and laptop (monitor) on one bridged LAN, with TLS and access control between them, and an
intruder beside them. Each host's share is started by its own `vhfi fleet up --host` (or `vhfi monitor`)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from vhfi.nodes.fleet.tracking import tracking_summary
from vhfi.nodes.security import certs

from .fleet_helpers import OWN_CHILDREN, SUBREAPER, FleetRun, kill_leftovers, leftovers, reap_orphans, write_fleet
from .netns_agents import FORGED_SEQ, forged_messages

REPO = Path(__file__).resolve().parents[1]
IPS = {"robot": "10.77.0.1", "pi": "10.77.0.2", "laptop": "10.77.0.3", "intruder": "10.77.0.9"}
TICK_HZ = 40_000

FLEET = """
[fleet]
name = "three-hosts"
robot = "bolt"
clock = "realtime"
duration_s = {duration}
health_timeout_s = 150.0
certs = "{certs}"

[run]
kp = 1000.0
mode = "interp"

[hosts.robot]
zenoh_listen = "tls/{robot}:7447"
zenoh_config = "{repo}/deploy/zenoh/robot.json5"

[hosts.pi]
zenoh_listen = "tls/{pi}:7447"
zenoh_connect = ["tls/{robot}:{robot_port}"]
zenoh_config = "{repo}/deploy/zenoh/pi.json5"

[hosts.laptop]
zenoh_connect = ["tls/{robot}:7447"]
zenoh_config = "{repo}/deploy/zenoh/laptop.json5"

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
def lab():
    """Four host namespaces on a bridge that lives in a fifth: no traffic leaves them."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("network namespaces need root and iproute2 (`ip`)")
    tag = f"{os.getpid() % 100000}"
    lan = f"vhfi-lan{tag}"
    if _ip("netns", "add", lan).returncode != 0:
        pytest.skip("this machine does not permit network namespaces")
    names = {host: f"vhfi-{host[0]}{tag}" for host in IPS}
    try:
        cmds = [("-n", lan, "link", "add", "br0", "type", "bridge"), ("-n", lan, "link", "set", "br0", "up")]
        for host, ns in names.items():
            outer, inner = f"b{host[0]}{tag}", f"e{host[0]}{tag}"
            _ip("netns", "add", ns)
            cmds += [
                ("link", "add", outer, "type", "veth", "peer", "name", inner),
                ("link", "set", outer, "netns", lan),
                ("link", "set", inner, "netns", ns),
                ("-n", lan, "link", "set", outer, "master", "br0"),
                ("-n", lan, "link", "set", outer, "up"),
                ("-n", ns, "addr", "add", f"{IPS[host]}/24", "dev", inner),
                ("-n", ns, "link", "set", inner, "up"),
                ("-n", ns, "link", "set", "lo", "up"),
            ]
        for cmd in cmds:
            res = _ip(*cmd)
            assert res.returncode == 0, (cmd, res.stderr)
        yield {**names, "tag": tag}
    finally:
        for ns in (*names.values(), lan):
            _ip("netns", "del", ns)


@pytest.fixture(scope="module")
def cert_dirs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    ca, key = certs.make_ca(d)
    for host in ("robot", "pi", "laptop"):
        certs.make_host_cert(d, host, [IPS[host]], ca, key)
    (d / certs.CA_KEY).unlink()  # as deployed: the CA's key stays where the certificates were made
    forged = tmp_path_factory.mktemp("forged")
    fca, fkey = certs.make_ca(forged)
    certs.make_host_cert(forged, "pi", [IPS["pi"]], fca, fkey)  # another CA's "pi"
    return d, forged


def _in_ns(ns: str, *args: str) -> list[str]:
    return ["ip", "netns", "exec", ns, sys.executable, *args]


class Hosts:
    """The processes of one multi-host run, all reaped however the test ends. While it lives this test
    process is a child subreaper, so a node that a launcher left behind becomes our child (see leftovers)."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.procs: dict[str, subprocess.Popen] = {}
        SUBREAPER.acquire()

    def start(self, name: str, cmd: list[str]) -> None:
        with open(self.tmp / f"{name}.log", "w") as log:  # the child keeps its own copy of the descriptor
            self.procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                                                cwd=REPO)  # fmt: skip
        OWN_CHILDREN.add(self.procs[name].pid)

    def wait(self, name: str, timeout_s: float = 600) -> int:  # a safety net, not a measurement
        p = self.procs[name]
        p.wait(timeout=timeout_s)
        return p.returncode

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text()[-3000:]

    def leftovers(self) -> list:
        """What the exited processes left, live or zombie: call once every one has exited by itself."""
        assert all(p.poll() is not None for p in self.procs.values()), {n: p.poll() for n, p in self.procs.items()}
        return leftovers(self.tmp, sessions={p.pid for p in self.procs.values()})

    def reap(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                os.killpg(p.pid, 9)
                p.wait()
            OWN_CHILDREN.discard(p.pid)
        for host in ("robot", "pi"):
            kill_leftovers(self.tmp / host)
        reap_orphans()
        SUBREAPER.release()


def _write_fleet(tmp: Path, duration_s: float, certs_dir: Path, robot_port: int = 7447) -> Path:
    fleet = tmp / "three-hosts.toml"
    fleet.write_text(FLEET.format(duration=duration_s, certs=certs_dir, repo=REPO, robot=IPS["robot"], pi=IPS["pi"],
                                  robot_port=robot_port, boards="".join(BOARD.format(b=b) for b in range(3))))  # fmt: skip
    return fleet


def _launch(hosts: Hosts, lab: dict, fleet: Path, host: str) -> None:
    hosts.start(host, _in_ns(lab[host], "-m", "vhfi.nodes.cli", "fleet", "up", str(fleet), "--host", host,
                             "--run-dir", str(hosts.tmp / host), "--json", str(hosts.tmp / f"{host}.json")))  # fmt: skip


def _await_file(path: Path, what: str, timeout_s: float = 200) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        assert time.monotonic() < deadline, what
        time.sleep(0.05)


def _await_go(tmp: Path, timeout_s: float = 200) -> None:
    _await_file(tmp / "robot" / "go", "the fleet never started", timeout_s)


class PlantClock:
    """The robot host's plant tick, from its shared memory (/dev/shm is one file system for every namespace)."""

    def __init__(self, robot_run_dir: Path):
        from vhfi.dynamics.robot import N_JOINTS
        from vhfi.nodes.dataplane.layout import plant_fields, plant_path
        from vhfi.nodes.dataplane.shm import ShmRegion

        run = json.loads((robot_run_dir / "run.json").read_text())
        self.region = ShmRegion.attach(plant_path(run["run_id"]), plant_fields(N_JOINTS, 3))

    def tick(self) -> int:
        from vhfi.nodes.dataplane.layout import PLANT_TICK

        return int(self.region["ctr"][PLANT_TICK])

    def wait_tick(self, tick: int, timeout_s: float = 200) -> int:
        deadline = time.monotonic() + timeout_s
        while (now := self.tick()) < tick:
            assert time.monotonic() < deadline, f"the plant reached only tick {now} of {tick}"
            time.sleep(0.005)
        return now


def _doctor(lab: dict, fleet: Path, host: str, out: Path) -> subprocess.CompletedProcess:
    return subprocess.run(_in_ns(lab[host], "-m", "vhfi.nodes.cli", "doctor", str(fleet), "--host", host, "--wait", "1",
                                 "--json", str(out)), capture_output=True, text=True, timeout=60, cwd=REPO)  # fmt: skip


def _board_modes(mcap_path: Path) -> tuple[dict[int, list[tuple[int, str]]], list[int]]:
    """Per board (wall ns, mode) from the recording's BoardState, and the wall ns of every recorded law."""
    from mcap.reader import make_reader

    modes: dict[int, list[tuple[int, str]]] = {0: [], 1: [], 2: []}
    laws: list[int] = []
    with open(mcap_path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            if channel.topic.endswith("/state"):
                d = json.loads(message.data)
                modes[d["board_id"]].append((message.log_time, d["mode"]))
            elif channel.topic.endswith("/law"):
                laws.append(message.log_time)
    return modes, sorted(laws)


def _await_recorded_laws(mcap_path: Path, n_laws: int = 50, timeout_s: float = 60) -> None:
    """Until the monitor's recording (flushed every 0.2 s, read as a cut file) holds n_laws laws."""
    from mcap.exceptions import McapError
    from vhfi.nodes.monitor.recording_reader import ReadStatus, iter_recorded_messages

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with open(mcap_path, "rb") as f:
                seen = sum(m.topic.endswith("/law") for m in iter_recorded_messages(f, ReadStatus()))
        except (FileNotFoundError, McapError):  # not created yet, or created with its header still unwritten
            seen = 0
        if seen >= n_laws:
            return
        assert time.monotonic() < deadline, f"the laptop recorded no laws within {timeout_s} s"
        time.sleep(0.1)


def test_three_hosts_with_tls_track_refuse_intruders_and_survive_a_link_cut(lab, cert_dirs, tmp_path):
    certs_dir, forged = cert_dirs
    fleet = _write_fleet(tmp_path, RUN_SIM_S, certs_dir)
    pi_veth = f"ep{lab['tag']}"
    hosts = Hosts(tmp_path)
    try:
        # Before the robot host is up, the Pi's doctor says so.
        early = _doctor(lab, fleet, "pi", tmp_path / "doctor-early.json")
        assert early.returncode == 1, early.stdout
        reach = next(c for c in json.loads((tmp_path / "doctor-early.json").read_text()) if c["name"].startswith("reach"))
        assert not reach["ok"] and "connection refused" in reach["detail"], reach
        _launch(hosts, lab, fleet, "robot")
        _launch(hosts, lab, fleet, "pi")
        _await_go(tmp_path)
        for host in ("laptop", "pi"):  # with the fleet running, every check passes and the keys flow
            res = _doctor(lab, fleet, host, tmp_path / f"doctor-{host}.json")
            checks = {c["name"]: c for c in json.loads((tmp_path / f"doctor-{host}.json").read_text())}
            assert res.returncode == 0, (host, res.stdout)
            assert "board/*/state" in checks["keys flow"]["detail"], checks["keys flow"]
        hosts.start("monitor", _in_ns(lab["laptop"], "-m", "vhfi.nodes.cli", "monitor", "--fleet", str(fleet), "--host",
                                      "laptop", "--record", str(tmp_path / "laptop.mcap"), "--no-dashboard",
                                      "--duration", str(AGENT_MAX_S), "--json", str(tmp_path / "monitor.json")))  # fmt: skip
        hosts.start("spy", _in_ns(lab["robot"], "-m", "tests.netns_agents", "spy", str(tmp_path / "spy.json"),
                                  "tcp/127.0.0.1:7446", str(AGENT_MAX_S)))  # fmt: skip
        _await_file(tmp_path / "spy.json.ready", "the spy never heard a law")  # it hears the command keys now
        hosts.start("laptop-commands", _in_ns(lab["laptop"], "-m", "tests.netns_agents", "command",
                                              str(tmp_path / "laptop-commands.json"), str(fleet), "laptop",
                                              str(certs_dir), "2"))  # fmt: skip
        hosts.start("intruder", _in_ns(lab["intruder"], "-m", "tests.netns_agents", "intrude",
                                       str(tmp_path / "intruder.json"), IPS["robot"], str(forged),
                                       str(certs_dir / "pi" / "ca.pem")))  # fmt: skip
        plant = PlantClock(tmp_path / "robot")
        plant.wait_tick(CUT_AT_TICK)  # long enough tracking before the cut to compare with one host
        # The recording must hold laws from before the cut, or it cannot show the gap: the laptop's
        # session may still be opening when the plant passes CUT_AT_TICK on a slow machine.
        _await_recorded_laws(tmp_path / "laptop.mcap")
        assert plant.tick() + CUT_TICKS < 0.75 * RUN_SIM_S * TICK_HZ, f"the cut would start too late, at tick {plant.tick()}"
        assert _ip("-n", lab["pi"], "link", "set", pi_veth, "down").returncode == 0
        cut_wall = [time.time()]
        plant.wait_tick(plant.tick() + CUT_TICKS)  # no law can reach the boards for this long
        cut_wall.append(time.time())
        assert _ip("-n", lab["pi"], "link", "set", pi_veth, "up").returncode == 0
        for name in ("robot", "pi", "laptop-commands", "intruder"):
            assert hosts.wait(name) == 0, (name, hosts.log(name))
        for name in ("monitor", "spy"):  # they watched the whole run; now they stop, as on Ctrl-C
            os.kill(hosts.procs[name].pid, signal.SIGTERM)
            assert hosts.wait(name) == 0, (name, hosts.log(name))
        # Before any cleanup kill: every launcher stopped its nodes, and nothing else is left.
        left = hosts.leftovers()
        assert not left, f"processes left behind: {left}"
    finally:
        hosts.reap()

    robot = json.loads((tmp_path / "robot.json").read_text())
    assert robot["completed"], "the plant and the robot host keep running through the cut"
    linearizer = json.loads((tmp_path / "pi" / "results" / "linearizer.json").read_text())
    assert linearizer["rearms"] >= 3, linearizer
    for b in range(3):
        board = robot["boards"][f"board{b}"]
        assert board["health"]["safe_latches"] >= 1, board  # the law watchdog fired during the cut
        assert board["mode"] == "armed" and board["laws_applied"] > 100, board  # tracking resumed, no restart
        rejected = {k: v for k, v in board["health"].items() if k.startswith(("law_", "arm_")) and v and k != "law_waits_given_up"}
        assert not rejected, rejected  # nothing malformed or forged even reached a board
        # The board's record of applied laws: the linearizer's, every one with its seq; none forged
        # (the laptop's laws pose as the linearizer, with seqs from FORGED_SEQ and b = 2.5 Nm).
        record = json.loads((tmp_path / "robot" / "results" / f"board{b}.json").read_text())["applied_laws"]
        assert record["dropped"] == 0 and len(record["laws"]) == board["laws_applied"], board
        assert {law["sender"] for law in record["laws"]} == {"linearizer"}
        assert all(law["seq"] < FORGED_SEQ for law in record["laws"])
        assert forged_digest(b) not in {law["digest"] for law in record["laws"]}

    # The laptop had a session, and the intruders none; no forged message reached the robot's nodes.
    assert json.loads((tmp_path / "laptop-commands.json").read_text())["puts"] > 100
    intruder = json.loads((tmp_path / "intruder.json").read_text())
    assert all(a["session"] == "refused" for a in intruder.values()), intruder
    spy = json.loads((tmp_path / "spy.json").read_text())
    assert spy["forged"] == 0 and set(spy["senders"]) == {"linearizer"}, spy
    # The spy heard the real laws from before the laptop's puts began until after they ended.
    commands = json.loads((tmp_path / "laptop-commands.json").read_text())["wall_s"]
    assert spy["law_wall_s"][0] < commands[0] and spy["law_wall_s"][1] > commands[1], (spy, commands)

    # The laptop's recording shows the gap in the laws and every board's SAFE interval, then armed again.
    modes, laws = _board_modes(tmp_path / "laptop.mcap")
    gaps_ms = np.diff(laws) / 1e6
    cut_ms = (cut_wall[1] - cut_wall[0]) * 1e3  # measured in this run, so no machine speed is assumed
    assert gaps_ms.max() >= 0.8 * cut_ms, f"largest gap between recorded laws {gaps_ms.max():.0f} ms, cut {cut_ms:.0f} ms"
    cut_end_ns = laws[int(np.argmax(gaps_ms)) + 1]
    for b, series in modes.items():
        safe = [t for t, m in series if m == "safe"]
        assert safe, f"board {b}: no SAFE in the recording"
        assert any(m == "armed" and t > max(safe) for t, m in series), f"board {b}: never armed after SAFE"
        assert min(safe) < cut_end_ns

    # Tracking before the cut, against the single-host realtime fleet over the same simulated window.
    # Up to CUT_AT_TICK at most: the cut may come later (it waits for the laptop's recording), and the laptop's
    # agents load the hosts after it; the window the single-host run is compared over stays the designed 2 s.
    until_s = min(CUT_AT_TICK, *(robot["boards"][f"board{b}"]["safe_tick"] for b in range(3))) / TICK_HZ
    single_dir = _single_host_realtime(tmp_path / "single", until_s)
    until_s = min(until_s, len(np.load(single_dir / "results" / "trajectory.npz")["q_rad"]) / 1000.0)
    three = tracking_summary(tmp_path / "robot", RUN_TABLE, RUN_SIM_S, until_s=until_s)
    single = tracking_summary(single_dir, RUN_TABLE, RUN_SIM_S, until_s=until_s)
    (tmp_path / "tracking.json").write_text(json.dumps({"three_hosts": three, "single_host": single}))
    print("tracking", json.dumps({"three_hosts": three, "single_host": single}))
    assert abs(three["pos_err_mm"]["p50"] - single["pos_err_mm"]["p50"]) <= TRACKING_TOLERANCE_MM, (three, single)
    assert abs(three["pos_err_mm"]["p95"] - single["pos_err_mm"]["p95"]) <= TRACKING_TOLERANCE_MM, (three, single)


# Both runs track the same circle through the same firmware; only when laws land differs. Measured
# differences were about 0.001 mm on a p50 of 8 mm (docs/deployment.md); 1 mm would be a real change.
TRACKING_TOLERANCE_MM = 1.0


RUN_TABLE = {"kp": 1000.0, "mode": "interp"}
RUN_SIM_S = 6.0  # simulated: the cut at 2 s, then SAFE, re-arm and tracking again
AGENT_MAX_S = 900.0  # the monitor and the spy run until the test stops them (this is only their limit)
CUT_AT_TICK = 80_000  # 2 s of simulated tracking before the cut
def _law_timeout_ticks() -> int:
    from vhfi.dynamics.run_config import RunConfig

    return RunConfig(**RUN_TABLE).firmware_config().law_timeout_ticks


CUT_TICKS = 10 * _law_timeout_ticks()  # the cut: ten law timeouts of simulated time


def forged_digest(board_id: int) -> str:
    """The digest a board would record for the laptop's forged law."""
    from vhfi.nodes.board_record import law_digest
    from vhfi.schema import FeedbackLaw, decode

    law = decode(forged_messages(board_id, FORGED_SEQ)[0][1], FeedbackLaw)
    return law_digest(law.A_rows, law.b_nm)


def _single_host_realtime(tmp: Path, until_s: float) -> Path:
    """The same fleet on one host, in the root namespace, realtime, for at least until_s of simulated time."""
    tmp.mkdir()
    run = FleetRun(write_fleet(tmp, clock="realtime", duration=until_s + 0.5, kp=1000.0, mode="interp"), tmp / "run")
    try:
        summary = run.wait(300)
        assert run.leftovers == [], f"processes left behind: {run.leftovers}"
    finally:
        run.close()
    assert summary["completed"], summary["events"]
    return tmp / "run"


# One relayed delay and the run without the relay: the bounds below separate them (a 1 ms run was
# dropped to keep the suite short; its figures are in docs/deployment.md).
SLOW_LINK_DELAYS_MS = (5.0,)
SLOW_LINK_RUN_S = 1.5  # [s] simulated: hundreds of laws, each a sample of the link's delay


def test_a_slow_pi_link_adds_its_delay_to_the_law_latency(lab, cert_dirs, tmp_path):
    """A relay in the robot's namespace holds the Pi's TLS stream back by delay_ms each way."""
    certs_dir, _ = cert_dirs
    # 0: the same fleet without the relay, in this test, so that the bounds below are seen to separate the runs.
    reports = {delay_ms: _slow_link_run(lab, certs_dir, tmp_path / f"delay-{delay_ms:g}", delay_ms)
               for delay_ms in (0.0, *SLOW_LINK_DELAYS_MS)}  # fmt: skip
    (tmp_path / "slow-link.json").write_text(json.dumps(reports, indent=2))
    print("slow link", json.dumps(reports))
    for delay_ms in SLOW_LINK_DELAYS_MS:
        relay = reports[delay_ms]["relay"]
        # The hosts' stream went through the relay, both ways, and it held each chunk back by its delay.
        assert relay["connections"] >= 1 and relay["chunks"] > 0 and relay["added_ms_p50"] >= delay_ms, relay
        # Every law answers a state that went up the slow link and came back down it, so even the
        # fastest law of the run took both delays: a bound that holds on any machine.
        assert reports[delay_ms]["latency_min_us"] >= 2 * delay_ms * 1e3, (delay_ms, reports[delay_ms])
    # A relay that added nothing would fail that bound at the largest delay: the run without it is faster.
    no_relay_min_us = reports[0.0]["latency_min_us"]
    assert no_relay_min_us < 2 * max(SLOW_LINK_DELAYS_MS) * 1e3, reports[0.0]


def _slow_link_run(lab: dict, certs_dir: Path, tmp: Path, delay_ms: float) -> dict:
    tmp.mkdir()
    fleet = _write_fleet(tmp, SLOW_LINK_RUN_S, certs_dir, robot_port=7448 if delay_ms else 7447)
    hosts = Hosts(tmp)
    try:
        if delay_ms:
            hosts.start("relay", _in_ns(lab["robot"], "-m", "vhfi.nodes.cli", "relay", "--listen",
                                        f"{IPS['robot']}:7448", "--to", f"{IPS['robot']}:7447", "--delay-ms",
                                        str(delay_ms), "--duration", "200", "--json", str(tmp / "relay.json")))  # fmt: skip
        _launch(hosts, lab, fleet, "robot")
        _launch(hosts, lab, fleet, "pi")
        for name in ("robot", "pi"):
            assert hosts.wait(name) == 0, (name, hosts.log(name))
        if delay_ms:
            os.killpg(hosts.procs["relay"].pid, 15)
            assert hosts.wait("relay", 10) == 0, hosts.log("relay")
        left = hosts.leftovers()
        assert not left, f"processes left behind: {left}"
    finally:
        hosts.reap()
    robot = json.loads((tmp / "robot.json").read_text())
    assert robot["completed"]
    lat = [min(json.loads((tmp / "robot" / "results" / f"board{b}.json").read_text())["latency_us"]) for b in range(3)]
    return {"delay_ms": delay_ms, "latency_us": robot["latency_us"], "latency_min_us": min(lat),
            "relay": json.loads((tmp / "relay.json").read_text()) if delay_ms else None,
            "safe_latches": {b: v["health"]["safe_latches"] for b, v in robot["boards"].items()},
            "modes": {b: v["mode"] for b, v in robot["boards"].items()}, "tracking": robot["tracking"]}  # fmt: skip
