"""`vhfi monitor`: a read-only Zenoh session on a fleet, a live dashboard, and an optional MCAP recording.

Zenoh's callbacks only queue (key, payload, receive time); the main thread
takes what arrived every BATCH_PERIOD_S (never woken per message), decodes,
records and updates the view, and redraws a few times a second.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time

import zenoh

from vhfi.dynamics.robot import robot_of
from vhfi.dynamics.robot_file import is_built_in_robot
from vhfi.schema import fleet_config_key
from vhfi.schema.errors import VhfiError

from vhfi.nodes.transport.config import make_config
from vhfi.nodes.monitor.dashboard import render
from vhfi.nodes.monitor.jsonwire import WireRejected
from vhfi.nodes.monitor.readonly import ReadOnlySession
from vhfi.nodes.monitor.recorder import McapRecorder
from vhfi.nodes.monitor.typedwire import to_json_record
from vhfi.nodes.monitor.view import FleetView, FootTracker, Tally, run_robot

log = logging.getLogger("vhfi.monitor")

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"  # deploy/bolt-id.toml's zenoh_listen
REDRAW_HZ = 4.0
BATCH_PERIOD_S = 0.02  # [s] the main thread handles what arrived in this long at once
CONFIG_QUERY_TIMEOUT_S = 2.0
DATA, ALIVE, GONE = "data", "alive", "gone"  # what an arrival is


class MonitorError(VhfiError):
    """The monitor could not start: the message says what and what was expected."""


def _floating(run_table: dict) -> bool:
    """Whether the fleet's robot stands on the ground (no foot circles to track: the IMU's table instead)."""
    try:
        return run_robot(run_table).floating
    except Exception:  # noqa: BLE001 - unreadable here: FootTracker says so
        return False


def open_monitor_session(connect: list[str], conf: zenoh.Config | None = None) -> ReadOnlySession:
    """A client session to the fleet's router: the monitor joins no peer mesh and can publish nothing.

    conf: a ready config (a laptop's TLS identity, from its fleet file's host table); else plain `connect`.
    """
    try:
        return ReadOnlySession(zenoh.open(conf if conf is not None else make_config("client", connect=connect)))
    except zenoh.ZError as exc:
        raise MonitorError(f"cannot reach the fleet at {', '.join(connect)}: {exc}; expected a running "
                           "`vhfi fleet up` (or its router) there, see --connect") from None  # fmt: skip


def fetch_fleet_config(session: ReadOnlySession, robot: str) -> dict | None:
    """run.json of the running fleet, from the launcher's queryable; None if nobody answers."""
    for reply in session.get(fleet_config_key(robot), timeout=CONFIG_QUERY_TIMEOUT_S):
        if reply.ok is not None:
            try:
                return json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                log.warning("the fleet's config reply is not JSON; running without it")
    return None


class Monitor:
    def __init__(self, session: ReadOnlySession, robot: str = "bolt", record: str | None = None,
                 dashboard: bool = True):
        """dashboard: keep the FleetView a dashboard draws; False counts messages only (view.Tally)."""
        self.session = session
        self.robot = robot
        self.arrivals: queue.SimpleQueue = queue.SimpleQueue()
        self.config = fetch_fleet_config(session, robot)
        tracker = None
        if self.config is not None and dashboard and not _floating(self.config.get("run", {})):
            try:
                tracker = FootTracker(self.config.get("run", {}))
            except Exception as exc:  # noqa: BLE001 - the view works without a foot error
                log.warning("no foot tracking error: %s", exc)
        robot_file = robot_of(robot) if is_built_in_robot(robot) else None  # None: sized by what arrives
        if self.config is not None and isinstance(self.config.get("run"), dict):
            try:
                robot_file = run_robot(self.config["run"])
            except Exception as exc:  # noqa: BLE001 - a robot file this host cannot read: the view sizes itself
                log.warning("the fleet's robot file is unreadable here (%s); the view takes its size from the "
                            "boards' states", exc)  # fmt: skip
        self.view = FleetView(foot_tracker=tracker, robot=robot_file) if dashboard else Tally()
        self.recorder = McapRecorder(record, metadata=self.config) if record else None
        self.busy_first: tuple[float, float] | None = None  # (process CPU s, wall s) at the first arrival
        self.busy_last: tuple[float, float] | None = None
        pattern = f"vhfi/{robot}/**"
        self._subs = [
            session.declare_subscriber(pattern, self._on_sample),
            session.liveliness().declare_subscriber(pattern, self._on_token, history=True),
        ]

    def _on_sample(self, sample) -> None:
        self.arrivals.put((DATA, str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))

    def _on_token(self, sample) -> None:
        self.arrivals.put((ALIVE if sample.kind == zenoh.SampleKind.PUT else GONE, str(sample.key_expr), b"", 0))

    def pump(self, budget_s: float) -> int:
        """Handle arrivals for at most budget_s; returns how many. The recording is flushed on time even when idle."""
        n = self._handle_arrivals(budget_s)
        if self.recorder is not None:
            self.recorder.flush_if_due()
        return n

    def _handle_arrivals(self, budget_s: float) -> int:
        deadline = time.monotonic() + budget_s
        n = 0
        clock_due = False  # data handled since the cost clock was last read
        while True:
            try:
                what, key, payload, recv_ns = self.arrivals.get_nowait()
            except queue.Empty:
                if clock_due:  # read once per batch: the process CPU clock is a system call
                    self._busy_clock()
                    clock_due = False
                left = deadline - time.monotonic()
                if left <= 0:
                    return n
                # Sleep, then take the batch: a blocking get would wake this thread for every message.
                time.sleep(min(BATCH_PERIOD_S, left))
                continue
            n += 1
            if what != DATA:
                self.view.liveliness(key, alive=what == ALIVE)
                continue
            if self.busy_first is None:
                self._busy_clock()
            clock_due = True
            if self.recorder is not None:
                self.view.add(key, self.recorder.record(key, payload, recv_ns), recv_ns)
            else:
                try:
                    msg = to_json_record(payload)
                except WireRejected:
                    msg = None
                self.view.add(key, msg, recv_ns)
            if time.monotonic() >= deadline:
                self._busy_clock()
                return n

    def _busy_clock(self) -> None:
        # The cost figure covers first to last arrival, not the waits before and after the traffic.
        now = (time.process_time(), time.perf_counter())
        if self.busy_first is None:
            self.busy_first = now
        self.busy_last = now

    def busy_report(self) -> dict:
        if self.busy_first is None:
            return cpu_report(0.0, 0.0, 0)
        return cpu_report(self.busy_last[0] - self.busy_first[0], self.busy_last[1] - self.busy_first[1],
                          self.view.messages)  # fmt: skip

    def close(self) -> dict:
        for sub in self._subs:
            sub.undeclare()
        while self.pump(0.0):  # what arrived before the undeclare is recorded too
            pass
        report = {"messages": self.view.messages, "undecodable": self.view.undecodable,
                  "fleet_config": self.config is not None}  # fmt: skip
        if self.recorder is not None:
            report["recording"] = self.recorder.close()
        return report


def cpu_report(cpu_s: float, wall_s: float, messages: int) -> dict:
    """The monitor's own cost: process CPU (Zenoh's threads included) over a stretch of wall time."""
    return {"loop_cpu_s": cpu_s, "loop_wall_s": wall_s, "cpu_pct": 100.0 * cpu_s / wall_s if wall_s > 0 else None,
            "messages_per_s": messages / wall_s if wall_s > 0 else None,
            "cpu_us_per_message": 1e6 * cpu_s / messages if messages else None}  # fmt: skip


def run_monitor(connect: list[str] | None = None, robot: str = "bolt", record: str | None = None,
                duration_s: float | None = None, live: bool = True, stop: threading.Event | None = None,
                console=None, conf: zenoh.Config | None = None) -> dict:  # fmt: skip
    """Watch (and record) until duration_s has passed or stop is set; returns the report."""
    from rich.live import Live

    stop = stop or threading.Event()
    session = open_monitor_session(connect or [DEFAULT_CONNECT], conf)
    try:
        mon = Monitor(session, robot=robot, record=record)
        t_end = None if duration_s is None else time.monotonic() + duration_s
        title = f"vhfi monitor — {robot} via {', '.join(connect or [DEFAULT_CONNECT])}"
        live_ctx = Live(render(mon.view, time.time_ns(), title), console=console, refresh_per_second=REDRAW_HZ,
                        auto_refresh=False, transient=False) if live else None  # fmt: skip
        if live_ctx is not None:
            live_ctx.start()
        try:
            while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
                mon.pump(1.0 / REDRAW_HZ)
                mon.view.sample_for_display()
                if live_ctx is not None:
                    live_ctx.update(render(mon.view, time.time_ns(), title), refresh=True)
        finally:
            if live_ctx is not None:
                live_ctx.stop()
            report = mon.close()
            report.update(mon.busy_report())
            report["final_view"] = mon.view
    finally:
        session.close()
    return report
