"""What every fleet node shares: its context from run.json, Zenoh session, readiness, stop."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import pathlib
import signal
import threading
import time
from collections.abc import Mapping

import zenoh

from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.run_config import RunConfig

from vhfi.nodes.sched import set_thread_command_path
from vhfi.nodes.transport.config import make_config

log = logging.getLogger("vhfi.node")

# The sender name of the fleet's linearizer: the only node a board takes laws and arm commands from.
LINEARIZER_SENDER = "linearizer"


def first_seq() -> int:
    """Where a publisher's seq starts: wall-clock µs, so a restarted node is never 'stale'."""
    return time.time_ns() // 1000


def run_config_from_table(table: Mapping, duration_s: float) -> RunConfig:
    """The [run] table of a fleet file (run.json's "run") as a RunConfig: its keys are RunConfig's fields, its
    [run.safety] sets the boards' watchdog (e.g. law_timeout_s for a slow link), and an unknown key is an error
    that names the valid ones. The parser is RunConfig.from_table, generated from the fields."""
    return RunConfig.from_table(table, duration_s)


@dataclasses.dataclass
class NodeContext:
    run_dir: pathlib.Path
    node_id: str
    kind: str
    args: dict
    robot: str
    run_id: str
    clock: str
    duration_s: float
    run: RunConfig
    zenoh_connect: list[str]
    zenoh_peer_listen: str | None = None  # None: loopback (zenoh_config.PEER_LISTEN_DEFAULT)
    go_timeout_s: float = 60.0  # [s] from the node's ready to the launcher's go; run.json sets it
    stop_event: threading.Event = dataclasses.field(default_factory=threading.Event)
    callback_error: BaseException | None = None

    @classmethod
    def from_argv(cls, argv=None) -> "NodeContext":
        parser = argparse.ArgumentParser(description="one vhfi fleet node")
        parser.add_argument("--run-dir", required=True)
        parser.add_argument("--node", required=True)
        args = parser.parse_args(argv)
        run_dir = pathlib.Path(args.run_dir)
        meta = json.loads((run_dir / "run.json").read_text())
        if args.node not in meta["nodes"]:
            raise ConfigError(f"node {args.node!r} is not in {run_dir / 'run.json'}; nodes: {sorted(meta['nodes'])}",
                              field="--node", value=args.node, expected=f"one of {sorted(meta['nodes'])}")  # fmt: skip
        node = meta["nodes"][args.node]
        return cls(
            run_dir=run_dir,
            node_id=args.node,
            kind=node["kind"],
            args=dict(node.get("args", {})),
            robot=meta["robot"],
            run_id=meta["run_id"],
            clock=meta["clock"],
            duration_s=float(meta["duration_s"]),
            run=run_config_from_table(meta["run"], float(meta["duration_s"])),
            zenoh_connect=list(meta["zenoh_connect"]),
            zenoh_peer_listen=meta.get("zenoh_peer_listen"),
            go_timeout_s=float(meta.get("go_timeout_s", 60.0)),
        )

    def open_session(self) -> zenoh.Session:
        """Open the node's session; its I/O threads run on the command path's priority."""
        policy = os.sched_getscheduler(0)
        set_thread_command_path(True)
        try:
            listen = [self.zenoh_peer_listen] if self.zenoh_peer_listen else None
            return zenoh.open(make_config("peer", connect=self.zenoh_connect, listen=listen))
        finally:
            if policy == os.SCHED_OTHER:
                set_thread_command_path(False)

    def install_signal_handlers(self, on_stop=None) -> None:
        def handler(signum, frame):
            log.info("%s: signal %s, stopping", self.node_id, signal.Signals(signum).name)
            self.stop_event.set()
            if on_stop is not None:
                on_stop()

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)

    def in_callback(self, fn):
        """fn wrapped for a Zenoh callback. zenoh-python runs callbacks on a thread of its own, where an
        exception would only be printed: the node would keep its liveliness token and send nothing. Here
        it stops the node instead, and raise_callback_error() then fails it, for its restart policy."""

        def guarded(*args):
            try:
                fn(*args)
            except Exception as exc:  # noqa: BLE001 - re-raised on the main thread
                if self.callback_error is None:
                    self.callback_error = exc
                    log.exception("%s: a callback failed; stopping", self.node_id)
                self.stop_event.set()

        return guarded

    def raise_callback_error(self) -> None:
        if self.callback_error is not None:
            raise self.callback_error

    def mark_ready(self) -> None:
        ready = self.run_dir / "ready"
        ready.mkdir(parents=True, exist_ok=True)
        (ready / self.node_id).write_text(str(os.getpid()))

    @property
    def go_path(self) -> pathlib.Path:
        """The launcher's go: this file exists from the moment every node may run."""
        return self.run_dir / "go"

    def wait_go(self) -> bool:
        """Block until the launcher says every node is ready (run_dir/go), at most go_timeout_s."""
        deadline = time.monotonic() + self.go_timeout_s
        while not self.go_path.exists():
            if self.stop_event.is_set() or time.monotonic() > deadline:
                return False
            time.sleep(0.005)
        self.cpu_at_go_s = time.process_time()
        return True

    def write_result(self, payload: dict) -> None:
        results = self.run_dir / "results"
        results.mkdir(parents=True, exist_ok=True)
        cpu = time.process_time()
        payload = {"node": self.node_id, "kind": self.kind, "cpu_s": cpu,
                   "run_cpu_s": cpu - getattr(self, "cpu_at_go_s", 0.0), **payload}  # fmt: skip
        tmp = results / f"{self.node_id}.json.tmp"
        tmp.write_text(json.dumps(payload, indent=2))
        os.replace(tmp, results / f"{self.node_id}.json")


def setup_logging(node_id: str) -> None:
    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s {node_id} %(levelname)s %(name)s: %(message)s")
