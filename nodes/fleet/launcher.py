"""`vhfi fleet up`: start a fleet file's nodes, run them, stop them in order, report.

fleet_up is the script; each step is a function of its own module or a method of FleetLaunch, whose fields
are the state the steps share: start_zygote, preflight, prepare_run_dir, start_router, sync_hosts,
serve_config, supervise, summarize.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import pathlib
import shutil
import time

import zenoh
from rich.console import Console

from vhfi.schema import fleet_config_key

from vhfi.nodes.dataplane.layout import run_root
from vhfi.nodes.fleet.errors import FleetRunError
from vhfi.nodes.fleet.hosts import HostSync
from vhfi.nodes.fleet.preflight import preflight
from vhfi.nodes.fleet.router import router_listen, start_router
from vhfi.nodes.fleet.run_files import (
    GO_MARGIN_S,
    NODE_ENV,
    node_command,
    prepare_run_dir,
    write_run_file,
)
from vhfi.nodes.fleet.spec import FleetSpec, launch_spec
from vhfi.nodes.fleet.summary import summarize
from vhfi.nodes.fleet.supervisor import Supervisor
from vhfi.nodes.fleet.tracking import prepare_tracking, tracking_summary
from vhfi.nodes.zygote.client import Zygote, start_zygote

# Re-exported: the CLI, bench and tests import them from here.
__all__ = ["fleet_up", "FleetRunError", "FleetLaunch", "GO_MARGIN_S", "NODE_ENV", "router_listen", "write_run_file"]

console = Console(stderr=True)

BOARD_EXIT_GRACE_S = 5.0
POLL_S = 0.05  # how often the launcher drains node events while the run goes on


def fleet_up(path: str, clock: str | None = None, duration_s: float | None = None, run_dir: str | None = None,
             host: str | None = None, quiet: bool = False, record: str | None = None,
             certs: str | None = None, zygote: Zygote | None = None) -> dict:  # fmt: skip
    """Run one fleet to the end of its duration and return the summary (the --json payload).

    record: also run a monitor node that records every message to this MCAP file.
    certs: the folder of `vhfi deploy certs` (else VHFI_CERTS, else the fleet file's [fleet] certs).
    zygote: a fork server the caller started (and closes) for this fleet (start_zygote), else one of its own.
    """
    spec = launch_spec(path, clock, duration_s, record)
    # Unwinds in reverse: queryable, host sync, router, shared memory, zygote.
    with contextlib.ExitStack() as cleanup:
        if zygote is None:
            # First, so that its warm-up runs while this process checks the fleet and opens the router.
            zygote = start_zygote(spec, host, run_dir, None if quiet else console.print)
            if zygote is not None:
                cleanup.enter_context(zygote)
        preflight(spec, host, certs, quiet)
        launch = FleetLaunch(spec, host, quiet, *prepare_run_dir(spec, run_dir, host), zygote=zygote)
        cleanup.callback(shutil.rmtree, run_root(launch.run_id), ignore_errors=True)
        launch.router = start_router(spec, host, certs)
        cleanup.callback(launch.router.close)
        launch.sync_hosts(cleanup)
        launch.serve_config(cleanup)
        launch.supervise()
    return launch.summarize()



@dataclasses.dataclass
class FleetLaunch:
    """One `vhfi fleet up` on this host: the state its steps share."""

    spec: FleetSpec
    host: str | None  # this host's label, None: the whole fleet here
    quiet: bool
    run_dir: pathlib.Path
    run_id: str
    started_s: float = dataclasses.field(default_factory=time.monotonic)  # [s] monotonic, after the run folder
    events: list[str] = dataclasses.field(default_factory=list)  # every supervisor event's message, in order
    router: zenoh.Session | None = None
    sync: HostSync | None = None  # several hosts: start together, end when the plant's host is done
    t_go_s: float | None = None  # [s] monotonic, when the go was said
    run_wall_s: float | None = None  # [s] from the go to the plant's end; None: the run never ended (an error)
    startup_s: float | None = None  # [s] from the first process started for the nodes (the zygote) to the go
    ready_s: dict[str, float | None] = dataclasses.field(default_factory=dict)  # per node: spawn to ready
    ended_by_plant_host: bool = False
    zygote: Zygote | None = None  # forks the nodes from a warm image; None: every node by exec

    @property
    def plant_here(self) -> bool:
        nodes = self.spec.nodes_for_host(self.host) if self.host else self.spec.nodes
        return any(n.kind == "plant" for n in nodes)

    def sync_hosts(self, cleanup: contextlib.ExitStack) -> None:
        if self.host in self.spec.hosts:
            self.sync = HostSync(self.router, self.spec.robot, self.host, self.spec.hosts_of_nodes())
            cleanup.callback(self.sync.close)

    def serve_config(self, cleanup: contextlib.ExitStack) -> None:
        """Late joiners (a monitor) ask the router what is running: run.json, as JSON."""
        run_json = (self.run_dir / "run.json").read_bytes()
        queryable = self.router.declare_queryable(fleet_config_key(self.spec.robot),
                                                  lambda query: query.reply(query.key_expr, run_json))  # fmt: skip
        cleanup.callback(queryable.undeclare)

    def supervise(self) -> None:
        """Start the nodes, wait until every host is ready, say go, run until the plant is done, stop in order."""
        env = {**os.environ, **NODE_ENV}
        if self.plant_here:
            prepare_tracking(self.spec.run)  # while the zygote warms up: the first spawn below waits for it
        spawner = self.zygote.spawn if self.zygote is not None else None
        with Supervisor(self.spec, node_command(self.run_dir), self.run_dir, env=env, host=self.host,
                        spawner=spawner) as sup:  # fmt: skip
            restore = sup.install_signal_handlers()
            try:
                self._start(sup)
                self.ready_s = sup.ready_after_s()
                self._go()
                first = sup.first_spawn_mono if self.zygote is None else self.zygote.started_mono
                self.startup_s = round(self.t_go_s - first, 3)
                self._run(sup)
                self._drain(sup)
                sup.stop("run finished")
                self._drain(sup)
            finally:
                restore()

    def summarize(self) -> dict:
        summary = summarize(self.run_dir, self.spec, self.events, self.run_wall_s)
        here = self.plant_here
        summary["tracking"] = tracking_summary(self.run_dir, self.spec.run, self.spec.duration_s) if here else None
        if not here:
            # The plant ran elsewhere: this host's run is complete when the plant's host ended it, not a signal here.
            summary["completed"] = self.ended_by_plant_host
            summary["host"] = self.host
        summary["launcher_wall_s"] = time.monotonic() - self.started_s
        summary["startup_s"] = self.startup_s
        # [s] the zygote's imports and compiled-loop loads, once for all nodes; None: every node by exec
        summary["zygote_warm_s"] = self.zygote.ready.get("ready") if self.zygote and self.zygote.ready else None
        summary["ready_s"] = self.ready_s
        (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
        return summary

    # The steps of supervise().

    def _start(self, sup: Supervisor) -> None:
        spec = self.spec
        sup.start()
        if not sup.wait_ready(spec.health_timeout_s):
            self._drain(sup)
            waiting = {k: v for k, v in sup.states().items() if v != "ready"}
            raise FleetRunError(f"nodes not ready within {spec.health_timeout_s} s: {waiting}",
                                where=f"fleet {spec.name}", nodes=waiting)  # fmt: skip
        if self.sync is not None:
            self.sync.announce_ready()
            ready = self.sync.wait_all_ready(spec.health_timeout_s, lambda: sup.stop_requested)
            if not self.sync.hosts <= ready:
                raise FleetRunError(f"host(s) {sorted(self.sync.hosts - ready)} not ready within "
                                    f"{spec.health_timeout_s} s (is `vhfi fleet up ... --host LABEL` running there, "
                                    "and can it reach this host?)", where=f"fleet {spec.name}")  # fmt: skip

    def _go(self) -> None:
        (self.run_dir / "go").write_text(str(time.time()))
        self.t_go_s = time.monotonic()
        if not self.quiet:
            console.print(f"fleet {self.spec.name}: {len(self.spec.nodes)} nodes ready, running "
                          f"{self.spec.duration_s:g} s ({self.spec.clock})")  # fmt: skip

    def _run(self, sup: Supervisor) -> None:
        """Until the plant's result is written, a stop is asked for, the plant's host ends the run, or the plant dies."""
        plant_result = self.run_dir / "results" / "plant.json"
        while not plant_result.exists():
            self._drain(sup)
            if sup.stop_requested or (not self.plant_here and self.sync is not None and self.sync.run_over()):
                break
            if sup.states().get("plant") in ("failed", "exited") and not plant_result.exists():
                self._await_boards_exit(sup, BOARD_EXIT_GRACE_S)  # the boards notice a dead plant on their own
                break
            time.sleep(POLL_S)
        self.run_wall_s = time.monotonic() - self.t_go_s
        self.ended_by_plant_host = self.sync is not None and self.sync.run_over() and not sup.stop_requested

    def _await_boards_exit(self, sup: Supervisor, grace_s: float) -> None:
        boards = [n.id for n in self.spec.nodes if n.kind == "board"]
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline:
            self._drain(sup)
            if all(sup.states().get(b) in ("exited", "failed", "stopped") for b in boards):
                return
            time.sleep(POLL_S)

    def _drain(self, sup: Supervisor) -> None:
        for event in sup.poll():
            self.events.append(event.message)
            if not self.quiet and event.state in ("failed", "exited", "restarting"):
                console.print(f"[yellow]{event.message}")
