"""Run a real fleet from a test: one `vhfi fleet up` subprocess, its nodes, and cleanup."""

from __future__ import annotations

import ctypes
import json
import os
import pathlib
import signal
import subprocess
import sys
import time
import tomllib
from typing import NamedTuple

FLEET_TEMPLATE = """
[fleet]
name = "{name}"
robot = "bolt"
clock = "{clock}"
duration_s = {duration}
health_timeout_s = 300.0
stop_grace_s = 2.0
zenoh_listen = "tcp/127.0.0.1:{port}"

[run]
kp = {kp}
mode = "{mode}"
{run_extra}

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

def _first_port() -> int:
    """Each pytest-xdist worker (gw0, gw1, ...) takes its fleets' ports from a range of its own, 1500 wide; within
    it, the pid spreads the suites that share a machine."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw")
    return 7700 + 1500 * (int(worker) if worker.isdigit() else 0) + (os.getpid() % 50) * 10


_PORT = [_first_port()]


def next_port() -> int:
    _PORT[0] += 1
    return _PORT[0]


SHIPPED_ENDPOINT = "tcp/127.0.0.1:7447"  # every fleet file in deploy/ listens here


def run_shipped_fleet(tmp_path: pathlib.Path, name: str, replacements=(), extra=()) -> tuple[dict, str]:
    """deploy/<name>.toml as shipped, on a port of its own (tests may run beside a user's fleet) and with
    replacements (old, new) of its text, run to its end with `vhfi fleet up`'s extra arguments; no process may
    be left behind. (summary, shipped)."""
    shipped = (pathlib.Path(__file__).resolve().parents[1] / "deploy" / f"{name}.toml").read_text()
    text = shipped.replace(SHIPPED_ENDPOINT, f"tcp/127.0.0.1:{next_port()}")
    assert text != shipped, f"deploy/{name}.toml no longer listens on {SHIPPED_ENDPOINT}: update this helper"
    for old, new in replacements:
        assert old in text, f"deploy/{name}.toml has no {old!r}"
        text = text.replace(old, new)
    fleet_file = tmp_path / f"{name}.toml"
    fleet_file.write_text(text)
    run = FleetRun(fleet_file, tmp_path / "run", extra)
    try:
        summary = run.wait(timeout_s=600)
        assert run.leftovers == [], run.leftovers
    finally:
        run.close()
    return summary, shipped


def write_fleet(tmp_path: pathlib.Path, clock="lockstep", duration=0.5, kp=1000.0, mode="interp",
                controller_restart="never", name="test-fleet", run_extra: str = "") -> pathlib.Path:  # fmt: skip
    """run_extra: more [run] lines, e.g. 'lockstep_law_wait_s = 2.0'."""
    path = tmp_path / f"{name}.toml"
    boards = "".join(BOARD_TEMPLATE.format(b=b) for b in range(3))
    path.write_text(FLEET_TEMPLATE.format(name=name, clock=clock, duration=duration, port=next_port(), kp=kp,
                                          mode=mode, controller_restart=controller_restart, boards=boards,
                                          run_extra=run_extra))  # fmt: skip
    return path


class FleetRun:
    """`vhfi fleet up` in a subprocess; always reaped, with every node, on close().

    While it exists this test process is a child subreaper, so a node the launcher did not reap
    becomes our child (alive, or a zombie until we reap it) and `leftovers` finds it.
    """

    def __init__(self, fleet_file: pathlib.Path, run_dir: pathlib.Path, extra=()):
        self.run_dir = run_dir
        self.leftovers: list[Leftover] | None = None  # set once the launcher has exited by itself
        self._plant = None
        SUBREAPER.acquire()
        self.endpoint = tomllib.loads(fleet_file.read_text())["fleet"]["zenoh_listen"]
        self.json_path = run_dir.parent / f"{run_dir.name}-summary.json"
        cmd = [sys.executable, "-m", "vhfi.nodes.cli", "fleet", "up", str(fleet_file), "--run-dir", str(run_dir),
               "--json", str(self.json_path), *extra]  # fmt: skip
        self.log = open(run_dir.parent / f"{run_dir.name}-launcher.log", "w")
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT, start_new_session=True)
        OWN_CHILDREN.add(self.proc.pid)

    def wait_started(self, timeout_s: float = 400.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not (self.run_dir / "go").exists():
            if self.proc.poll() is not None:
                self.leftovers = leftovers(self.run_dir, sessions={self.proc.pid})  # it exited by itself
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
        """Wait for the launcher to exit by itself; then, before any cleanup, note what it left behind."""
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"fleet hung past {timeout_s} s: {self.launcher_log()}") from None
        self.leftovers = leftovers(self.run_dir, sessions={self.proc.pid})
        return json.loads(self.json_path.read_text())

    def stop(self, timeout_s: float = 120.0) -> dict:
        """Ask the launcher to stop (as Ctrl-C would) and wait for it to exit by itself."""
        os.kill(self.proc.pid, signal.SIGTERM)
        return self.wait(timeout_s)

    def sim_tick(self) -> int:
        """The plant's tick, read from its shared memory (-1 before it has stepped)."""
        if self._plant is None:
            from vhfi.dynamics.robot import N_JOINTS
            from vhfi.nodes.dataplane.layout import plant_fields, plant_path
            from vhfi.nodes.dataplane.shm import ShmRegion

            run = json.loads((self.run_dir / "run.json").read_text())
            n_boards = sum(1 for n in run["nodes"].values() if n["kind"] == "board")
            self._plant = ShmRegion.attach(plant_path(run["run_id"]), plant_fields(N_JOINTS, n_boards))
        from vhfi.nodes.dataplane.layout import PLANT_TICK

        return int(self._plant["ctr"][PLANT_TICK])

    def wait_sim_tick(self, tick: int, timeout_s: float = 400.0) -> int:
        """Wait until the plant has reached simulated tick `tick` (the timeout is only a safety net)."""
        self.wait_started(timeout_s)
        deadline = time.monotonic() + timeout_s
        while (now := self.sim_tick()) < tick:
            if self.proc.poll() is not None:
                self.leftovers = leftovers(self.run_dir, sessions={self.proc.pid})
                raise AssertionError(f"launcher exited at tick {now} before tick {tick}: {self.launcher_log()}")
            if time.monotonic() > deadline:
                raise AssertionError(f"the plant reached only tick {now} of {tick} within {timeout_s} s")
            time.sleep(0.01)
        return now

    def endpoint_for_tests(self) -> str:
        return json.loads((self.run_dir / "run.json").read_text())["zenoh_connect"][0]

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
        OWN_CHILDREN.discard(self.proc.pid)
        kill_leftovers(self.run_dir)
        reap_orphans()
        if self._plant is not None:
            self._plant.close()
            self._plant = None
        SUBREAPER.release()


def processes_mentioning(text: str) -> list[int]:
    """Live (non-zombie) processes whose command line contains text."""
    return [pid for pid, state, _ppid, _sid, cmdline in _proc_entries() if text in cmdline and state != "Z"]


def kill_leftovers(run_dir: pathlib.Path) -> list[int]:
    pids = processes_mentioning(str(run_dir))
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return pids


# -- what a run leaves behind -----------------------------------------------------------------

PR_SET_CHILD_SUBREAPER = 36  # <linux/prctl.h>


class _Subreaper:
    """Makes this process the reaper of orphans below it while anyone needs it (counted)."""

    def __init__(self):
        self._users = 0
        self._libc = ctypes.CDLL(None, use_errno=True)

    def acquire(self) -> None:
        if self._users == 0 and self._libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_CHILD_SUBREAPER)")
        self._users += 1

    def release(self) -> None:
        self._users -= 1
        if self._users == 0:
            self._libc.prctl(PR_SET_CHILD_SUBREAPER, 0, 0, 0, 0)


SUBREAPER = _Subreaper()
OWN_CHILDREN: set[int] = set()  # pids of the Popen children the tests started and will reap themselves


class Leftover(NamedTuple):
    pid: int
    state: str  # /proc state letter: Z for a zombie
    ppid: int
    why: str  # "mentions the run dir", "in the launcher's session", "orphan handed to the test"
    cmdline: str


def _proc_entries():
    for entry in pathlib.Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        # state, ppid, pgrp, session
        yield int(entry.name), fields[0], int(fields[1]), int(fields[3]), cmdline


def leftovers(text: str | pathlib.Path, sessions: set[int] = frozenset()) -> list[Leftover]:
    """Every process, live or zombie, that a finished run left: its command line mentions `text`, or it is
    in one of the launchers' `sessions`, or it is a child of this test process (a subreaper: orphans come
    here) that no Popen of ours owns. Call it after the launcher exited by itself, before any cleanup."""
    found = []
    for pid, state, ppid, sid, cmdline in _proc_entries():
        if str(text) in cmdline:
            found.append(Leftover(pid, state, ppid, "mentions the run dir", cmdline[:200]))
        elif sid in sessions:
            found.append(Leftover(pid, state, ppid, "in the launcher's session", cmdline[:200]))
        elif ppid == os.getpid() and pid not in OWN_CHILDREN and pid != own_resource_tracker():
            found.append(Leftover(pid, state, ppid, "orphan handed to the test", cmdline[:200]))
    return found


def own_resource_tracker() -> int | None:
    """The pid of this test process's own multiprocessing resource tracker, if it started one (a Dask
    LocalCluster does): a helper that lives as long as this process, by design, not a run's orphan."""
    from multiprocessing import resource_tracker

    return getattr(resource_tracker._resource_tracker, "_pid", None)


def reap_orphans() -> None:
    """Kill and reap the children of this process that no Popen of ours owns (orphans of a run)."""
    for pid, _state, ppid, _sid, _cmd in list(_proc_entries()):
        if ppid == os.getpid() and pid not in OWN_CHILDREN and pid != own_resource_tracker():
            try:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
            except (ProcessLookupError, ChildProcessError):
                pass
