"""Launchers on several machines: each runs its host's share, they start together, and they end together.

Every launcher holds a liveliness token `vhfi/<robot>/fleet/<host>/alive` once its own nodes are ready; all
of them say go when every host of the fleet file holds one. A launcher without the plant ends its run when
the plant's liveliness token goes away, because the plant's host decides when the run is over.
"""

from __future__ import annotations

import threading
import time

import zenoh

from vhfi.schema import liveliness_key, make_key

POLL_S = 0.2


class HostSync:
    def __init__(self, session: zenoh.Session, robot: str, host: str, hosts: tuple[str, ...]):
        self.session = session
        self.robot = robot
        self.host = host
        self.hosts = frozenset(hosts)
        self._plant_seen = threading.Event()
        self._plant_gone = threading.Event()
        self._token = None
        self._sub = session.liveliness().declare_subscriber(liveliness_key(robot, "plant", 0), self._on_plant,
                                                            history=True)  # fmt: skip

    def _on_plant(self, sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._plant_seen.set()
        elif self._plant_seen.is_set():
            self._plant_gone.set()

    def announce_ready(self) -> None:
        self._token = self.session.liveliness().declare_token(make_key(self.robot, "fleet", self.host, "alive"))

    def ready_hosts(self) -> set[str]:
        pattern = f"vhfi/{self.robot}/fleet/*/alive"
        return {str(r.ok.key_expr).split("/")[3] for r in self.session.liveliness().get(pattern, timeout=1.0)
                if r.ok is not None}  # fmt: skip

    def wait_all_ready(self, timeout_s: float, stop) -> set[str]:
        """Block until every host is ready (returns them all) or timeout/stop (returns those that were)."""
        deadline = time.monotonic() + timeout_s
        ready: set[str] = set()
        while time.monotonic() < deadline and not stop():
            ready = self.ready_hosts()
            if self.hosts <= ready:
                return ready
            time.sleep(POLL_S)
        return ready

    def run_over(self) -> bool:
        """The plant, on its host, has been seen and is gone."""
        return self._plant_gone.is_set()

    def close(self) -> None:
        if self._token is not None:
            self._token.undeclare()
        self._sub.undeclare()
