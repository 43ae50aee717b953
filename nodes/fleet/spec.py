"""The declarative fleet file (TOML, in the manner of a dora dataflow), validated on load.

Longer than 300 lines by choice: this is the fleet file's one schema, its types and the checks that
define them, which a reader wants on one page. The generic typed field readers are in toml_fields.py.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from vhfi.schema.errors import KeyExprError
from vhfi.schema.keys import check_name
from vhfi.schema.rules import is_finite_positive, is_int

from vhfi.nodes.fleet.toml_fields import (
    FleetSpecError,
    check_known,
    check_required,
    choice,
    freeze,
    integer,
    pattern,
    positive,
    string,
    thaw,
    tname,
)

KINDS: tuple[str, ...] = ("plant", "board", "imu", "controller", "linearizer", "monitor")
RESTART_POLICIES: tuple[str, ...] = ("never", "on-failure", "always")
CLOCKS: tuple[str, ...] = ("lockstep", "realtime")

TOP_LEVEL_TABLES: tuple[str, ...] = ("fleet", "run", "node", "hosts")
HOST_FIELDS: tuple[str, ...] = ("zenoh_listen", "zenoh_connect", "peer_listen", "zenoh_config", "local_listen")
LOCAL_LISTEN_DEFAULT = "tcp/127.0.0.1:7446"
FLEET_FIELDS: tuple[str, ...] = (
    "name", "robot", "clock", "duration_s", "health_timeout_s", "stop_grace_s", "zenoh_listen", "certs",
)
NODE_FIELDS: tuple[str, ...] = (
    "id", "kind", "host", "restart", "max_restarts", "stop_order", "depends_on", "args",
)
FLEET_REQUIRED: tuple[str, ...] = ("name", "robot")
NODE_REQUIRED: tuple[str, ...] = ("id", "kind")

DEFAULT_HOST = "local"
# Nodes without a stop_order stop after every node that has a smaller, explicit one.
DEFAULT_STOP_ORDER = 100

_FLEET_NAME = re.compile(r"[a-z0-9-]+")
_NODE_ID = re.compile(r"[a-z0-9_-]+")


@dataclass(frozen=True)
class NodeSpec:
    """One node of the fleet: what to run, where, and how to supervise it."""

    id: str
    kind: str
    host: str = DEFAULT_HOST
    restart: str = "never"
    max_restarts: int = 3
    stop_order: int = DEFAULT_STOP_ORDER
    depends_on: tuple[str, ...] = ()
    args: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}), hash=False)

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-serialisable copy (args thawed)."""
        return {f.name: thaw(getattr(self, f.name)) for f in dataclasses.fields(self)}


@dataclass(frozen=True)
class HostSpec:
    """Where one machine's share of the fleet meets the others, from the fleet file's [hosts.<label>]."""

    label: str
    zenoh_listen: str | None  # this host's router (its launcher's), e.g. tls/10.0.0.2:7447; None: runs no router
    zenoh_connect: tuple[str, ...] = ()  # the other hosts' routers it joins
    peer_listen: str = "tcp/127.0.0.1:0"  # where this host's nodes accept their peers' direct links
    zenoh_config: Path | None = None  # the host's Zenoh json5 (TLS options, access control), absolute
    local_listen: str = LOCAL_LISTEN_DEFAULT  # where this host's own nodes reach its router (loopback, no TLS)

    @property
    def uses_tls(self) -> bool:
        return any(ep.startswith("tls/") for ep in (self.zenoh_listen or "", *self.zenoh_connect))

    def endpoints(self) -> tuple[str, ...]:
        """Everywhere this host is reached at or reaches out to."""
        return ((self.zenoh_listen,) if self.zenoh_listen else ()) + self.zenoh_connect


@dataclass(frozen=True)
class FleetSpec:
    """A whole fleet file; `nodes` keep the file's order."""

    name: str
    robot: str
    nodes: tuple[NodeSpec, ...]
    clock: str = "lockstep"
    duration_s: float = 5.0  # [s] of simulated (lockstep) or wall (realtime) time
    health_timeout_s: float = 10.0  # [s] from spawn to the ready file
    stop_grace_s: float = 2.0  # [s] between SIGTERM and SIGKILL
    zenoh_listen: str = "tcp/127.0.0.1:7447"
    run: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}), hash=False)
    source: str = "<fleet>"  # the file it came from, for error messages
    hosts: Mapping[str, HostSpec] = field(default_factory=lambda: MappingProxyType({}), hash=False)
    certs: Path | None = None  # the folder `vhfi deploy certs` wrote (absolute); VHFI_CERTS or --certs override it

    def node(self, node_id: str) -> NodeSpec:
        for n in self.nodes:
            if n.id == node_id:
                return n
        raise FleetSpecError(self.source, f"no node {node_id!r}; nodes: {', '.join(self.node_ids())}")

    def node_ids(self) -> tuple[str, ...]:
        return tuple(n.id for n in self.nodes)

    def nodes_for_host(self, label: str) -> tuple[NodeSpec, ...]:
        """The nodes a launcher on host `label` runs, in file order."""
        return tuple(n for n in self.nodes if n.host == label)

    def hosts_of_nodes(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(n.host for n in self.nodes))

    def start_order(self) -> tuple[NodeSpec, ...]:
        """Topological by depends_on; among nodes whose dependencies are met, file order wins."""
        placed: set[str] = set()
        order: list[NodeSpec] = []
        remaining = list(self.nodes)
        while remaining:
            nxt = next((n for n in remaining if placed.issuperset(n.depends_on)), None)
            if nxt is None:  # only reachable by constructing a FleetSpec by hand
                raise FleetSpecError(self.source, f"depends_on forms a cycle among "
                                     f"{', '.join(n.id for n in remaining)}")
            order.append(nxt)
            placed.add(nxt.id)
            remaining.remove(nxt)
        return tuple(order)

    def stop_sequence(self) -> tuple[NodeSpec, ...]:
        """By stop_order (lower first), then reverse start order: dependents stop before what they need."""
        rank = {n.id: i for i, n in enumerate(self.start_order())}
        return tuple(sorted(self.nodes, key=lambda n: (n.stop_order, -rank[n.id])))

    def with_overrides(self, *, clock: str | None = None, duration_s: float | None = None) -> FleetSpec:
        """The CLI's --clock and --duration, validated as the file's own fields are."""
        where = f"{self.source}: command line"
        if clock is not None and clock not in CLOCKS:
            raise FleetSpecError(where, f"clock {clock!r} is not valid; expected one of: {', '.join(CLOCKS)}")
        if duration_s is not None and not is_finite_positive(duration_s):
            raise FleetSpecError(where, f"duration {duration_s!r} is not valid; expected a number > 0 [s]")
        return dataclasses.replace(
            self,
            clock=self.clock if clock is None else clock,
            duration_s=self.duration_s if duration_s is None else float(duration_s),
        )

    def with_monitor(self, record_path: str) -> FleetSpec:
        """The CLI's --record: a monitor node that records everything, stopped after every other node."""
        if "monitor" in self.node_ids():
            raise FleetSpecError(self.source, "--record adds a node 'monitor', but the fleet already has one")
        last = max((n.stop_order for n in self.nodes), default=DEFAULT_STOP_ORDER)
        node = NodeSpec(id="monitor", kind="monitor", host=self.nodes[0].host, stop_order=last + 10,
                        args=MappingProxyType({"record": str(Path(record_path).resolve())}))  # fmt: skip
        return dataclasses.replace(self, nodes=(*self.nodes, node))

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: thaw(getattr(self, f.name)) for f in dataclasses.fields(self) if f.name != "nodes"}
        d["nodes"] = [n.to_dict() for n in self.nodes]
        return d


def launch_spec(path: str | Path, clock: str | None = None, duration_s: float | None = None,
                record: str | None = None) -> FleetSpec:
    """The fleet `vhfi fleet up` runs: the file with the command line's overrides, and a recording monitor."""
    spec = load_fleet(path).with_overrides(clock=clock, duration_s=duration_s)
    return spec if record is None else spec.with_monitor(record)


def load_fleet(path: str | Path) -> FleetSpec:
    """Read and validate a fleet file; every problem raises FleetSpecError naming file, node and field."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise FleetSpecError(p, f"cannot read the fleet file: {exc.strerror or exc}") from exc
    return loads_fleet(text, source=str(p))


def loads_fleet(text: str, source: str = "<string>") -> FleetSpec:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FleetSpecError(source, f"not valid TOML: {exc}") from exc
    return parse_fleet(data, source)


def parse_fleet(data: Mapping[str, Any], source: str = "<fleet>") -> FleetSpec:
    """Validate an already-parsed TOML document."""
    check_known(data, TOP_LEVEL_TABLES, f"{source}: top level", "table")
    fleet = data.get("fleet")
    if not isinstance(fleet, dict):
        raise FleetSpecError(source, f"missing the [fleet] table (fields: {', '.join(FLEET_FIELDS)})")
    run = data.get("run", {})
    if not isinstance(run, dict):
        raise FleetSpecError(source, f"[run] must be a table of run parameters, got {tname(run)}")
    raw_nodes = data.get("node")
    if not isinstance(raw_nodes, list) or not raw_nodes or not all(isinstance(n, dict) for n in raw_nodes):
        raise FleetSpecError(source, "expected one or more [[node]] tables")

    fields = _parse_fleet_table(fleet, f"{source}: [fleet]")
    nodes = tuple(_parse_node(raw, i, source) for i, raw in enumerate(raw_nodes))
    _check_fleet_shape(nodes, source)
    base = Path(source).resolve().parent if source not in ("<fleet>", "<string>") else Path.cwd()
    fields["robot"], run = _robot(fields["robot"], run, base, f"{source}: [fleet]")
    _check_imu_nodes(nodes, run["robot"], source)
    hosts = _parse_hosts(data.get("hosts", {}), nodes, source, base)
    if "certs" in fields:
        fields["certs"] = (base / fields["certs"]).resolve()
    return FleetSpec(nodes=nodes, run=freeze(run), source=source, hosts=MappingProxyType(hosts), **fields)


def _robot(given: str, run: dict, base: Path, where: str) -> tuple[str, dict]:
    """[fleet] robot (a built-in robot's name, or a robot file's path relative to the fleet file), checked
    now (a user's file against its URDF too): the fleet's key namespace is the file's name, and [run] robot is the file for
    every node (absolute, since nodes may run from another folder)."""
    from vhfi.dynamics.errors import ConfigError
    from vhfi.dynamics.robot import checked_robot, robot_of
    from vhfi.dynamics.robot_file import is_built_in_robot

    if "robot" in run:
        raise FleetSpecError(where, "the robot is set once, by [fleet] robot; remove robot from [run]")
    is_built_in = is_built_in_robot(given)
    spec = given if is_built_in else str((base / given).resolve())
    try:
        # A built-in file is checked against the installed URDFs by the test suite; a user's file here.
        robot = robot_of(spec) if is_built_in else checked_robot(spec)
        name = check_name(robot.name, "robot")
    except (ConfigError, KeyExprError) as exc:
        raise FleetSpecError(where, f"field 'robot': {exc}") from exc
    return name, {**run, "robot": spec}


def _endpoint(value: Any, where: str, name: str) -> str:
    if not isinstance(value, str) or "/" not in value:
        raise FleetSpecError(where, f"field {name!r}: got {value!r}, expected a Zenoh endpoint "
                             "such as 'tcp/10.0.0.2:7447'")  # fmt: skip
    return value


def _parse_hosts(raw: Any, nodes: tuple[NodeSpec, ...], source: str, base: Path) -> dict[str, HostSpec]:
    """[hosts.<label>]: optional; when present, every node's host label needs one.

    A host that runs nodes needs zenoh_listen (its launcher's router); one that only watches (a laptop
    with the monitor) needs only zenoh_connect. zenoh_config is relative to the fleet file.
    """
    if not isinstance(raw, dict):
        raise FleetSpecError(source, f"[hosts] must hold one table per host label, got {tname(raw)}")
    hosts: dict[str, HostSpec] = {}
    for label, t in raw.items():
        where = f"{source}: [hosts.{label}]"
        if not isinstance(t, dict):
            raise FleetSpecError(where, f"expected a table with fields {', '.join(HOST_FIELDS)}")
        check_known(t, HOST_FIELDS, where, "field")
        runs_nodes = any(n.host == label for n in nodes)
        if "zenoh_listen" not in t and runs_nodes:
            raise FleetSpecError(where, "missing field 'zenoh_listen' (this host's router endpoint)")
        connect = t.get("zenoh_connect", [])
        if not isinstance(connect, list):
            raise FleetSpecError(where, f"field 'zenoh_connect': expected a list of endpoints, got {tname(connect)}")
        if "zenoh_listen" not in t and not connect:
            raise FleetSpecError(where, "a host without zenoh_listen needs zenoh_connect (the routers it watches)")
        zconf = None
        if "zenoh_config" in t:
            zconf = (base / string(t, "zenoh_config", where)).resolve()
            if not zconf.is_file():
                raise FleetSpecError(where, f"field 'zenoh_config': {zconf} does not exist (paths are relative "
                                     "to the fleet file)")  # fmt: skip
        listen = _endpoint(t["zenoh_listen"], where, "zenoh_listen") if "zenoh_listen" in t else None
        hosts[label] = HostSpec(label, listen, tuple(_endpoint(c, where, "zenoh_connect") for c in connect),
                                _endpoint(t.get("peer_listen", "tcp/127.0.0.1:0"), where, "peer_listen"),
                                zconf, _endpoint(t.get("local_listen", LOCAL_LISTEN_DEFAULT), where, "local_listen"))  # fmt: skip
    if hosts:
        missing = sorted({n.host for n in nodes} - set(hosts))
        if missing:
            raise FleetSpecError(source, f"nodes run on host(s) {missing} that have no [hosts.<label>] table; "
                                 f"tables exist for {sorted(hosts)}")  # fmt: skip
    return hosts


def _parse_fleet_table(t: dict[str, Any], where: str) -> dict[str, Any]:
    check_known(t, FLEET_FIELDS, where, "field")
    check_required(t, FLEET_REQUIRED, where)
    out: dict[str, Any] = {}
    out["name"] = pattern(t, "name", _FLEET_NAME, "[a-z0-9-]+", where)
    out["robot"] = string(t, "robot", where)  # a robot's name or a robot file's path: parse_fleet resolves it
    if "clock" in t:
        out["clock"] = choice(t, "clock", CLOCKS, where)
    for name in ("duration_s", "health_timeout_s", "stop_grace_s"):
        if name in t:
            out[name] = positive(t, name, where)
    if "zenoh_listen" in t:
        ep = string(t, "zenoh_listen", where)
        if "/" not in ep:
            raise FleetSpecError(where, f"field 'zenoh_listen': got {ep!r}, expected a Zenoh endpoint "
                                 f"such as 'tcp/127.0.0.1:7447'")
        out["zenoh_listen"] = ep
    if "certs" in t:
        out["certs"] = string(t, "certs", where)
    return out


def _parse_node(t: dict[str, Any], index: int, source: str) -> NodeSpec:
    raw_id = t.get("id")
    where = f"{source}: node {raw_id!r}" if isinstance(raw_id, str) else f"{source}: [[node]] #{index + 1}"
    check_known(t, NODE_FIELDS, where, "field")
    check_required(t, NODE_REQUIRED, where)
    node_id = pattern(t, "id", _NODE_ID, "[a-z0-9_-]+", where)
    out: dict[str, Any] = {"id": node_id, "kind": choice(t, "kind", KINDS, where)}
    if "host" in t:
        host = string(t, "host", where)
        if not host.strip():
            raise FleetSpecError(where, "field 'host': expected a non-empty host label")
        out["host"] = host
    if "restart" in t:
        out["restart"] = choice(t, "restart", RESTART_POLICIES, where)
    if "max_restarts" in t:
        out["max_restarts"] = integer(t, "max_restarts", where, minimum=0)
    if "stop_order" in t:
        out["stop_order"] = integer(t, "stop_order", where)
    if "depends_on" in t:
        deps = t["depends_on"]
        if not isinstance(deps, list) or not all(isinstance(d, str) for d in deps):
            raise FleetSpecError(where, f"field 'depends_on': expected a list of node ids, got {deps!r}")
        if len(set(deps)) != len(deps):
            raise FleetSpecError(where, f"field 'depends_on': lists a node twice: {deps!r}")
        out["depends_on"] = tuple(deps)
    if "args" in t:
        if not isinstance(t["args"], dict):
            raise FleetSpecError(where, f"field 'args': expected a table, got {tname(t['args'])}")
        out["args"] = freeze(t["args"])
    if out["kind"] == "board":
        args = out.get("args", {})
        bid = args.get("board_id")
        if not is_int(bid) or bid < 0:
            got = "it is missing" if "board_id" not in args else f"got {bid!r}"
            raise FleetSpecError(where, f"field 'args.board_id': a board node needs an int >= 0; {got}")
    return NodeSpec(**out)


def _check_fleet_shape(nodes: tuple[NodeSpec, ...], source: str) -> None:
    ids = [n.id for n in nodes]
    seen: set[str] = set()
    for n in nodes:
        if n.id in seen:
            raise FleetSpecError(source, f"node {n.id!r}: field 'id': duplicate node id (ids must be unique)")
        seen.add(n.id)
    for n in nodes:
        for d in n.depends_on:
            if d == n.id:
                raise FleetSpecError(source, f"node {n.id!r}: field 'depends_on': a node cannot depend on itself")
            if d not in seen:
                raise FleetSpecError(source, f"node {n.id!r}: field 'depends_on': unknown node {d!r}; "
                                     f"valid ids: {', '.join(ids)}")
    cycle = _find_cycle(nodes)
    if cycle:
        raise FleetSpecError(source, f"node {cycle[0]!r}: field 'depends_on': dependency cycle "
                             f"{' -> '.join(cycle)}")
    plants = [n.id for n in nodes if n.kind == "plant"]
    if len(plants) != 1:
        raise FleetSpecError(source, f"field 'kind': a fleet needs exactly one plant node, "
                             f"found {len(plants)}{': ' + ', '.join(plants) if plants else ''}")
    boards = [n for n in nodes if n.kind == "board"]
    if not boards:
        raise FleetSpecError(source, "field 'kind': a fleet needs at least one board node, found none")
    by_bid: dict[int, str] = {}
    for b in boards:
        bid = b.args["board_id"]
        if bid in by_bid:
            raise FleetSpecError(source, f"node {b.id!r}: field 'args.board_id': board_id {bid} is already "
                                 f"used by node {by_bid[bid]!r}")
        by_bid[bid] = b.id
    expected = list(range(len(boards)))
    if sorted(by_bid) != expected:
        raise FleetSpecError(source, f"field 'args.board_id': board ids must be contiguous from 0; "
                             f"got {sorted(by_bid)}, expected {expected}")


def _check_imu_nodes(nodes: tuple[NodeSpec, ...], robot_spec: str, source: str) -> None:
    """A floating robot's ring has its IMU as a member: exactly one imu node then, none on a stand."""
    from vhfi.dynamics.robot import robot_of

    robot = robot_of(robot_spec)
    imus = [n.id for n in nodes if n.kind == "imu"]
    if robot.floating and len(imus) != 1:
        raise FleetSpecError(source, f"field 'kind': {robot.name} stands on the ground, and its IMU is a member of the "
                             f"ring: the fleet needs exactly one imu node, found {len(imus)}"
                             f"{': ' + ', '.join(imus) if imus else ''}")  # fmt: skip
    if not robot.floating and imus:
        raise FleetSpecError(source, f"node {imus[0]!r}: field 'kind': {robot.name} is on a stand, whose ring has no "
                             "IMU member; remove the imu node")  # fmt: skip


def _find_cycle(nodes: tuple[NodeSpec, ...]) -> list[str]:
    """One dependency cycle as [a, b, ..., a], or [] (depth-first, three colours)."""
    deps = {n.id: n.depends_on for n in nodes}
    colour: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(u: str) -> list[str]:
        colour[u] = 1
        stack.append(u)
        for v in deps[u]:
            if colour.get(v) == 1:
                return stack[stack.index(v):] + [v]
            if v not in colour:
                found = visit(v)
                if found:
                    return found
        stack.pop()
        colour[u] = 2
        return []

    for n in nodes:
        if n.id not in colour:
            found = visit(n.id)
            if found:
                return found
    return []
