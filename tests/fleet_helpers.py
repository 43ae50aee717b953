"""Run a real fleet from a test: one `vhfi fleet up` subprocess, its nodes, and cleanup."""

from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import time
import tomllib

FLEET_TEMPLATE = """
[fleet]
name = "{name}"
robot = "bolt"
clock = "{clock}"
duration_s = {duration}
health_timeout_s = 120.0
stop_grace_s = 2.0
zenoh_listen = "tcp/127.0.0.1:{port}"

[run]
kp = {kp}
mode = "{mode}"

[[node]]
id = "plant"
kind = "plant"
stop_order = 40

{boards}
[[node]]
id = "controller"
kind = "controller"
restart = "{controller_restart}"
stop_order = 20

[[node]]
id = "linearizer"
kind = "linearizer"
stop_order = 10
"""

BOARD_TEMPLATE = """
[[node]]
id = "board{b}"
kind = "board"
depends_on = ["plant"]
stop_order = 30
args = {{ board_id = {b} }}
"""

_PORT = [7700 + (os.getpid() % 50) * 10]


def next_port() -> int:
    _PORT[0] += 1
    return _PORT[0]


def write_fleet(tmp_path: pathlib.Path, clock="lockstep", duration=0.5, kp=1000.0, mode="interp",
                controller_restart="never", name="test-fleet") -> pathlib.Path:  # fmt: skip
    path = tmp_path / f"{name}.toml"
    boards = "".join(BOARD_TEMPLATE.format(b=b) for b in range(3))
    path.write_text(FLEET_TEMPLATE.format(name=name, clock=clock, duration=duration, port=next_port(), kp=kp,
                                          mode=mode, controller_restart=controller_restart, boards=boards))  # fmt: skip
    return path


class FleetRun:
    """`vhfi fleet up` in a subprocess; always reaped, with every node, on close()."""

    def __init__(self, fleet_file: pathlib.Path, run_dir: pathlib.Path, extra=()):
        self.run_dir = run_dir
        self.endpoint = tomllib.loads(fleet_file.read_text())["fleet"]["zenoh_listen"]
        self.json_path = run_dir.parent / f"{run_dir.name}-summary.json"
        cmd = [sys.executable, "-m", "vhfi.nodes.cli", "fleet", "up", str(fleet_file), "--run-dir", str(run_dir),
               "--json", str(self.json_path), *extra]  # fmt: skip
        self.log = open(run_dir.parent / f"{run_dir.name}-launcher.log", "w")
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT, start_new_session=True)

    def wait_started(self, timeout_s: float = 120.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not (self.run_dir / "go").exists():
            if self.proc.poll() is not None:
                raise AssertionError(f"launcher exited early ({self.proc.returncode}): {self.launcher_log()}")
            if time.monotonic() > deadline:
                raise AssertionError(f"fleet did not start within {timeout_s} s: {self.launcher_log()}")
            time.sleep(0.05)

    def pid(self, node_id: str) -> int:
        status = json.loads((self.run_dir / "status.json").read_text())
        nodes = status["nodes"]
        entry = nodes[node_id] if isinstance(nodes, dict) else next(n for n in nodes if n["id"] == node_id)
        return int(entry["pid"])

    def kill(self, node_id: str, sig=signal.SIGKILL) -> int:
        pid = self.pid(node_id)
        os.kill(pid, sig)
        return pid

    def wait(self, timeout_s: float = 180.0) -> dict:
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"fleet hung past {timeout_s} s: {self.launcher_log()}") from None
        return json.loads(self.json_path.read_text())

    def result(self, node_id: str) -> dict:
        return json.loads((self.run_dir / "results" / f"{node_id}.json").read_text())

    def launcher_log(self) -> str:
        self.log.flush()
        return (self.run_dir.parent / f"{self.run_dir.name}-launcher.log").read_text()[-3000:]

    def close(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        self.log.close()
        kill_leftovers(self.run_dir)


def processes_mentioning(text: str) -> list[int]:
    """Live (non-zombie) processes whose command line contains text."""
    found = []
    for entry in pathlib.Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if text in cmdline and state != "Z":
            found.append(int(entry.name))
    return found


def kill_leftovers(run_dir: pathlib.Path) -> list[int]:
    pids = processes_mentioning(str(run_dir))
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return pids
