"""The launcher's error: a fleet that could not run to its end."""

from __future__ import annotations

from vhfi.schema.errors import VhfiError


class FleetRunError(VhfiError):
    """The fleet could not run to the end.

    `problem` says what went wrong and what to check; `where` is the fleet file or "fleet <name>" when the
    problem belongs to one; `nodes` holds the states of the nodes that caused it (node id -> state), if any.
    """

    def __init__(self, problem: str, *, where: str | None = None, nodes: dict[str, str] | None = None) -> None:
        self.problem = problem
        self.where = where
        self.nodes = dict(nodes or {})
        super().__init__(f"{where}: {problem}" if where else problem)
