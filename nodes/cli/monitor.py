"""`vhfi monitor`: the dashboard on a terminal, the recording to a file, a report at the end."""

from __future__ import annotations

import json
import pathlib
import signal
import sys
import threading

from rich.console import Console

from vhfi.nodes.monitor.monitor import DEFAULT_CONNECT, run_monitor
from vhfi.nodes.monitor.screenshot import save_png


def cmd_monitor(args) -> int:
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()  # the main loop finalizes the recording

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    console = Console(stderr=True)
    connect, conf, robot = args.connect or [DEFAULT_CONNECT], None, args.robot
    if args.fleet:
        if args.connect:
            from vhfi.nodes.monitor.monitor import MonitorError

            raise MonitorError("--fleet takes the endpoints from the fleet file's host table; drop --connect")
        connect, conf, robot = _from_fleet_file(args)
    try:
        report = run_monitor(connect=connect, robot=robot, record=args.record,
                             duration_s=args.duration, live=console.is_terminal and not args.no_dashboard,
                             stop=stop, console=console, conf=conf)  # fmt: skip
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    view = report.pop("final_view")
    if args.screenshot:
        from vhfi.nodes.monitor.dashboard import render

        save_png(render(view, view_now_ns(view), f"vhfi monitor — {args.robot}"), pathlib.Path(args.screenshot))
    rec = report.get("recording")
    if rec:
        console.print(f"recorded {rec['messages']} messages on {rec['channels']} channels to {rec['path']}; "
                      f"{rec['missing_total']} missing by sequence number")  # fmt: skip
    if args.json:
        pathlib.Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(args.json).write_text(json.dumps(report, indent=2))
    elif not console.is_terminal:
        json.dump(report, sys.stdout, indent=2)
    return 0


def _from_fleet_file(args):
    """--fleet F --host LABEL: the watcher's endpoints and TLS identity from the fleet file's [hosts.LABEL]."""
    from vhfi.nodes.fleet.spec import FleetSpecError, load_fleet
    from vhfi.nodes.security.host_config import certs_dir_for, host_config

    spec = load_fleet(args.fleet)
    if args.host not in spec.hosts:
        raise FleetSpecError(spec.source, f"--host {args.host!r} has no [hosts.<label>] table; hosts: "
                             f"{sorted(spec.hosts)}")  # fmt: skip
    h = spec.hosts[args.host]
    connect = list(h.zenoh_connect) or [h.local_listen]
    conf = host_config(spec, args.host, "client", certs_dir_for(spec, args.certs))
    if not h.zenoh_connect:  # a host of the fleet watching itself: its router's loopback endpoint
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    return connect, conf, spec.robot


def view_now_ns(view) -> int:
    """The dashboard's 'now' for a screenshot: the newest arrival, so ages read as they did live."""
    return max((n.last_ns for n in view.nodes.values()), default=0)
