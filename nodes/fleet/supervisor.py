"""Supervises a fleet's node processes: ordered start, readiness, restarts, ordered stop, no orphans.

Children each lead their own process group and get SIGKILL from the kernel
when the launcher dies (see `procs` for the limits of that). Call everything
from the launcher's main thread; the class is not thread-safe.

Longer than 300 lines by choice: it is one state machine, a node's lifecycle
(pending, starting, ready, restarting, then stopped, exited or failed), and its transitions
read best in one class; process-group and reaping helpers live in procs.py.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Protocol

from vhfi.schema.errors import VhfiError

from vhfi.nodes.fleet.procs import exit_reason, popen_node, signal_group, signal_name, start_ticks, wait_groups_gone
from vhfi.nodes.fleet.ready import ENV_FLEET, ENV_LAUNCHER_PID, ENV_NODE_ID, ENV_RUN_DIR, READY_DIR, ready_path
from vhfi.nodes.fleet.spec import FleetSpec, NodeSpec
from vhfi.nodes.fleet.status import STATUS_VERSION, format_status, read_status, write_status

__all__ = ["FleetStartError", "NODE_STATES", "NodeEvent", "Supervisor", "format_status", "read_status"]

log = logging.getLogger("vhfi.fleet")

# pending: not spawned yet; the others as in the status file.
NODE_STATES: tuple[str, ...] = ("pending", "starting", "ready", "exited", "failed", "restarting", "stopped")
_TERMINAL = ("exited", "failed", "stopped")
RESTART_BACKOFF_S = 0.1  # first restart delay; doubles per restart (a crash loop must not spin)
RESTART_BACKOFF_MAX_S = 2.0
POLL_INTERVAL_S = 0.01  # while start() waits for dependencies
REAP_TIMEOUT_S = 5.0  # after SIGKILL; only a process stuck in the kernel takes longer


class FleetStartError(VhfiError, RuntimeError):
    """The fleet could not be brought up: a node failed to spawn, or a dependency died before ready."""


class NodeProcess(Protocol):
    """What the supervisor needs of a node's process: a Popen, or a node forked by the zygote."""

    pid: int
    started_by: str  # optional: "zygote" for a forked node; a Popen has none ("exec")

    def poll(self) -> int | None: ...

    def wait(self, timeout: float | None = None) -> int: ...


# Starts one node: (argv, environment, log path) -> its process; raises OSError or SubprocessError.
Spawner = Callable[[list[str], Mapping[str, str], Path], NodeProcess]


@dataclass(frozen=True)
class NodeEvent:
    """One state change of one node, as poll() and stop() report it."""

    node_id: str
    state: str
    reason: str  # "exit code 3", "killed by signal SIGKILL", "not ready within 10 s", ...
    pid: int | None
    exit_code: int | None = None
    signal: str | None = None
    restarts: int = 0
    detail: str = ""  # what the supervisor does about it, e.g. "restart 1/3 in 0.1 s"
    wall_time: float = field(default_factory=time.time)  # [s] since the epoch

    @property
    def message(self) -> str:
        extra = f" ({self.detail})" if self.detail else ""
        return f"node {self.node_id} {self.state}: {self.reason}{extra}"


@dataclass
class _Node:
    """Mutable runtime record of one node (private to the supervisor)."""

    spec: NodeSpec
    log_path: Path
    state: str = "pending"
    proc: NodeProcess | None = None
    command: list[str] = field(default_factory=list)
    pid: int | None = None
    started_by: str | None = None  # "exec", or "zygote" for a node forked from the warm image
    start_ticks: int | None = None
    started_wall: float | None = None
    started_mono: float = 0.0
    ready_after_s: float | None = None
    exit_code: int | None = None
    signal: str | None = None
    reason: str = ""
    detail: str = ""
    last_failure: str = ""
    restarts: int = 0
    restart_at: float = 0.0


def _iso(t: float | None) -> str | None:
    return None if t is None else datetime.fromtimestamp(t, timezone.utc).isoformat(timespec="milliseconds")


class Supervisor:
    """Start, watch and stop the nodes of `spec` (those on `host`, when given).

    `command_for(node)` returns the argv for a node. A node is ready once it has
    created `run_dir/ready/<node_id>` (see `ready.signal_ready`). Dependencies
    on nodes of another host are not waited for here. `env` is the children's
    base environment (default: the launcher's); VHFI_RUN_DIR, VHFI_NODE_ID,
    VHFI_FLEET, VHFI_LAUNCHER_PID and PYTHONUNBUFFERED=1 are added to it.
    Each node gets its own session, so a terminal's Ctrl-C reaches only the
    launcher, which then stops the nodes in order. `spawner` starts a node's
    process (default: exec with procs.popen_node; the launcher passes its
    zygote's, which forks nodes from a warm image).
    """

    def __init__(self, spec: FleetSpec, command_for: Callable[[NodeSpec], Sequence[str]], run_dir: str | Path,
                 env: Mapping[str, str] | None = None, *, host: str | None = None,
                 spawner: Spawner | None = None) -> None:
        self.spec = spec
        self._spawner = spawner or (lambda cmd, env, log_path: popen_node(cmd, env, log_path, self._pid))
        self.run_dir = Path(run_dir).resolve()
        self._command_for = command_for
        self._env = dict(os.environ if env is None else env)
        self._pid = os.getpid()
        self._pid_ticks = start_ticks(self._pid)
        specs = spec.nodes if host is None else spec.nodes_for_host(host)
        (self.run_dir / "logs").mkdir(parents=True, exist_ok=True)
        (self.run_dir / READY_DIR).mkdir(parents=True, exist_ok=True)
        self._nodes: dict[str, _Node] = {
            n.id: _Node(spec=n, log_path=self.run_dir / "logs" / f"{n.id}.log") for n in specs}
        for node_id in self._nodes:
            ready_path(self.run_dir, node_id).unlink(missing_ok=True)  # stale from an earlier run
        self._events: list[NodeEvent] = []
        self._killed_groups: set[int] = set()  # groups SIGKILLed by stop/kill_all, awaited there
        self._started = False
        self._stopping = False
        self._stop_request: str | None = None
        self.stop_reason: str | None = None
        self._fleet_state = "created"
        self._created_wall = time.time()
        self.first_spawn_mono: float | None = None  # [s] monotonic, when the first node was spawned
        self._write_status()

    # -- public API -----------------------------------------------------------------

    def start(self) -> None:
        """Spawn the nodes in start order, each once its dependencies are ready.

        Raises FleetStartError when a node cannot be spawned or a dependency ends
        before it is ready; use the supervisor as a context manager so that the
        nodes already running are stopped. Events go to the next poll().
        """
        if self._started:
            raise FleetStartError(f"fleet {self.spec.name}: start() called twice")
        self._started = True
        self._fleet_state = "starting"
        self._write_status()
        for n in self.spec.start_order():
            rec = self._nodes.get(n.id)
            if rec is None:
                continue
            if not self._wait_dependencies(rec) or self._stopping:
                return  # a stop was requested meanwhile
            if not self._spawn(rec):
                raise FleetStartError(f"fleet {self.spec.name}: node {n.id!r}: {rec.reason}")
        self._fleet_state = "running"
        self._write_status()

    def poll(self) -> list[NodeEvent]:
        """Non-blocking: reap, detect readiness and health timeouts, restart; return the events since last call.

        Performs a stop requested through request_stop() (e.g. by a signal handler).
        """
        if self._stop_request is not None and not self._stopping:
            return self.stop(self._stop_request)
        if not self._stopping:
            self._poll_once()
        return self._drain()

    def wait_ready(self, timeout_s: float | None = None) -> bool:
        """Poll until every node is ready (True), or one ended, a stop was requested, or time ran out."""
        limit = self.spec.health_timeout_s + 1.0 if timeout_s is None else timeout_s
        deadline = time.monotonic() + limit
        while time.monotonic() < deadline and not self._stopping and self._stop_request is None:
            self._poll_once()
            states = [r.state for r in self._nodes.values()]
            if all(s == "ready" for s in states):
                return True
            if any(s in _TERMINAL for s in states):
                return False
            time.sleep(POLL_INTERVAL_S)
        return False

    def request_stop(self, reason: str) -> None:
        """Only sets a flag, so it is safe in a signal handler; the next poll() stops the fleet."""
        if self._stop_request is None:
            self._stop_request = reason

    @property
    def stop_requested(self) -> bool:
        return self._stop_request is not None or self._stopping

    def stop(self, reason: str = "stop requested") -> list[NodeEvent]:
        """Stop every node in spec.stop_sequence(): SIGTERM its group, wait stop_grace_s, SIGKILL; reap.

        Idempotent: later (or re-entrant) calls return at once.
        """
        if self._stopping:
            return self._drain()
        self._stopping = True
        self.stop_reason = reason
        self._fleet_state = "stopping"
        self._write_status()
        log.info("fleet %s: stopping (%s)", self.spec.name, reason)
        try:
            for n in self.spec.stop_sequence():
                rec = self._nodes.get(n.id)
                if rec is not None:
                    self._stop_node(rec, reason)
        finally:
            self.kill_all()  # whatever an interrupted stop left behind
        return self._drain()

    def kill_all(self) -> None:
        """Emergency: SIGKILL every node's group at once and reap; no grace, no restarts."""
        self._stopping = True
        if self.stop_reason is None:
            self.stop_reason = "kill_all"
        for rec in self._nodes.values():
            if rec.proc is not None:
                signal_group(rec.proc.pid, signal.SIGKILL)
                self._killed_groups.add(rec.proc.pid)
        for rec in self._nodes.values():
            if rec.proc is not None:
                try:
                    rc = rec.proc.wait(timeout=REAP_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    log.error("node %s (pid %s) did not die after SIGKILL", rec.spec.id, rec.pid)
                    continue
                rec.proc = None
                rec.exit_code, rec.signal, why = exit_reason(rc)
                self._set(rec, "stopped", why, detail=f"kill_all ({self.stop_reason})")
            elif rec.state in ("pending", "restarting"):
                self._set(rec, "stopped", f"never started: {self.stop_reason}")
        # SIGKILL is asynchronous: make sure the groups' members (grandchildren too) are really gone.
        left = wait_groups_gone(self._killed_groups, REAP_TIMEOUT_S) if self._killed_groups else []
        self._killed_groups.clear()
        if left:
            log.error("fleet %s: processes still alive after SIGKILL: %s", self.spec.name, left)
        self._fleet_state = "stopped"
        self._write_status()

    def install_signal_handlers(
            self, signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)) -> Callable[[], None]:
        """Route the signals to request_stop(); returns a function restoring the previous handlers."""
        def handler(signum: int, _frame: object) -> None:
            self.request_stop(f"received {signal_name(signum)}")

        previous = {s: signal.signal(s, handler) for s in signals}

        def restore() -> None:
            for s, h in previous.items():
                signal.signal(s, h)

        return restore

    def ready_after_s(self) -> dict[str, float | None]:
        """Per node, seconds from its (latest) spawn to its ready file; None while not ready."""
        return {node_id: rec.ready_after_s for node_id, rec in self._nodes.items()}

    def pids(self) -> dict[str, int]:
        """Pid of every node that currently has a live (unreaped) process."""
        return {k: r.pid for k, r in self._nodes.items() if r.proc is not None and r.pid is not None}

    def states(self) -> dict[str, str]:
        return {k: r.state for k, r in self._nodes.items()}

    def status(self) -> dict[str, Any]:
        """What status.json holds."""
        nodes = {}
        for k, r in self._nodes.items():
            nodes[k] = {
                "kind": r.spec.kind, "host": r.spec.host, "state": r.state, "pid": r.pid, "pgid": r.pid,
                "started_by": r.started_by,
                "start_ticks": r.start_ticks, "started_at": _iso(r.started_wall), "started_unix": r.started_wall,
                "ready_after_s": r.ready_after_s, "exit_code": r.exit_code, "signal": r.signal,
                "reason": r.reason, "detail": r.detail, "last_failure": r.last_failure, "restarts": r.restarts,
                "max_restarts": r.spec.max_restarts, "restart": r.spec.restart, "log": str(r.log_path),
                "command": r.command,
            }
        return {
            "version": STATUS_VERSION, "fleet": self.spec.name, "robot": self.spec.robot,
            "state": self._fleet_state, "clock": self.spec.clock, "launcher_pid": self._pid,
            "launcher_start_ticks": self._pid_ticks, "run_dir": str(self.run_dir),
            "created_at": _iso(self._created_wall), "updated_at": _iso(time.time()),
            "stop_reason": self.stop_reason, "nodes": nodes,
        }

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        try:
            self.stop("exit" if exc_type is None else f"error: {exc_type.__name__}: {exc}")
        finally:
            self.kill_all()  # a no-op once stop() has reaped everything

    # -- internals ------------------------------------------------------------------

    def _drain(self) -> list[NodeEvent]:
        out, self._events = self._events, []
        return out

    def _set(self, rec: _Node, state: str, reason: str, detail: str = "") -> None:
        rec.state = state
        rec.reason = reason
        rec.detail = detail
        ev = NodeEvent(rec.spec.id, state, reason, rec.pid, rec.exit_code, rec.signal, rec.restarts, detail)
        self._events.append(ev)
        (log.warning if state in ("failed", "restarting") else log.info)("fleet %s: %s", self.spec.name, ev.message)
        self._note(rec, ev.message)
        self._write_status()

    def _note(self, rec: _Node, line: str) -> None:
        """Launcher lines in the node's log, so one file tells the node's whole story."""
        try:
            with open(rec.log_path, "a", encoding="utf-8") as f:
                f.write(f"[vhfi fleet {_iso(time.time())}] {line}\n")
        except OSError:
            pass

    def _write_status(self) -> None:
        try:
            write_status(self.run_dir, self.status())
        except OSError as exc:
            log.error("fleet %s: cannot write status: %s", self.spec.name, exc)

    def _deps_state(self, rec: _Node) -> tuple[bool, str | None]:
        """(all dependencies ready, id of a dependency that ended for good)."""
        ready = True
        for d in rec.spec.depends_on:
            dep = self._nodes.get(d)
            if dep is None:
                continue  # on another host
            if dep.state in _TERMINAL:
                return False, d
            ready = ready and dep.state == "ready"
        return ready, None

    def _wait_dependencies(self, rec: _Node) -> bool:
        while True:
            ready, dead = self._deps_state(rec)
            if dead is not None:
                dep = self._nodes[dead]
                self._set(rec, "failed", f"dependency {dead!r} {dep.state} before it was ready: {dep.reason}")
                raise FleetStartError(f"fleet {self.spec.name}: node {rec.spec.id!r} cannot start: "
                                      f"dependency {dead!r} {dep.state} ({dep.reason})")
            if ready:
                return True
            if self._stop_request is not None or self._stopping:
                return False
            self._poll_once()
            time.sleep(POLL_INTERVAL_S)

    def _spawn(self, rec: _Node) -> bool:
        node_id = rec.spec.id
        ready_path(self.run_dir, node_id).unlink(missing_ok=True)
        try:
            cmd = [str(c) for c in self._command_for(rec.spec)]
        except Exception as exc:  # the caller's mapping; report it as this node's failure
            self._set(rec, "failed", f"no command: {type(exc).__name__}: {exc}")
            return False
        if not cmd:
            self._set(rec, "failed", "no command: command_for returned an empty argv")
            return False
        env = dict(self._env)
        env.update({ENV_RUN_DIR: str(self.run_dir), ENV_NODE_ID: node_id, ENV_FLEET: self.spec.name,
                    ENV_LAUNCHER_PID: str(self._pid), "PYTHONUNBUFFERED": "1"})
        rec.command = cmd
        rec.exit_code = rec.signal = None
        self._note(rec, f"spawning (attempt {rec.restarts + 1}): {' '.join(cmd)}")
        try:
            rec.proc = self._spawner(cmd, env, rec.log_path)
        except (OSError, subprocess.SubprocessError) as exc:
            rec.proc = None
            self._set(rec, "failed", f"cannot start {cmd[0]!r}: {exc}")
            return False
        rec.pid = rec.proc.pid
        rec.started_by = getattr(rec.proc, "started_by", "exec")
        rec.start_ticks = start_ticks(rec.pid)
        rec.started_wall = time.time()
        rec.started_mono = time.monotonic()
        if self.first_spawn_mono is None:
            self.first_spawn_mono = rec.started_mono
        rec.ready_after_s = None
        self._set(rec, "starting", "spawned" if rec.restarts == 0 else f"restart {rec.restarts}/"
                  f"{rec.spec.max_restarts} after {rec.last_failure}")
        return True

    def _poll_once(self) -> None:
        now = time.monotonic()
        for rec in self._nodes.values():
            if rec.proc is not None:
                rc = rec.proc.poll()
                if rc is not None:
                    self._on_exit(rec, rc)
                    continue
            if rec.state == "starting":
                if ready_path(self.run_dir, rec.spec.id).exists():
                    rec.ready_after_s = round(now - rec.started_mono, 3)
                    self._set(rec, "ready", f"ready after {rec.ready_after_s:g} s")
                elif now - rec.started_mono > self.spec.health_timeout_s:
                    self._on_unhealthy(rec)
            elif rec.state == "restarting" and now >= rec.restart_at:
                ready, dead = self._deps_state(rec)
                if dead is not None:
                    self._set(rec, "failed", f"dependency {dead!r} {self._nodes[dead].state}; not restarted",
                              detail=f"last failure: {rec.last_failure}")
                elif ready:
                    rec.restarts += 1
                    self._spawn(rec)

    def _on_exit(self, rec: _Node, returncode: int, reason: str | None = None) -> None:
        rec.proc = None
        if rec.pid is not None:
            signal_group(rec.pid, signal.SIGKILL)  # its own children, if any, go with it
        ready_path(self.run_dir, rec.spec.id).unlink(missing_ok=True)
        rec.exit_code, rec.signal, why = exit_reason(returncode)
        why = reason or why
        failure = returncode != 0 or reason is not None
        if failure:
            rec.last_failure = why
        policy = rec.spec.restart
        wants = policy == "always" or (policy == "on-failure" and failure)
        if wants and rec.restarts < rec.spec.max_restarts and not self._stopping:
            delay = min(RESTART_BACKOFF_S * 2 ** rec.restarts, RESTART_BACKOFF_MAX_S)
            rec.restart_at = time.monotonic() + delay
            self._set(rec, "restarting", why,
                      detail=f"restart {rec.restarts + 1}/{rec.spec.max_restarts} in {delay:g} s")
        else:
            gave_up = f"gave up after {rec.restarts} restarts" if wants else ""
            self._set(rec, "failed" if failure else "exited", why, detail=gave_up)

    def _on_unhealthy(self, rec: _Node) -> None:
        # Never ready means it holds nothing worth a graceful shutdown (it was never armed).
        proc = rec.proc
        if proc is None:
            return
        signal_group(proc.pid, signal.SIGKILL)
        try:
            rc = proc.wait(timeout=REAP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            return  # retried on the next poll
        self._on_exit(rec, rc, reason=f"not ready within {self.spec.health_timeout_s:g} s")

    def _stop_node(self, rec: _Node, reason: str) -> None:
        if rec.state in ("pending", "restarting"):
            self._set(rec, "stopped", f"not running: {reason}")
            return
        proc = rec.proc
        if proc is None:
            return  # already ended; its group was killed when it was reaped
        grace = self.spec.stop_grace_s
        detail = ""
        rc = proc.poll()
        if rc is None:
            signal_group(proc.pid, signal.SIGTERM)
            try:
                rc = proc.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                signal_group(proc.pid, signal.SIGKILL)
                detail = f"SIGKILL after {grace:g} s grace"
                try:
                    rc = proc.wait(timeout=REAP_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    log.error("node %s (pid %s) did not die after SIGKILL", rec.spec.id, proc.pid)
                    return  # kill_all() retries
        signal_group(proc.pid, signal.SIGKILL)  # whatever else is left in its group
        self._killed_groups.add(proc.pid)  # stop() waits for its members to be gone
        rec.proc = None
        ready_path(self.run_dir, rec.spec.id).unlink(missing_ok=True)
        rec.exit_code, rec.signal, why = exit_reason(rc)
        self._set(rec, "stopped", f"{why}", detail=f"{reason}{'; ' + detail if detail else ''}")
