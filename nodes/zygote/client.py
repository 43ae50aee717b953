"""The launcher's end of the zygote (server.py): start it first, then fork nodes from it as the supervisor asks.

Zygote.spawn has the supervisor's spawner signature and returns a ForkedProc, which answers pid, poll()
and wait(timeout) as a Popen does. Anything it cannot fork (a command that is not a node, a zygote that
died or is not ready in time) is started by exec instead, as without a zygote: slower, never different.
VHFI_ZYGOTE=0 turns it off.
"""

from __future__ import annotations

import logging
import os
import pathlib
import select
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping

from vhfi.nodes.fleet.procs import make_preexec, pid_alive, popen_node, signal_group, start_ticks
from vhfi.nodes.fleet.run_files import NODE_ENV, NODE_MODULE, resolved_run_table, run_dir_for
from vhfi.nodes.fleet.spec import FleetSpec
from vhfi.nodes.zygote.jsonlines import JsonLines, line_of

log = logging.getLogger("vhfi.zygote")

ENV_SWITCH = "VHFI_ZYGOTE"  # "0": start every node by exec
REPLY_TIMEOUT_S = 10.0  # a fork takes milliseconds; this long means the zygote is stuck
CLOSE_TIMEOUT_S = 5.0


def start_zygote(spec: FleetSpec, host: str | None, run_dir: str | None,
                 say: Callable[[str], None] | None = None) -> "Zygote | None":
    """The fork server for this host's nodes (of spec, run in run_dir), warming up their kinds with the
    fleet's [run]; None when VHFI_ZYGOTE=0. say: where to tell that a first run compiles."""
    nodes = spec.nodes_for_host(host) if host else spec.nodes
    return Zygote.start(run_dir_for(spec, run_dir), {n.kind for n in nodes}, resolved_run_table(spec),
                        spec.duration_s, {**os.environ, **NODE_ENV}, ready_timeout_s=spec.health_timeout_s,
                        say=say)  # fmt: skip


def zygote_enabled(env: Mapping[str, str] | None = None) -> bool:
    return (os.environ if env is None else env).get(ENV_SWITCH, "1") != "0"


class ForkedProc:
    """A node forked by the zygote, as the supervisor sees a Popen: pid, poll(), wait(timeout)."""

    def __init__(self, zygote: "Zygote", pid: int, args: list[str]):
        self._zygote = zygote
        self.pid = pid
        self.args = args
        self.returncode: int | None = None
        self.started_by = "zygote"

    def poll(self) -> int | None:
        if self.returncode is None:
            self._zygote.pump(0.0)
            self.returncode = self._zygote.returncode_of(self.pid)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            left = 0.05 if deadline is None else min(0.05, deadline - time.monotonic())
            if left <= 0:
                raise subprocess.TimeoutExpired(self.args, timeout)
            if self._zygote.dead:
                time.sleep(left)  # nothing more will come over the pipe; returncode_of reads /proc
            else:
                self._zygote.pump(left)
        return self.returncode


class Zygote:
    """A running zygote; use it as a context manager (closing it ends the zygote and whatever it forked)."""

    def __init__(self, proc: subprocess.Popen, ready_timeout_s: float, say: Callable[[str], None] | None = None):
        self._proc = proc
        self._say = say  # tells the user what takes long (a first run's compilation); None: quiet
        self._ready_timeout_s = ready_timeout_s
        self._launcher_pid = os.getpid()
        self._lines = JsonLines()
        self._replies: dict[int, dict] = {}  # by request id
        self._next_id = 0
        self._returncodes: dict[int, int] = {}
        self._forked: dict[int, int | None] = {}  # pid -> its start ticks (a recycled pid is not it)
        self.broken = False  # a request went unanswered: fork nothing more (its late answer is killed)
        self._unwanted: set[int] = set()  # ids of the requests given up on
        self.started_mono = time.monotonic()  # [s] when it was started
        self._ready_deadline = self.started_mono + ready_timeout_s  # one deadline, however many spawns wait
        self.ready: dict | None = None  # the zygote's {"ready": warm_s, "failed": {...}, "threads": n}
        self.dead = False
        os.set_blocking(proc.stdout.fileno(), False)

    @classmethod
    def start(cls, run_dir: pathlib.Path, kinds: Iterable[str], run_table: dict, duration_s: float,
              env: Mapping[str, str], ready_timeout_s: float,
              say: Callable[[str], None] | None = None) -> "Zygote | None":
        """Start the zygote, warming up kinds with the fleet's [run]; None when it is turned off."""
        if not zygote_enabled(env):
            return None
        cmd = [sys.executable, "-m", "vhfi.nodes.zygote.server", "--run-dir", str(run_dir),
               "--kinds", ",".join(sorted(set(kinds)))]  # fmt: skip
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=dict(env), close_fds=True,
                                start_new_session=True, preexec_fn=make_preexec(os.getpid()))  # fmt: skip
        zygote = cls(proc, ready_timeout_s, say)
        zygote._send({"run": run_table, "duration_s": duration_s})
        return zygote

    # -- the supervisor's spawner ----------------------------------------------------
    def spawn(self, cmd: list[str], env: Mapping[str, str], log_path: pathlib.Path):
        """Fork the node of cmd (`python -m vhfi.nodes.node_main ARGS`) from the zygote, else exec cmd."""
        argv = _node_argv(cmd)
        if argv is not None and self._wait_ready():
            node = argv[argv.index("--node") + 1] if "--node" in argv else str(argv)
            reply = self._request({"node": node, "argv": argv, "env": dict(env), "log": str(log_path)})
            if reply is not None and "pid" in reply:
                pid = int(reply["pid"])  # (an exit noted for a recycled pid was dropped when the reply came: _note)
                self._forked[pid] = start_ticks(pid)
                return ForkedProc(self, pid, list(cmd))
            log.warning("zygote could not fork node %s (%s); starting it by exec", node,
                        "no answer" if reply is None else reply.get("error"))  # fmt: skip
        return popen_node(cmd, env, log_path, self._launcher_pid)

    def returncode_of(self, pid: int) -> int | None:
        if pid not in self._returncodes and self.dead and pid in self._forked and not pid_alive(pid, self._forked[pid]):
            self._returncodes[pid] = -9  # the zygote died and took it along (its death signal)
        return self._returncodes.get(pid)

    def pump(self, timeout_s: float) -> None:
        """Read what the zygote said, waiting up to timeout_s for the first byte."""
        if self.dead:
            return
        fd = self._proc.stdout.fileno()
        readable, _, _ = select.select([fd], [], [], max(timeout_s, 0.0))
        if not readable:
            return
        try:
            chunk = os.read(fd, 65536)
        except BlockingIOError:
            return
        if not chunk:
            self.dead = True
            return
        for message in self._lines.feed(chunk):
            self._note(message if isinstance(message, dict) else {"unreadable": message})

    def close(self) -> None:
        """EOF to the zygote: it kills what it forked that is still running (nothing, after a supervisor's
        stop), reaps it and exits."""
        try:
            self._proc.stdin.close()
        except OSError:
            pass
        try:
            self._proc.wait(timeout=CLOSE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self.dead = True
        # The warm-up's throwaway shared memory, should the zygote have been killed during it.
        from vhfi.nodes.dataplane.layout import run_root  # here: it loads numpy, which the zygote's start need not

        shutil.rmtree(run_root(f"zygote-{self._proc.pid}"), ignore_errors=True)

    def __enter__(self) -> "Zygote":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- internals ---------------------------------------------------------------------
    def _note(self, message: dict) -> None:
        if "exit" in message:
            self._returncodes[int(message["exit"])] = int(message["returncode"])
        elif "ready" in message:
            self.ready = message
            if message.get("failed"):
                log.warning("zygote warm-up incomplete (those nodes load on their own): %s", message["failed"])
            if message.get("threads", 1) != 1:
                log.warning("the zygote runs %s threads after its warm-up: forking would be unsafe, so every node "
                            "starts by exec", message.get("threads"))  # fmt: skip
        elif "compiling" in message:
            if self._say is not None:
                self._say(f"compiling the 40 kHz loops, once ({len(message['compiling'])} functions; later runs "
                          "load them from numba's cache)")  # fmt: skip
        elif "id" in message:
            if "pid" in message:
                # The zygote says a pid before that process's exit (one thread: the reply, then its reaping), so an
                # exit already noted for this pid was an earlier node's, whose pid was recycled; one noted after
                # this line is this node's, even when it comes in the same read (a node that fails at once).
                self._returncodes.pop(int(message["pid"]), None)
            if message["id"] in self._unwanted:
                if "pid" in message:  # a fork answered after its node was started by exec: not a second copy
                    signal_group(int(message["pid"]), signal.SIGKILL)
            else:
                self._replies[message["id"]] = message
        else:
            log.warning("zygote: %s", message)

    def _wait_ready(self) -> bool:
        """Whether to fork: the zygote is warm, alive, single-threaded and has answered every request. Waits
        for its warm-up up to one deadline from its start; past it, every node is started by exec."""
        while self.ready is None and not self.dead and time.monotonic() < self._ready_deadline:
            self.pump(0.05)
        usable = self.ready is not None and not self.dead and not self.broken
        return usable and self.ready.get("threads", 1) == 1

    def _send(self, message: dict) -> bool:
        try:
            self._proc.stdin.write(line_of(message))
            self._proc.stdin.flush()
            return True
        except OSError:
            self.dead = True
            return False

    def _request(self, message: dict) -> dict | None:
        self._next_id += 1
        request_id = self._next_id
        if not self._send({**message, "id": request_id}):
            return None
        deadline = time.monotonic() + REPLY_TIMEOUT_S
        while request_id not in self._replies and not self.dead and time.monotonic() < deadline:
            self.pump(0.05)
        reply = self._replies.pop(request_id, None)
        if reply is None:
            # The node is started by exec now; should this fork still happen, its answer must kill it.
            self.broken = True
            self._unwanted.add(request_id)
        return reply


def _node_argv(cmd: list[str]) -> list[str] | None:
    """ARGS of `<this python> -m vhfi.nodes.node_main ARGS`, else None (not ours to fork)."""
    if len(cmd) >= 3 and cmd[0] == sys.executable and cmd[1] == "-m" and cmd[2] == NODE_MODULE:
        return list(cmd[3:])
    return None
