"""A fleet run's folder: wiped and made, with the run.json every node reads its context from."""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import sys

from vhfi.nodes.fleet.spec import FleetSpec, thaw

# Same numerics everywhere, and no BLAS thread pools spinning on 2 cores.
NODE_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}

GO_MARGIN_S = 10.0
NODE_MODULE = "vhfi.nodes.node_main"  # every node's entry point


def node_command(run_dir: pathlib.Path):
    def command_for(node) -> list[str]:
        return [sys.executable, "-m", NODE_MODULE, "--run-dir", str(run_dir), "--node", node.id]

    return command_for


def run_dir_for(spec: FleetSpec, run_dir: str | None) -> pathlib.Path:
    """The run folder: the one given, else out/fleet/<fleet name>."""
    return pathlib.Path(run_dir or f"out/fleet/{spec.name}").resolve()


def prepare_run_dir(spec: FleetSpec, run_dir: str | None, host: str | None) -> tuple[pathlib.Path, str]:
    """(the run folder, the run id): the folder wiped and made again, holding run.json."""
    rd = run_dir_for(spec, run_dir)
    if rd.exists():
        shutil.rmtree(rd)
    rd.mkdir(parents=True)
    run_id = f"{spec.name}-{os.getpid()}"
    write_run_file(spec, rd, run_id, host)
    return rd, run_id


def write_run_file(spec: FleetSpec, run_dir: pathlib.Path, run_id: str, host: str | None = None) -> None:
    # Here, not at the top: the router module imports Zenoh and the TLS code, and the zygote's client (which
    # imports this module) should start the zygote before the launcher pays for those.
    from vhfi.nodes.fleet.router import node_connect

    meta = {
        "fleet": spec.name,
        "robot": spec.robot,
        "run_id": run_id,
        "clock": spec.clock,
        "duration_s": spec.duration_s,
        # A node waits for the go as long as the launcher may: the nodes it depends on, the rest of its host's
        # nodes, then the other hosts, each up to health_timeout_s.
        "go_timeout_s": 3 * spec.health_timeout_s + GO_MARGIN_S,
        "zenoh_connect": [node_connect(spec, host)],
        "zenoh_peer_listen": spec.hosts[host].peer_listen if host in spec.hosts else None,
        "run": resolved_run_table(spec),
        "nodes": {n.id: {"kind": n.kind, "host": n.host, "args": dict(n.args)} for n in spec.nodes},
    }
    (run_dir / "run.json").write_text(json.dumps(meta, indent=2))


def resolved_run_table(spec: FleetSpec) -> dict:
    """[run] with a relative policy_path made absolute: nodes may run from another folder (or host)."""
    run = thaw(spec.run)
    if isinstance(run.get("policy_path"), str) and not pathlib.Path(run["policy_path"]).is_absolute():
        run["policy_path"] = str(pathlib.Path(run["policy_path"]).resolve())
    return run
