"""The readiness handshake: a node reports ready by creating `<run_dir>/ready/<node_id>`."""

from __future__ import annotations

import os
from pathlib import Path

ENV_RUN_DIR = "VHFI_RUN_DIR"
ENV_NODE_ID = "VHFI_NODE_ID"
ENV_FLEET = "VHFI_FLEET"
ENV_LAUNCHER_PID = "VHFI_LAUNCHER_PID"
READY_DIR = "ready"


def ready_path(run_dir: str | Path, node_id: str) -> Path:
    return Path(run_dir) / READY_DIR / node_id


def signal_ready(run_dir: str | Path | None = None, node_id: str | None = None, detail: str = "") -> Path | None:
    """Create the ready file (atomically); the defaults come from the launcher's environment.

    Returns None when the process was not started by a launcher (no VHFI_RUN_DIR),
    so a node can call this unconditionally.
    """
    run_dir = run_dir if run_dir is not None else os.environ.get(ENV_RUN_DIR)
    node_id = node_id if node_id is not None else os.environ.get(ENV_NODE_ID)
    if not run_dir or not node_id:
        return None
    path = ready_path(run_dir, node_id)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{node_id}.{os.getpid()}.tmp")
    tmp.write_text(f"{os.getpid()} {detail}\n", encoding="utf-8")
    os.replace(tmp, path)  # the launcher never sees a half-written file
    return path
