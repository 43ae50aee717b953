"""`vhfi fleet up` and `vhfi fleet status`."""

from __future__ import annotations

import contextlib
import json
import pathlib

from rich.console import Console
from rich.table import Table

from vhfi.nodes.cli.tables import show_table
from vhfi.nodes.fleet.spec import launch_spec
from vhfi.nodes.fleet.status import format_status, read_status
from vhfi.nodes.zygote.client import start_zygote


def cmd_fleet(args) -> int:
    if args.fleet_command == "status":
        return _status(args)
    # The zygote first: it imports and loads the nodes' compiled loops while this process imports the launcher.
    spec = launch_spec(args.fleet_file, args.clock, args.duration, args.record)
    say = Console(stderr=True).print
    with start_zygote(spec, args.host, args.run_dir, say) or contextlib.nullcontext() as zygote:
        from vhfi.nodes.fleet.launcher import fleet_up

        summary = fleet_up(args.fleet_file, clock=args.clock, duration_s=args.duration, run_dir=args.run_dir,
                           host=args.host, record=args.record, certs=args.certs, zygote=zygote)  # fmt: skip
    table = Table(title=f"fleet {summary['fleet']} ({summary['clock']})")
    table.add_column("figure")
    table.add_column("value", justify="right")
    table.add_row("completed", str(summary["completed"]))
    table.add_row("rtf", f"{summary['rtf']:.3f}" if summary["rtf"] else "-")
    table.add_row("trajectory_sha256", (summary["trajectory_sha256"] or "-")[:16] + "…")
    if summary["latency_us"]:
        lat = summary["latency_us"]
        table.add_row("latency p50/p99/p99.9 [µs]", f"{lat['p50']:.0f} / {lat['p99']:.0f} / {lat['p999']:.0f}")
    table.add_row("overruns", str(summary["overruns"]))
    mpc = summary.get("mpc")
    if mpc:
        table.add_row("mpc solve p50/p99 [µs], overruns, failures",
                      f"{mpc['mpc_solve_us_p50']:.0f} / {mpc['mpc_solve_us_p99']:.0f}, {mpc['mpc_overruns']}, "
                      f"{mpc['mpc_failures']}")  # fmt: skip
    tracking = summary.get("tracking") or {}
    if "pos_err_mm" in tracking:
        err = tracking["pos_err_mm"]
        table.add_row("foot error p50/p95 [mm]", f"{err['p50']:.2f} / {err['p95']:.2f}")
    if "attitude_err_deg" in tracking:  # a floating robot
        err = tracking["attitude_err_deg"]
        table.add_row("attitude error p50/p95 [°]", f"{err['p50']:.2f} / {err['p95']:.2f}")
    for name, board in summary["boards"].items():
        table.add_row(name, f"{board['mode']} {board['safe_reason'] or ''} laws={board['laws_applied']}")
    for name, cpu in summary["cpu_s"].items():
        table.add_row(f"cpu {name} [s]", f"{cpu:.2f}" if cpu is not None else "-")
    split = summary.get("cpu_split_s")
    if split:  # docs/fleet.md, "How it scales with cores"
        table.add_row("cpu 40 kHz loops / command path [s]", f"{split['hot_loops']:.2f} / {split['command_path']:.2f}")
    if summary.get("startup_s") is not None:
        table.add_row("startup [s]", f"{summary['startup_s']:.2f}")
    show_table(table)
    if summary.get("realtime_warning"):
        Console(stderr=True).print(f"[yellow]{summary['realtime_warning']}")
    # Starts and clean exits are in the logs; say here only what went wrong.
    for line in summary["events"]:
        if any(word in line for word in ("killed", "failed", "restart", "not ready")) or (
            "exit code" in line and "exit code 0" not in line
        ):
            Console(stderr=True).print(f"[yellow]{line}")
    if args.json:
        path = pathlib.Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(summary, indent=2))
    return 0 if summary["completed"] else 1


def _status(args) -> int:
    run_dir = args.run_dir
    if run_dir is None:
        candidates = sorted(pathlib.Path("out/fleet").glob("*/status.json"), key=lambda p: p.stat().st_mtime)
        if not candidates:
            Console(stderr=True).print("no fleet has run here yet (out/fleet/*/status.json); pass a run directory")
            return 2
        run_dir = candidates[-1].parent
    status = read_status(run_dir)
    print(format_status(status))
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(status, indent=2))
    return 0
