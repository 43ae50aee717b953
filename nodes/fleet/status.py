"""The fleet's status file `<run_dir>/status.json`: atomic writes, and `vhfi fleet status` reading it."""

from __future__ import annotations

import io
import json
import os
import time
from pathlib import Path
from typing import Any

from vhfi.schema.errors import VhfiError

from vhfi.nodes.fleet.procs import pid_alive

STATUS_FILE = "status.json"
STATUS_VERSION = 1


class FleetStatusError(VhfiError, RuntimeError):
    """No readable status file in the run directory."""


def status_path(run_dir: str | Path) -> Path:
    return Path(run_dir) / STATUS_FILE


def write_status(run_dir: str | Path, status: dict[str, Any]) -> None:
    """Write tmp + os.replace, so a reader never sees a partial file."""
    path = status_path(run_dir)
    tmp = path.with_name(f".{STATUS_FILE}.{os.getpid()}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(status, f, indent=2, sort_keys=False)
        f.write("\n")
    os.replace(tmp, path)


def read_status(run_dir: str | Path) -> dict[str, Any]:
    """The last status the launcher wrote, with liveness checked now.

    Adds `launcher_alive` and, per node, `alive` (the pid exists, is not a zombie
    and is the same process the launcher started, so a reused pid does not count).
    """
    path = status_path(run_dir)
    try:
        status = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise FleetStatusError(f"{path}: no status file; is a fleet running with --run-dir {run_dir}?") from exc
    except (OSError, ValueError) as exc:
        raise FleetStatusError(f"{path}: unreadable status file: {exc}") from exc
    if not isinstance(status, dict) or not isinstance(status.get("nodes"), dict):
        raise FleetStatusError(f"{path}: not a fleet status file (expected an object with 'nodes')")
    status["launcher_alive"] = pid_alive(status.get("launcher_pid"), status.get("launcher_start_ticks"))
    for node in status["nodes"].values():
        node["alive"] = pid_alive(node.get("pid"), node.get("start_ticks"))
    status["checked_at"] = time.time()
    return status


def _reason(n: dict[str, Any]) -> str:
    text = str(n.get("reason") or "")
    if n.get("detail"):
        text += f" ({n['detail']})"
    if n.get("last_failure") and n["last_failure"] not in text:
        text += f"; last failure: {n['last_failure']}"
    return text


def format_status(status: dict[str, Any]) -> str:
    """A table for people; orphans (nodes alive with their launcher dead) are called out."""
    from rich.console import Console
    from rich.table import Table

    launcher = "alive" if status.get("launcher_alive") else "DEAD"
    title = (f"fleet {status.get('fleet', '?')} ({status.get('state', '?')}), "
             f"launcher pid {status.get('launcher_pid', '?')} {launcher}")
    table = Table(title=title, title_justify="left")
    for col in ("node", "kind", "host", "state", "pid", "alive", "restarts", "exit", "reason", "log"):
        table.add_column(col, no_wrap=col in ("node", "state", "pid"))
    for node_id, n in status.get("nodes", {}).items():
        if n.get("exit_code") is not None:
            exit_s = str(n["exit_code"])
        elif n.get("signal"):
            exit_s = str(n["signal"])
        else:
            exit_s = "-"
        alive = "-" if n.get("pid") is None else ("yes" if n.get("alive") else "no")
        table.add_row(node_id, str(n.get("kind", "")), str(n.get("host", "")), str(n.get("state", "")),
                      "-" if n.get("pid") is None else str(n["pid"]), alive, str(n.get("restarts", 0)),
                      exit_s, _reason(n), str(n.get("log", "")))
    buf = io.StringIO()
    Console(file=buf, width=160, color_system=None, force_terminal=False, markup=False).print(table)
    out = buf.getvalue()
    orphans = [k for k, n in status.get("nodes", {}).items() if n.get("alive")]
    if not status.get("launcher_alive") and orphans:
        out += f"WARNING: launcher is dead but nodes are alive: {', '.join(orphans)}\n"
    if status.get("stop_reason"):
        out += f"stop reason: {status['stop_reason']}\n"
    return out
