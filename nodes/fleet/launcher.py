"""`vhfi fleet up`: start a fleet file's nodes, run them, stop them in order, report."""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import sys
import time

import numpy as np
import zenoh
from rich.console import Console

from vhfi.dynamics.linearizer import RejectionRecord
from vhfi.schema import fleet_config_key
from vhfi.schema.errors import VhfiError

from vhfi.nodes.sched import requested_latency_us
from vhfi.nodes.dataplane.layout import run_root
from vhfi.nodes.context import run_config_from_table
from vhfi.nodes.sched import set_thread_command_path
from vhfi.nodes.security.certs import CA_KEY
from vhfi.nodes.security.host_config import certs_dir_for, host_config, host_tls_files
from vhfi.nodes.transport.config import make_config
from vhfi.nodes.fleet.hosts import HostSync
from vhfi.nodes.fleet.tracking import tracking_summary
from vhfi.nodes.fleet.spec import FleetSpec, thaw, load_fleet
from vhfi.nodes.fleet.supervisor import Supervisor

console = Console(stderr=True)

# Same numerics everywhere, and no BLAS thread pools spinning on 2 cores.
NODE_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


class FleetRunError(VhfiError):
    """The fleet could not run to the end; the message says which node and why."""


def node_command(run_dir: pathlib.Path):
    def command_for(node) -> list[str]:
        return [sys.executable, "-m", "vhfi.nodes.node_main", "--run-dir", str(run_dir), "--node", node.id]

    return command_for


def _resolved_run_table(spec: FleetSpec) -> dict:
    """[run] with a relative policy_path made absolute: nodes may run from another folder (or host)."""
    run = thaw(spec.run)
    if isinstance(run.get("policy_path"), str) and not pathlib.Path(run["policy_path"]).is_absolute():
        run["policy_path"] = str(pathlib.Path(run["policy_path"]).resolve())
    return run


GO_MARGIN_S = 10.0


def write_run_file(spec: FleetSpec, run_dir: pathlib.Path, run_id: str, host: str | None = None) -> None:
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
        "run": _resolved_run_table(spec),
        "nodes": {n.id: {"kind": n.kind, "host": n.host, "args": dict(n.args)} for n in spec.nodes},
    }
    (run_dir / "run.json").write_text(json.dumps(meta, indent=2))


def router_listen(spec: FleetSpec, host: str | None) -> list[str]:
    """This launcher's router: its host's endpoint and a loopback one for its own nodes, else the fleet's."""
    if host in spec.hosts:
        h = spec.hosts[host]
        return [h.zenoh_listen, h.local_listen]
    return [spec.zenoh_listen]


def node_connect(spec: FleetSpec, host: str | None) -> str:
    """Where this launcher's nodes join its router: on loopback, so they never need the host's TLS identity."""
    return spec.hosts[host].local_listen if host in spec.hosts else spec.zenoh_listen


def open_router(spec: FleetSpec, host: str | None, certs: str | None) -> zenoh.Session:
    listen = router_listen(spec, host)
    try:
        if host in spec.hosts:
            conf = host_config(spec, host, "router", certs_dir_for(spec, certs), listen=listen)
        else:
            conf = make_config("router", listen=listen)
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        extra = ""
        if host in spec.hosts:
            h = spec.hosts[host]
            extra = f"; its zenoh_config {h.zenoh_config}" if h.zenoh_config else ""
            extra += f"; certificates from {certs_dir_for(spec, certs)}" if h.uses_tls else ""
        raise FleetRunError(f"cannot start the router of {host or 'this fleet'} on {', '.join(listen)} (the fleet "
                            f"file's zenoh_listen{extra}): {exc}") from None  # fmt: skip


def fleet_up(path: str, clock: str | None = None, duration_s: float | None = None, run_dir: str | None = None,
             host: str | None = None, quiet: bool = False, record: str | None = None,
             certs: str | None = None) -> dict:  # fmt: skip
    """Run one fleet to the end of its duration and return the summary (the --json payload).

    record: also run a monitor node that records every message to this MCAP file.
    certs: the folder of `vhfi deploy certs` (else VHFI_CERTS, else the fleet file's [fleet] certs).
    """
    spec = load_fleet(path).with_overrides(clock=clock, duration_s=duration_s)
    if record is not None:
        spec = spec.with_monitor(record)
    if spec.hosts and host is not None and host not in spec.hosts:
        raise FleetRunError(f"{spec.source}: --host {host!r} has no [hosts.{host}] table; hosts: {sorted(spec.hosts)}")
    if host in spec.hosts and not spec.nodes_for_host(host):
        raise FleetRunError(f"{spec.source}: host {host!r} runs no nodes; watch the fleet from it with "
                            f"`vhfi monitor --fleet {spec.source} --host {host}`")  # fmt: skip
    if host in spec.hosts:
        _warn_unprotected(spec, host, quiet)
        certs_dir = certs_dir_for(spec, certs)
        if host_tls_files(spec, host, certs_dir) is not None and (certs_dir / CA_KEY).exists() and not quiet:
            console.print(f"[yellow]warning: the CA's private key {certs_dir / CA_KEY} is on this host; keep it "
                          "only where `vhfi deploy certs` runs")  # fmt: skip
    try:
        requested_latency_us()  # every node reads it; a bad value fails here, before anything starts
        run_config_from_table(thaw(spec.run), spec.duration_s)  # and so does a bad [run] table
    except (ValueError, VhfiError) as exc:
        raise FleetRunError(f"{spec.source}: {exc}") from None
    rd = pathlib.Path(run_dir or f"out/fleet/{spec.name}").resolve()
    if rd.exists():
        shutil.rmtree(rd)
    rd.mkdir(parents=True)
    run_id = f"{spec.name}-{os.getpid()}"
    write_run_file(spec, rd, run_id, host)
    env = {**os.environ, **NODE_ENV}
    events_log: list[str] = []
    started = time.monotonic()
    # The router relays command-path traffic: it must not queue behind the 40 kHz loops.
    set_thread_command_path(True)
    try:
        router = open_router(spec, host, certs)
    finally:
        set_thread_command_path(False)
    # Several hosts: start together, end when the plant's host is done.
    sync = HostSync(router, spec.robot, host, spec.hosts_of_nodes()) if host in spec.hosts else None
    plant_here = any(n.kind == "plant" for n in (spec.nodes_for_host(host) if host else spec.nodes))
    ended_by_plant_host = False
    # Late joiners (a monitor) ask here what is running: run.json, as JSON.
    run_json = (rd / "run.json").read_bytes()
    config = router.declare_queryable(fleet_config_key(spec.robot), lambda query: query.reply(query.key_expr, run_json))
    try:
        with Supervisor(spec, node_command(rd), rd, env=env, host=host) as sup:
            restore = sup.install_signal_handlers()
            try:
                sup.start()
                if not sup.wait_ready(spec.health_timeout_s):
                    _drain(sup, events_log, quiet)
                    raise FleetRunError(f"fleet {spec.name}: nodes not ready within {spec.health_timeout_s} s: "
                                        f"{ {k: v for k, v in sup.states().items() if v != 'ready'} }")  # fmt: skip
                if sync is not None:
                    sync.announce_ready()
                    ready = sync.wait_all_ready(spec.health_timeout_s, lambda: sup.stop_requested)
                    if not sync.hosts <= ready:
                        raise FleetRunError(f"fleet {spec.name}: host(s) {sorted(sync.hosts - ready)} not ready within "
                                            f"{spec.health_timeout_s} s (is `vhfi fleet up ... --host LABEL` running "
                                            "there, and can it reach this host?)")  # fmt: skip
                (rd / "go").write_text(str(time.time()))
                t_go = time.monotonic()
                if not quiet:
                    console.print(f"fleet {spec.name}: {len(spec.nodes)} nodes ready, running {spec.duration_s:g} s "
                                  f"({spec.clock})")  # fmt: skip
                while not (rd / "results" / "plant.json").exists():
                    _drain(sup, events_log, quiet)
                    if sup.stop_requested or (not plant_here and sync is not None and sync.run_over()):
                        break
                    if sup.states().get("plant") in ("failed", "exited") and not (rd / "results" / "plant.json").exists():
                        # The boards notice a dead plant on their own; give them the time to.
                        _await_boards_exit(sup, spec, events_log, quiet, BOARD_EXIT_GRACE_S)
                        break
                    time.sleep(0.05)
                run_wall_s = time.monotonic() - t_go
                ended_by_plant_host = sync is not None and sync.run_over() and not sup.stop_requested
                _drain(sup, events_log, quiet)
                sup.stop("run finished")
                _drain(sup, events_log, quiet)
            finally:
                restore()
    finally:
        config.undeclare()
        if sync is not None:
            sync.close()
        router.close()
        shutil.rmtree(run_root(run_id), ignore_errors=True)
    summary = summarize(rd, spec, events_log, run_wall_s if "run_wall_s" in locals() else None)
    summary["tracking"] = tracking_summary(rd, spec.run, spec.duration_s) if plant_here else None
    if not plant_here:
        # The plant ran elsewhere: this host's run is complete when the plant's host ended it, not a signal here.
        summary["completed"] = ended_by_plant_host
        summary["host"] = host
    summary["launcher_wall_s"] = time.monotonic() - started
    (rd / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


BOARD_EXIT_GRACE_S = 5.0


def _warn_unprotected(spec: FleetSpec, host: str, quiet: bool) -> None:
    """Say so when this host's share runs without the protections of docs/security.md."""
    h = spec.hosts[host]
    warnings = []
    if not h.uses_tls:
        warnings.append(f"[hosts.{host}] links to the other hosts are plain TCP: anyone on the network can join "
                        "and command the boards; use tls/ endpoints and `vhfi deploy certs`")  # fmt: skip
    if h.zenoh_config is None:
        warnings.append(f"[hosts.{host}] has no zenoh_config: its router applies no access control")
    if not (h.peer_listen.startswith("tcp/127.") or h.peer_listen.startswith("tcp/[::1]")):
        warnings.append(f"[hosts.{host}] peer_listen {h.peer_listen} lets other machines link to this host's "
                        "nodes directly, past its router's access control")  # fmt: skip
    for w in warnings:
        if not quiet:
            console.print(f"[yellow]warning: {w}")


def _await_boards_exit(sup: Supervisor, spec: FleetSpec, events_log: list[str], quiet: bool, grace_s: float) -> None:
    boards = [n.id for n in spec.nodes if n.kind == "board"]
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline:
        _drain(sup, events_log, quiet)
        if all(sup.states().get(b) in ("exited", "failed", "stopped") for b in boards):
            return
        time.sleep(0.05)


def _drain(sup: Supervisor, events_log: list[str], quiet: bool) -> None:
    for event in sup.poll():
        events_log.append(event.message)
        if not quiet and event.state in ("failed", "exited", "restarting"):
            console.print(f"[yellow]{event.message}")


def summarize(rd: pathlib.Path, spec: FleetSpec, events: list[str], run_wall_s: float | None) -> dict:
    results = {}
    for f in sorted((rd / "results").glob("*.json")):
        results[f.stem] = json.loads(f.read_text())
    plant = results.get("plant", {})
    boards = {k: v for k, v in results.items() if v.get("kind") == "board"}
    lat = np.concatenate([np.asarray(b.get("latency_us", [])) for b in boards.values()]) if boards else np.zeros(0)
    latency = None
    if spec.clock == "realtime" and lat.size:
        p50, p99, p999 = np.percentile(lat, [50, 99, 99.9])
        latency = {"p50": float(p50), "p99": float(p99), "p999": float(p999), "samples": int(lat.size)}
    return {
        "fleet": spec.name,
        "clock": spec.clock,
        "duration_s": spec.duration_s,
        "completed": bool(plant) and not plant.get("stopped_early", True),
        "rtf": plant.get("rtf"),
        "trajectory_sha256": plant.get("trajectory_sha256"),
        "latency_us": latency,
        "overruns": plant.get("overruns"),
        "time_dilation": plant.get("time_dilation"),
        "cpu_s": {k: v.get("cpu_s") for k, v in results.items()},
        "recording": results.get("monitor", {}).get("recording"),
        # Linearizations refused (a withheld law sent instead), counted once, by the linearizer: the controller
        # forwards its own refusals to it (Linearization.withheld).
        **RejectionRecord.from_dict(results.get("linearizer", {})).as_dict(),
        "boards": {k: {f: v.get(f) for f in ("mode", "safe_reason", "safe_tick", "laws_applied", "exit_reason", "health")}
                   for k, v in boards.items()},  # fmt: skip
        "events": events,
        "run_wall_s": run_wall_s,
        "run_dir": str(rd),
    }
