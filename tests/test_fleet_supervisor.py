"""Fleet file validation and process supervision: order, restarts, health, ordered stop, no orphans."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from vhfi.nodes.fleet.procs import pid_alive, proc_stat
from vhfi.nodes.fleet.spec import FleetSpecError, NodeSpec, load_fleet
from vhfi.nodes.fleet.supervisor import REAP_TIMEOUT_S, NodeEvent, Supervisor, format_status, read_status
from vhfi.schema.errors import VhfiError

from .fleet_helpers import own_resource_tracker

FAKES = Path(__file__).parent / "fleet_fakes"
FAKE_NODE = FAKES / "fake_node.py"
FAKE_LAUNCHER = FAKES / "fake_launcher.py"


# -- helpers -------------------------------------------------------------------------

def node(node_id: str, kind: str = "monitor", **fields: Any) -> str:
    """One [[node]] table; strings and lists are written as JSON, which TOML accepts for these values."""
    lines = ["[[node]]", f"id = {json.dumps(node_id)}", f"kind = {json.dumps(kind)}"]
    args = fields.pop("args", {})
    for k, v in fields.items():
        lines.append(f"{k} = {json.dumps(v)}")
    if args:
        inner = ", ".join(f"{k} = {json.dumps(v)}" for k, v in args.items())
        lines.append(f"args = {{ {inner} }}")
    return "\n".join(lines) + "\n"


def fleet_text(*nodes: str, **fleet: Any) -> str:
    head = {"name": "test-fleet", "robot": "bolt", "health_timeout_s": 5.0, "stop_grace_s": 1.0, **fleet}
    body = "\n".join(f"{k} = {json.dumps(v)}" for k, v in head.items())
    return f"[fleet]\n{body}\n\n[run]\nkp = 500.0\nmode = \"interp\"\n\n" + "\n".join(nodes)


def base_nodes(**plant: Any) -> tuple[str, str]:
    return node("plant", "plant", **plant), node("board0", "board", args={"board_id": 0}, depends_on=["plant"])


def write(tmp_path: Path, text: str, name: str = "fleet.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def command_for(n: NodeSpec) -> list[str]:
    cmd = [sys.executable, str(FAKE_NODE), str(n.args.get("fake", "ready"))]
    for key in ("ready_after", "crash_after", "code"):
        if key in n.args:
            cmd += [f"--{key.replace('_', '-')}", str(n.args[key])]
    if n.args.get("grandchild"):
        cmd.append("--grandchild")
    return cmd


def read_trace(run_dir: Path) -> list[tuple[str, str, int, float, str]]:
    path = run_dir / "trace.log"
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        event, node_id, pid, t, *rest = line.split(" ", 4)
        out.append((event, node_id, int(pid), float(t), rest[0] if rest else ""))
    return out


def poll_until(sup: Supervisor, done: Callable[[], bool], timeout_s: float) -> list[NodeEvent]:
    events: list[NodeEvent] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        events += sup.poll()
        if done():
            return events
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s} s; states {sup.states()}; events {events}")


def group_leftovers(pgids: set[int]) -> list[int]:
    """Live processes in any of the groups, and any child of this test process (even a zombie: unreaped), but
    this process's own multiprocessing resource tracker (fleet_helpers.own_resource_tracker)."""
    found = []
    tracker = own_resource_tracker()
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        st = proc_stat(int(entry))
        if st is None:
            continue
        if (st[2] in pgids and st[0] not in ("Z", "X")) or (st[1] == os.getpid() and int(entry) != tracker):
            found.append(int(entry))
    return found


def kill_group_if_ours(pid: int) -> None:
    """Finalizer helper: SIGKILL a node's group, only if pid still leads its own group."""
    st = proc_stat(pid)
    if st is not None and st[2] == pid:
        try:
            os.killpg(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    return tmp_path / "run"


@pytest.fixture
def make_sup(tmp_path: Path, run_dir: Path) -> Iterator[Callable[[str], Supervisor]]:
    """Supervisors built here are killed and reaped, and their groups and grandchildren killed, even on failure."""
    made: list[Supervisor] = []

    def make(text: str) -> Supervisor:
        sup = Supervisor(load_fleet(write(tmp_path, text)), command_for, run_dir)
        made.append(sup)
        return sup

    yield make
    for sup in made:
        sup.kill_all()
    for event, _node, pid, _t, detail in read_trace(run_dir):
        kill_group_if_ours(pid)
        if event == "grandchild" and pid_alive(int(detail)):
            os.kill(int(detail), signal.SIGKILL)


# -- the fleet file --------------------------------------------------------------------

VALID = fleet_text(
    node("ctrl", "controller", host="pi", depends_on=["board0", "board1"], stop_order=20),
    node("lin", "linearizer", host="pi", depends_on=["ctrl"], stop_order=10, restart="on-failure"),
    node("plant", "plant", args={"profile": "hardware"}),
    node("board1", "board", args={"board_id": 1}, depends_on=["plant"]),
    node("board0", "board", args={"board_id": 0}, depends_on=["plant"]),
)


def test_valid_fleet_loads_with_orders_and_hosts(tmp_path: Path) -> None:
    spec = load_fleet(write(tmp_path, VALID))
    assert [n.id for n in spec.start_order()] == ["plant", "board1", "board0", "ctrl", "lin"]
    # lin (10), ctrl (20), then the default 100 in reverse start order: dependents before the plant.
    assert [n.id for n in spec.stop_sequence()] == ["lin", "ctrl", "board0", "board1", "plant"]
    assert [n.id for n in spec.nodes_for_host("pi")] == ["ctrl", "lin"]
    assert [n.id for n in spec.nodes_for_host("local")] == ["plant", "board1", "board0"]
    assert spec.run["kp"] == 500.0 and spec.node("lin").restart == "on-failure"
    with pytest.raises(TypeError):
        spec.node("plant").args["profile"] = "nominal"  # type: ignore[index]
    json.dumps(spec.to_dict())  # thawed for the wire / JSON output
    assert spec.with_overrides(clock="realtime", duration_s=1.5).clock == "realtime"
    with pytest.raises(FleetSpecError, match="expected one of: lockstep, realtime"):
        spec.with_overrides(clock="fast")


BOARD0 = node("board0", "board", args={"board_id": 0})
PLANT = node("plant", "plant")
SPEC_ERRORS: dict[str, tuple[str, list[str]]] = {
    "typo field": (fleet_text(PLANT, BOARD0, node("x", restrat="never")),
                   ["node 'x'", "unknown field 'restrat'",
                    "valid fields: id, kind, host, restart, max_restarts, stop_order, depends_on, args"]),
    "duplicate id": (fleet_text(PLANT, BOARD0, node("board0", "monitor")),
                     ["node 'board0'", "field 'id'", "duplicate node id"]),
    "dependency cycle": (fleet_text(PLANT, BOARD0, node("a", depends_on=["b"]), node("b", depends_on=["a"])),
                         ["node 'a'", "field 'depends_on'", "dependency cycle a -> b -> a"]),
    "unknown kind": (fleet_text(PLANT, BOARD0, node("m", "motor")),
                     ["node 'm'", "field 'kind'", "got 'motor'",
                      "expected one of: plant, board, imu, controller, linearizer, monitor"]),
    "bad restart policy": (fleet_text(PLANT, BOARD0, node("m", restart="sometimes")),
                           ["node 'm'", "field 'restart'", "got 'sometimes'",
                            "expected one of: never, on-failure, always"]),
    "missing board_id": (fleet_text(PLANT, node("board0", "board")),
                         ["node 'board0'", "field 'args.board_id'", "needs an int >= 0", "missing"]),
    "unknown dependency": (fleet_text(PLANT, BOARD0, node("m", depends_on=["plnat"])),
                           ["node 'm'", "unknown node 'plnat'", "valid ids: plant, board0, m"]),
    "unknown top-level table": (fleet_text(PLANT, BOARD0) + "\n[fleeet]\nname = 'x'\n",
                                ["top level", "unknown table 'fleeet'", "valid tables: fleet, run, node"]),
    "missing required": (fleet_text(PLANT, BOARD0, '[[node]]\nid = "m"\n'),
                         ["node 'm'", "missing required field 'kind'"]),
    "wrong type": (fleet_text(PLANT, BOARD0, node("m", max_restarts="3")),
                   ["node 'm'", "field 'max_restarts'", "expected an integer >= 0, got '3'"]),
    "bad fleet field": (fleet_text(PLANT, BOARD0, stop_grace_s=-1),
                        ["[fleet]", "field 'stop_grace_s'", "> 0"]),
    "two plants": (fleet_text(PLANT, BOARD0, node("plant2", "plant")),
                   ["exactly one plant node, found 2: plant, plant2"]),
    "no board": (fleet_text(PLANT), ["at least one board node"]),
    "board ids not contiguous": (fleet_text(PLANT, BOARD0, node("b2", "board", args={"board_id": 2})),
                                 ["contiguous from 0", "got [0, 2], expected [0, 1]"]),
    "bad fleet name": (fleet_text(PLANT, BOARD0, name="Bolt ID"), ["field 'name'", "[a-z0-9-]+"]),
    "not toml": ("[fleet\nname = 1", ["not valid TOML"]),
}


@pytest.mark.parametrize("case", list(SPEC_ERRORS))
def test_invalid_fleet_is_rejected_with_file_node_and_field(tmp_path: Path, case: str) -> None:
    text, expected = SPEC_ERRORS[case]
    path = write(tmp_path, text)
    with pytest.raises(FleetSpecError) as info:
        load_fleet(path)
    msg = str(info.value)
    assert msg.startswith(str(path)), msg
    for part in expected:
        assert part in msg, f"{part!r} not in {msg!r}"
    assert isinstance(info.value, VhfiError) and isinstance(info.value, ValueError)


def test_missing_fleet_file_is_a_fleet_spec_error(tmp_path: Path) -> None:
    with pytest.raises(FleetSpecError, match="cannot read the fleet file"):
        load_fleet(tmp_path / "nope.toml")


# -- supervision -----------------------------------------------------------------------

def test_start_waits_for_dependencies_to_be_ready(make_sup: Callable[[str], Supervisor], run_dir: Path) -> None:
    # File order is the reverse of what depends_on demands, and the plant is slow to become ready.
    sup = make_sup(fleet_text(
        node("ctrl", "controller", depends_on=["board0"]),
        node("board0", "board", args={"board_id": 0}, depends_on=["plant"]),
        node("plant", "plant", args={"ready_after": 0.3}),
    ))
    sup.start()
    assert sup.wait_ready(5.0), sup.states()
    trace = read_trace(run_dir)
    starts = {n: t for e, n, _p, t, _d in trace if e == "start"}
    readies = {n: t for e, n, _p, t, _d in trace if e == "ready"}
    assert [n for e, n, *_ in trace if e == "start"] == ["plant", "board0", "ctrl"]
    assert starts["board0"] >= readies["plant"] and starts["ctrl"] >= readies["board0"]
    assert (run_dir / "logs" / "plant.log").read_text().count("fake node plant mode ready") == 1
    sup.stop("test done")


def test_crashing_node_is_reported_and_restarted_up_to_max_restarts(
        make_sup: Callable[[str], Supervisor], run_dir: Path) -> None:
    sup = make_sup(fleet_text(
        *base_nodes(),
        node("crashy", args={"fake": "crash"}, restart="on-failure", max_restarts=2),
        node("once", args={"fake": "crash"}, restart="never"),
        node("clean", args={"fake": "crash", "code": 0}, restart="on-failure"),
    ))
    sup.start()
    events = poll_until(sup, lambda: sup.states()["crashy"] == "failed"
                        and sup.states()["once"] == "failed" and sup.states()["clean"] == "exited", 15.0)
    crashy = [e for e in events if e.node_id == "crashy"]
    assert [e.state for e in crashy if e.state in ("restarting", "failed")] == ["restarting", "restarting", "failed"]
    died = [e for e in crashy if e.state in ("restarting", "failed")]
    assert all(e.reason == "exit code 3" and e.exit_code == 3 and e.signal is None for e in died), died
    assert died[-1].restarts == 2 and "gave up after 2 restarts" in died[-1].detail
    starts = [e for e, n, *_ in read_trace(run_dir) if n == "crashy" and e == "start"]
    assert len(starts) == 3  # the first run and two restarts
    assert [e for e, n, *_ in read_trace(run_dir) if n == "once" and e == "start"] == ["start"]
    assert [e for e, n, *_ in read_trace(run_dir) if n == "clean" and e == "start"] == ["start"]

    status = json.loads((run_dir / "status.json").read_text())
    assert status["nodes"]["crashy"]["state"] == "failed"
    assert status["nodes"]["crashy"]["reason"] == "exit code 3" and status["nodes"]["crashy"]["restarts"] == 2
    assert status["nodes"]["once"]["exit_code"] == 3 and status["nodes"]["clean"]["exit_code"] == 0
    assert sup.states()["plant"] == "ready"  # one node's crash leaves the others alone
    assert "crashing with exit code 3" in (run_dir / "logs" / "crashy.log").read_text()
    sup.stop("test done")


def test_never_ready_node_fails_after_health_timeout(make_sup: Callable[[str], Supervisor]) -> None:
    sup = make_sup(fleet_text(*base_nodes(), node("mute", args={"fake": "never-ready"}), health_timeout_s=0.5))
    t0 = time.monotonic()
    sup.start()
    pid = sup.pids()["mute"]
    events = poll_until(sup, lambda: sup.states()["mute"] == "failed", 5.0)
    assert time.monotonic() - t0 >= 0.5
    failed = [e for e in events if e.node_id == "mute" and e.state == "failed"]
    assert len(failed) == 1 and failed[0].reason == "not ready within 0.5 s" and failed[0].pid == pid
    assert not pid_alive(pid) and "mute" not in sup.pids()
    sup.stop("test done")


def test_node_ignoring_sigterm_is_sigkilled_after_the_grace(
        make_sup: Callable[[str], Supervisor], run_dir: Path) -> None:
    sup = make_sup(fleet_text(*base_nodes(), node("stubborn", args={"fake": "ignore-term"}), stop_grace_s=0.5))
    sup.start()
    assert sup.wait_ready(5.0), sup.states()
    pid = sup.pids()["stubborn"]
    t0 = time.monotonic()
    events = sup.stop("test")
    elapsed = time.monotonic() - t0
    ev = next(e for e in events if e.node_id == "stubborn" and e.state == "stopped")
    assert ev.state == "stopped" and ev.signal == "SIGKILL" and "SIGKILL after 0.5 s grace" in ev.detail
    # At least the grace (wall time by design). At most the supervisor's own bound for its 3 nodes (grace,
    # then SIGKILL and reap, each) and the final group check: not a guess of this machine's speed.
    assert 0.5 <= elapsed < 3 * (0.5 + REAP_TIMEOUT_S) + REAP_TIMEOUT_S
    assert ("term-ignored", "stubborn") in [(e, n) for e, n, *_ in read_trace(run_dir)]
    assert not pid_alive(pid)
    # The polite nodes exited on SIGTERM, within the grace.
    assert all(e.exit_code == 0 for e in events if e.node_id in ("plant", "board0") and e.state == "stopped")
    assert sup.stop("again") == []  # idempotent


def test_stop_follows_stop_order(make_sup: Callable[[str], Supervisor], run_dir: Path) -> None:
    sup = make_sup(fleet_text(
        node("plant", "plant", stop_order=90),
        node("board0", "board", args={"board_id": 0}, depends_on=["plant"], stop_order=50),
        node("ctrl", "controller", depends_on=["board0"], stop_order=20),
        node("lin", "linearizer", depends_on=["ctrl"], stop_order=10),
        node("mon", "monitor"),
    ))
    sup.start()
    assert sup.wait_ready(5.0), sup.states()
    events = sup.stop("test")
    terms = [n for e, n, *_ in read_trace(run_dir) if e == "term"]
    assert terms == ["lin", "ctrl", "board0", "plant", "mon"] == [n.id for n in sup.spec.stop_sequence()]
    assert [e.node_id for e in events if e.state == "stopped"] == terms


def test_no_process_of_the_fleet_remains_after_stop(make_sup: Callable[[str], Supervisor], run_dir: Path) -> None:
    sup = make_sup(fleet_text(
        node("plant", "plant", args={"grandchild": True}),
        node("board0", "board", args={"board_id": 0, "grandchild": True, "fake": "ignore-term"}),
        stop_grace_s=0.3,
    ))
    sup.start()
    assert sup.wait_ready(5.0), sup.states()
    pgids = set(sup.pids().values())
    grandchildren = [int(d) for e, _n, _p, _t, d in read_trace(run_dir) if e == "grandchild"]
    assert len(pgids) == 2 and len(grandchildren) == 2
    assert all(proc_stat(g)[2] in pgids for g in grandchildren)  # type: ignore[index]
    assert {proc_stat(p)[2] for p in pgids} == pgids  # type: ignore[index]  # each node leads its own group
    sup.stop("test")
    assert group_leftovers(pgids) == []
    assert not any(pid_alive(g) for g in grandchildren)


def test_context_manager_stops_everything_on_exception(tmp_path: Path, run_dir: Path) -> None:
    spec = load_fleet(write(tmp_path, fleet_text(*base_nodes())))
    pids: dict[str, int] = {}
    try:
        with pytest.raises(RuntimeError, match="boom"):
            with Supervisor(spec, command_for, run_dir) as sup:
                sup.start()
                pids = sup.pids()
                raise RuntimeError("boom")
        assert len(pids) == 2 and not any(pid_alive(p) for p in pids.values())
        status = read_status(run_dir)
        assert status["state"] == "stopped" and "RuntimeError: boom" in status["stop_reason"]
        assert {n["state"] for n in status["nodes"].values()} == {"stopped"}
    finally:
        for p in pids.values():
            kill_group_if_ours(p)


def test_stop_requested_from_a_signal_handler_happens_on_poll(make_sup: Callable[[str], Supervisor]) -> None:
    sup = make_sup(fleet_text(*base_nodes()))
    sup.start()
    restore = sup.install_signal_handlers((signal.SIGUSR1,))
    try:
        os.kill(os.getpid(), signal.SIGUSR1)
        time.sleep(0.05)
        assert sup.stop_requested and sup.pids()  # only a flag so far
        events = sup.poll()
    finally:
        restore()
    assert {e.node_id for e in events if e.state == "stopped"} == {"plant", "board0"}
    assert sup.pids() == {} and sup.stop_reason == "received SIGUSR1"


def test_status_file_and_format_check_liveness(make_sup: Callable[[str], Supervisor], run_dir: Path) -> None:
    sup = make_sup(fleet_text(*base_nodes()))
    sup.start()
    assert sup.wait_ready(5.0)
    status = read_status(run_dir)
    assert status["fleet"] == "test-fleet" and status["launcher_pid"] == os.getpid() and status["launcher_alive"]
    plant = status["nodes"]["plant"]
    assert plant["state"] == "ready" and plant["alive"] and plant["pid"] == sup.pids()["plant"]
    assert plant["log"].endswith("logs/plant.log") and plant["started_at"]
    text = format_status(status)
    assert "plant" in text and "board0" in text and "ready" in text
    assert not [p for p in run_dir.iterdir() if p.name.endswith(".tmp")]  # atomic writes leave no debris
    sup.stop("test")
    after = read_status(run_dir)
    assert not after["nodes"]["plant"]["alive"] and after["nodes"]["plant"]["state"] == "stopped"


def test_nodes_die_when_the_launcher_is_sigkilled(tmp_path: Path, run_dir: Path) -> None:
    """THE ORPHAN TEST: SIGKILL the launcher; the kernel must take its 3 nodes with it within 2 s."""
    fleet = write(tmp_path, fleet_text(
        node("plant", "plant"),
        node("board0", "board", args={"board_id": 0}, depends_on=["plant"]),
        node("stubborn", args={"fake": "ignore-term"}),
    ))
    launcher = subprocess.Popen([sys.executable, str(FAKE_LAUNCHER), str(fleet), str(run_dir)],
                                start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    node_pids: dict[str, tuple[int, int | None]] = {}
    try:
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline:
            try:
                status = read_status(run_dir)
            except VhfiError:
                status = {"nodes": {}}
            nodes = status["nodes"]
            if len(nodes) == 3 and all(n["state"] == "ready" for n in nodes.values()):
                node_pids = {k: (n["pid"], n["start_ticks"]) for k, n in nodes.items()}
                break
            if launcher.poll() is not None:
                raise AssertionError(f"launcher exited early: {launcher.stderr.read().decode()}")  # type: ignore[union-attr]
            time.sleep(0.05)
        assert len(node_pids) == 3, f"fleet never became ready: {status}"
        assert all(pid_alive(p, t) for p, t in node_pids.values())

        os.kill(launcher.pid, signal.SIGKILL)
        launcher.wait(timeout=5)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0 and any(pid_alive(p, t) for p, t in node_pids.values()):
            time.sleep(0.02)
        alive = {k: p for k, (p, t) in node_pids.items() if pid_alive(p, t)}
        assert alive == {}, f"orphans after the launcher was SIGKILLed: {alive}"
        assert not read_status(run_dir)["launcher_alive"]
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait(timeout=5)
        for p, t in node_pids.values():
            if pid_alive(p, t):
                kill_group_if_ours(p)
        if launcher.stderr is not None:
            launcher.stderr.close()


def test_start_fails_clearly_when_a_node_cannot_be_spawned(tmp_path: Path, run_dir: Path) -> None:
    spec = load_fleet(write(tmp_path, fleet_text(*base_nodes())))

    def bad_command(n: NodeSpec) -> list[str]:
        return ["/nonexistent/vhfi-node"] if n.kind == "board" else command_for(n)

    sup = Supervisor(spec, bad_command, run_dir)
    with pytest.raises(VhfiError, match="node 'board0': cannot start '/nonexistent/vhfi-node'"):
        with sup:
            sup.start()
    assert sup.states() == {"plant": "stopped", "board0": "failed"} and sup.pids() == {}


def test_router_command_serves_sessions_and_reports_a_bad_endpoint():
    import subprocess
    import sys
    import time

    import zenoh

    from vhfi.nodes.transport.config import make_config

    from .fleet_helpers import next_port

    endpoint = f"tcp/127.0.0.1:{next_port()}"
    # No --duration: it serves until this test stops it, however long the exchange below takes.
    router = subprocess.Popen([sys.executable, "-m", "vhfi.nodes.cli", "router", "--listen", endpoint],
                              stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        got = []
        with zenoh.open(make_config("peer", connect=[endpoint])) as a, zenoh.open(make_config("peer", connect=[endpoint])) as b:
            sub = b.declare_subscriber("vhfi/test/**", lambda s: got.append(s.payload.to_bytes()))
            # Until the router is up and the subscription has reached the publisher: put, then look.
            for n in range(600):
                a.put("vhfi/test/x", f"hello {n}".encode())
                time.sleep(0.05)
                if got:
                    break
            sub.undeclare()
        assert got and got[0].startswith(b"hello "), got
        assert router.poll() is None, "the router serves until it is stopped"
        router.terminate()
        assert router.wait(timeout=30) == 0, router.stderr.read()  # SIGTERM stops it cleanly, as Ctrl-C would
    finally:
        if router.poll() is None:
            router.kill()
            router.wait(timeout=10)
        router.stderr.close()
    bad = subprocess.run([sys.executable, "-m", "vhfi.nodes.cli", "router", "--listen", "tcp/999.1.1.1:1",
                          "--duration", "1"], capture_output=True, text=True, timeout=60)  # fmt: skip
    assert bad.returncode == 2 and "cannot start a router" in bad.stderr, bad.stderr


def test_run_safety_table_sets_the_board_watchdog_and_rejects_unknown_keys(tmp_path: Path) -> None:
    from vhfi.dynamics.errors import ConfigError
    from vhfi.nodes.fleet.spec import thaw
    from vhfi.nodes.context import run_config_from_table

    text = fleet_text(*base_nodes()).replace("[run]\n", "[run]\nsafety = { law_timeout_s = 0.02 }\n")
    spec = load_fleet(write(tmp_path, text))
    cfg = run_config_from_table(thaw(spec.run), 1.0)
    assert cfg.firmware_config().law_timeout_ticks == 800  # 20 ms at 40 kHz
    with pytest.raises(ConfigError, match=r"\[run.safety\] has unknown keys \['law_timeout'\]"):
        run_config_from_table({"safety": {"law_timeout": 0.02}}, 1.0)
    with pytest.raises(ConfigError, match="law_timeout_s must be a finite positive number"):
        run_config_from_table({"safety": {"law_timeout_s": -1}}, 1.0)


def test_nodes_wait_for_the_go_as_long_as_the_launcher_may(tmp_path):
    """A node gives up on the go only after every wait of the launcher could have run out."""
    from vhfi.nodes.fleet.launcher import GO_MARGIN_S, write_run_file
    from vhfi.nodes.context import NodeContext

    from .fleet_helpers import write_fleet

    spec = load_fleet(write_fleet(tmp_path))
    write_run_file(spec, tmp_path, "run-id")
    ctx = NodeContext.from_argv(["--run-dir", str(tmp_path), "--node", "plant"])
    # The launcher's three waits (dependencies, its host's nodes, the other hosts) each last up to health_timeout_s.
    assert ctx.go_timeout_s == 3 * spec.health_timeout_s + GO_MARGIN_S
    ctx.go_timeout_s = 0.05  # no go file: it gives up, and says so
    started = time.monotonic()
    assert ctx.wait_go() is False
    assert time.monotonic() - started >= 0.05
    (tmp_path / "go").write_text("now")
    assert ctx.wait_go() is True
