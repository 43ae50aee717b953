"""The zygote forks nodes as a Popen would start them: exit codes, logs, signals, and no orphans."""

from __future__ import annotations

import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import pytest

from vhfi.nodes.dataplane.layout import run_root
from vhfi.nodes.fleet.procs import pid_alive, proc_stat
from vhfi.nodes.fleet.run_files import NODE_ENV, prepare_run_dir, resolved_run_table
from vhfi.nodes.fleet.spec import load_fleet
from vhfi.nodes.zygote.client import ForkedProc, Zygote
from vhfi.nodes.zygote.jsonlines import line_of

from .fleet_helpers import FleetRun, write_fleet

REPO = pathlib.Path(__file__).resolve().parents[1]
NODE = [sys.executable, "-m", "vhfi.nodes.node_main"]


@pytest.fixture
def fleet_dir(tmp_path):
    """A run folder with run.json for a fleet file, as the launcher prepares it; its shared memory removed."""
    spec = load_fleet(write_fleet(tmp_path, duration=0.1))
    run_dir, run_id = prepare_run_dir(spec, str(tmp_path / "run"), None)
    (run_dir / "logs").mkdir()
    yield spec, run_dir
    shutil.rmtree(run_root(run_id), ignore_errors=True)


def start(spec, run_dir, kinds=(), env=None) -> Zygote:
    env = {**os.environ, **NODE_ENV} if env is None else env  # the launcher's: one BLAS thread
    return Zygote.start(run_dir, kinds, resolved_run_table(spec), spec.duration_s, env, ready_timeout_s=120)


def test_a_forked_node_gets_its_log_exit_code_and_own_session(fleet_dir):
    spec, run_dir = fleet_dir
    with start(spec, run_dir) as zygote:
        log = run_dir / "logs" / "nope.log"
        proc = zygote.spawn([*NODE, "--run-dir", str(run_dir), "--node", "nope"], dict(os.environ), log)
        assert isinstance(proc, ForkedProc) and proc.started_by == "zygote"
        assert proc.wait(timeout=60) == 1  # an uncaught error, as an exec'd interpreter exits with it
        assert "'nope' is not in" in log.read_text()  # its traceback went to its log
        # A request that cannot be served fails alone: here the log cannot be opened, so the exec fallback
        # fails too (as Popen does), and the zygote forks the next node as before.
        with pytest.raises(OSError):
            zygote.spawn([*NODE, "--run-dir", str(run_dir), "--node", "nope"], dict(os.environ),
                         run_dir / "no-such-folder" / "nope.log")  # fmt: skip
        again = zygote.spawn([*NODE, "--run-dir", str(run_dir), "--node", "nope"], dict(os.environ), log)
        assert isinstance(again, ForkedProc) and again.wait(timeout=60) == 1
        # Not a node's command: started by exec, as without a zygote.
        other = zygote.spawn(["true"], dict(os.environ), run_dir / "logs" / "true.log")
        assert isinstance(other, subprocess.Popen) and other.wait(timeout=30) == 0


class _ScriptedZygote:
    """A zygote's two pipes with nobody behind them: the test writes what the zygote would have said."""

    def __init__(self):
        out_r, self.out_w = os.pipe()
        self.in_r, in_w = os.pipe()
        self.stdout, self.stdin, self.pid = os.fdopen(out_r, "rb", buffering=0), os.fdopen(in_w, "wb"), -1

    def say(self, *messages: dict) -> None:
        os.write(self.out_w, b"".join(line_of(m) for m in messages))  # in one write: one read takes them all

    def close(self) -> None:
        for f in (self.stdout, self.stdin):
            f.close()
        for fd in (self.out_w, self.in_r):
            os.close(fd)


def _scripted_spawn(script: _ScriptedZygote, tmp_path) -> ForkedProc:
    zygote = Zygote(script, ready_timeout_s=1.0)
    zygote.ready = {"ready": 0.0, "threads": 1}
    return zygote.spawn([*NODE, "--node", "fast"], {}, tmp_path / "fast.log")


def test_a_node_that_exits_at_once_is_seen_to_exit_though_its_exit_comes_with_the_fork_reply(tmp_path):
    """A node that fails at once can be reaped before the launcher reads the zygote's reply: both lines then come
    in one read. Its exit is its own (the zygote says a pid before that pid's exit); found under parallel tests,
    where a ForkedProc waited 60 s for an exit it had already been told of."""
    script = _ScriptedZygote()
    try:
        script.say({"id": 1, "node": "fast", "pid": 999_999_001}, {"exit": 999_999_001, "returncode": 1})
        proc = _scripted_spawn(script, tmp_path)
        assert isinstance(proc, ForkedProc) and proc.wait(timeout=5) == 1
    finally:
        script.close()


def test_an_earlier_nodes_exit_on_a_recycled_pid_is_not_the_new_nodes(tmp_path):
    script = _ScriptedZygote()
    try:
        script.say({"exit": 999_999_002, "returncode": 0}, {"id": 1, "node": "fast", "pid": 999_999_002})
        proc = _scripted_spawn(script, tmp_path)
        assert proc.poll() is None  # the exit before the reply was another node's
        script.say({"exit": 999_999_002, "returncode": 3})
        assert proc.wait(timeout=5) == 3
    finally:
        script.close()


def test_a_killed_forked_node_reports_the_signal_and_close_leaves_nothing(fleet_dir):
    spec, run_dir = fleet_dir
    zygote = start(spec, run_dir, kinds=["plant"])
    try:
        # The plant builds its model and shared memory, then waits for a go that never comes.
        proc = zygote.spawn([*NODE, "--run-dir", str(run_dir), "--node", "plant"], dict(os.environ),
                            run_dir / "logs" / "plant.log")  # fmt: skip
        deadline = time.monotonic() + 120
        while not (run_dir / "ready" / "plant").exists():
            assert proc.poll() is None and time.monotonic() < deadline, (run_dir / "logs" / "plant.log").read_text()
            time.sleep(0.02)
        stat = proc_stat(proc.pid)
        assert stat is not None and stat[2] == proc.pid  # it leads its own process group (its own session)
        with pytest.raises(subprocess.TimeoutExpired):
            proc.wait(timeout=0.1)
        os.killpg(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
        # Another, left running: closing the zygote kills and reaps it.
        (run_dir / "ready" / "plant").unlink()
        second = zygote.spawn([*NODE, "--run-dir", str(run_dir), "--node", "plant"], dict(os.environ),
                              run_dir / "logs" / "plant.log")  # fmt: skip
        while not (run_dir / "ready" / "plant").exists():
            assert second.poll() is None and time.monotonic() < deadline, (run_dir / "logs" / "plant.log").read_text()
            time.sleep(0.02)
    finally:
        zygote.close()
    assert not pid_alive(second.pid)
    assert zygote.dead


def test_a_zygote_with_more_than_one_thread_forks_nothing_and_nodes_start_by_exec(fleet_dir):
    spec, run_dir = fleet_dir
    # OpenBLAS starts a thread pool at import unless told one thread: a fork would copy a half-held lock.
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    with start(spec, run_dir, env={**env, "OPENBLAS_NUM_THREADS": "2"}) as zygote:
        proc = zygote.spawn([*NODE, "--run-dir", str(run_dir), "--node", "nope"], dict(os.environ),
                            run_dir / "logs" / "nope.log")  # fmt: skip
        assert zygote.ready["threads"] > 1
        assert isinstance(proc, subprocess.Popen), "forked from a multi-threaded zygote"
        assert proc.wait(timeout=60) == 1 and "'nope' is not in" in (run_dir / "logs" / "nope.log").read_text()


def test_sigkilling_the_launcher_takes_the_zygote_and_its_nodes(tmp_path):
    run = FleetRun(write_fleet(tmp_path, clock="lockstep", duration=600.0), tmp_path / "run")
    try:
        run.wait_started()
        pids = {n: run.pid(n) for n in ("plant", "board0", "board1", "board2", "controller", "linearizer")}
        zygotes = [pid for pid in _children_of(run.proc.pid) if "vhfi.nodes.zygote.server" in _cmdline(pid)]
        assert len(zygotes) == 1, _children_of(run.proc.pid)
        assert all(proc_stat(p)[1] == zygotes[0] for p in pids.values())  # forked, not exec'd by the launcher
        os.kill(run.proc.pid, signal.SIGKILL)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and any(pid_alive(p) for p in [*pids.values(), *zygotes]):
            time.sleep(0.02)
        assert not [p for p in [*pids.values(), *zygotes] if pid_alive(p)], "orphans after the launcher's SIGKILL"
    finally:
        run.close()
        # A SIGKILLed launcher cannot remove the fleet's shared memory (its run id: fleet name and its pid).
        shutil.rmtree(run_root(f"test-fleet-{run.proc.pid}"), ignore_errors=True)


def _children_of(pid: int) -> list[int]:
    return [int(e.name) for e in pathlib.Path("/proc").iterdir()
            if e.name.isdigit() and (st := proc_stat(int(e.name))) is not None and st[1] == pid]  # fmt: skip


def _cmdline(pid: int) -> str:
    try:
        return pathlib.Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


WARM_LINEARIZER = """
import json, sys
from vhfi.dynamics.fixed_order import _mat_vec
from vhfi.nodes.context import run_config_from_table
from vhfi.nodes.fleet.run_files import resolved_run_table
from vhfi.nodes.fleet.spec import launch_spec
from vhfi.nodes.zygote.warmup import warm

loaded = {}
for path in sys.argv[1:]:
    spec = launch_spec(path)
    warm("linearizer", run_config_from_table(resolved_run_table(spec), spec.duration_s))
    loaded[path] = len(_mat_vec.signatures)
print(json.dumps(loaded))
"""


def test_the_linearizer_warm_up_loads_the_products_for_the_arrays_the_node_passes():
    """A floating robot's law also multiplies a strided block of A by a read-only slice of x: another compiled
    version, which the warm-up must load too (it runs the node's own path on a zero linearization)."""
    import json

    fixed, floating = (str(REPO / "deploy" / name) for name in ("bolt-id.toml", "solo12-stand.toml"))
    out = subprocess.run([sys.executable, "-c", WARM_LINEARIZER, fixed, floating], capture_output=True, text=True,
                         timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    assert loaded[fixed] >= 1 and loaded[floating] > loaded[fixed], loaded
