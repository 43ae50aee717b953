"""The distributed fleet: lockstep equals in-process bit for bit; faults are survived; no orphans."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from vhfi.dynamics.controllers.factory import make_controller
from vhfi.dynamics.inprocess.executor import InProcessExecutor
from vhfi.boards.config import TICK_S
from vhfi.dynamics.run_config import RunConfig
from vhfi.nodes.board_record import law_digest

from .fleet_helpers import FleetRun, leftovers, next_port, write_fleet
from .ordered import ordered_matvec

LAW_TIMEOUT_TICKS = RunConfig().firmware_config().law_timeout_ticks  # the fleets here keep the default


@pytest.fixture
def fleet(tmp_path):
    runs = []

    def start(**kw) -> FleetRun:
        run = FleetRun(write_fleet(tmp_path, **kw), tmp_path / f"run{len(runs)}")
        runs.append(run)
        return run

    yield start
    try:
        # Checked before any cleanup kill: FleetRun.wait() looked at the process table as soon as the
        # launcher had exited by itself.
        for run in runs:
            assert run.leftovers is not None, f"{run.run_dir}: the launcher never exited by itself"
            assert run.leftovers == [], f"processes left behind by {run.run_dir}: {run.leftovers}"
    finally:
        for run in runs:
            run.close()


def applied(run: FleetRun, board: int, recent_only: bool = False) -> list[dict]:
    """The board's record of the laws it applied: every one, or with `recent_only` the newest ones (the
    record drops its oldest beyond its size, and counts them). No swap is ever missing from the log."""
    res = run.result(f"board{board}")
    record = res["applied_laws"]
    assert res["health"]["swaps_dropped"] == 0, res["health"]
    assert recent_only or record["dropped"] == 0, record["dropped"]
    assert len(record["laws"]) + record["dropped"] == res["laws_applied"], (len(record["laws"]), record["dropped"],
                                                                            res["laws_applied"])  # fmt: skip
    return record["laws"]


class RecordingController:
    """The run's own controller, recording what it returned: (state tick, x, tau, A) per evaluation."""

    def __init__(self, inner):
        self.inner = inner
        self.rate_hz = inner.rate_hz
        self.calls: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []

    def evaluate(self, t_s, x):
        tau, A = self.inner.evaluate(t_s, x)
        self.calls.append((int(round(t_s / TICK_S)), np.array(x), np.array(tau), np.array(A)))
        return tau, A


def expected_law_digests(calls, joint_index) -> dict[int, dict[int, str]]:
    """Per board, per state tick: the digest of the law the paper prescribes, tau ~ A x + b with
    A = dtau/dx (the board's rows, every column) and b = tau_k - A x_k, computed here, not by the linearizer."""
    out: dict[int, dict[int, str]] = {b: {} for b in range(len(joint_index))}
    for state_tick, x, tau, A in calls:
        b_full = tau - ordered_matvec(A, x)  # the linearizer's fixed order (dynamics/fixed_order.py)
        for b, rows in enumerate(joint_index):
            out[b][state_tick] = law_digest(A[list(rows)], b_full[list(rows)])
    return out


def test_lockstep_fleet_equals_in_process_bit_for_bit(fleet):
    run = fleet(clock="lockstep", duration=0.5, kp=1000.0, mode="interp")
    summary = run.wait()
    assert summary["completed"], summary["events"]
    cfg = RunConfig(kp=1000.0, mode="interp", duration_s=0.5, settle_s=0.125)
    controller = RecordingController(make_controller(cfg))
    reference = InProcessExecutor(cfg, controller=controller).run()
    assert summary["trajectory_sha256"] == reference.sha256()
    assert run.result("plant")["log_samples"] == len(reference.t_s)
    # The law that reached each board is its rows of dtau/dx (off-diagonal terms included) and b = tau - A x,
    # from the same controller outputs: lockstep equals in-process, so the comparison is exact per state tick.
    expected = expected_law_digests(controller.calls, cfg.firmware_config().joint_index)
    for b in range(3):
        laws = applied(run, b)
        assert len(laws) == 250 == summary["boards"][f"board{b}"]["laws_applied"]
        assert {law["sender"] for law in laws} == {"linearizer"}
        got = {law["state_tick"]: law["digest"] for law in laws}
        want = {t: expected[b][t] for t in got}
        assert got == want, f"board {b}: {sum(got[t] != want[t] for t in got)} of {len(got)} laws differ"
        assert all(law["tick"] == law["state_tick"] + cfg.latency_ticks for law in laws)  # apply tick k + L
    # The summary holds what docs/fleet.md says it holds.
    for key in ("rtf", "trajectory_sha256", "latency_us", "overruns", "time_dilation", "realtime_warning", "startup_s",
                "ready_s", "cpu_s", "cpu_split_s", "tracking", "rejected_linearizations", "first_rejection",
                "last_rejection"):  # fmt: skip
        assert key in summary, f"docs/fleet.md names summary key {key!r}, which the summary lacks"
    assert set(summary["tracking"]) >= {"pos_err_mm", "vel_err_m_s", "vibration_rad_s"}
    assert summary["rejected_linearizations"] == 0 and summary["first_rejection"] == ""
    assert set(summary["cpu_s"]) == {"plant", "board0", "board1", "board2", "controller", "linearizer"}
    # Each board's two threads ran and took part of its CPU; the split counts every node's CPU once.
    boards = [run.result(f"board{b}") for b in range(3)]
    assert all(0 < r["firmware_thread_cpu_s"] and 0 < r["comm_thread_cpu_s"] for r in boards), boards
    assert all(r["firmware_thread_cpu_s"] + r["comm_thread_cpu_s"] <= r["run_cpu_s"] for r in boards), boards
    plant = run.result("plant")
    assert 0 < plant["loop_thread_cpu_s"] <= plant["loop_cpu_s"] <= plant["run_cpu_s"], plant
    split = summary["cpu_split_s"]
    assert split["hot_loops"] > 0 and split["command_path"] > 0, split


def test_lockstep_rl_fleet_equals_in_process_bit_for_bit(tmp_path, monkeypatch):
    import json
    import os
    import pathlib

    from vhfi.nodes.fleet.launcher import fleet_up

    # Every node by exec, not forked from the zygote: this test keeps the exec path bit for bit too.
    monkeypatch.setenv("VHFI_ZYGOTE", "0")

    repo = pathlib.Path(__file__).resolve().parents[1]
    text = (repo / "deploy" / "bolt-rl.toml").read_text()
    fleet_file = tmp_path / "bolt-rl.toml"  # the shipped file, on a port of the test's own
    fleet_file.write_text(text.replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{next_port()}")
                          .replace('"policies/circle"', f'"{repo / "policies" / "circle"}"')
                          .replace("health_timeout_s = 60.0", "health_timeout_s = 300.0"))  # a loaded test machine
    summary = fleet_up(str(fleet_file), duration_s=0.5, run_dir=str(tmp_path / "rl"), quiet=True)
    # The launcher is this process: its nodes are its children, so an unreaped one is seen, even as a zombie.
    left = [p for p in leftovers(tmp_path / "rl") if p.ppid == os.getpid() or p.state != "Z"]
    assert not left, left
    assert summary["completed"], summary["events"]
    cfg = RunConfig(controller="rl", policy_path=str(repo / "policies" / "circle"), controller_rate_hz=200.0,
                    mode="interp", duration_s=0.5, settle_s=0.125)  # fmt: skip
    assert summary["trajectory_sha256"] == InProcessExecutor(cfg).run().sha256()
    status = json.loads((tmp_path / "rl" / "status.json").read_text())
    assert {n["started_by"] for n in status["nodes"].values()} == {"exec"}
    assert summary["zygote_warm_s"] is None


def test_a_fleet_file_board_map_reaches_every_node_and_the_lockstep_fleet_equals_in_process(fleet, tmp_path):
    # Board 0 drives the left hip pair, board 1 the left knee and right hip abduction, board 2 the right
    # leg's flexion pair: the rows each board gets, and the ring's traffic, differ from the default map.
    board_map = "FL_HAA,FL_HFE;FL_KFE,FR_HAA;FR_HFE,FR_KFE"
    fleet_file = write_fleet(tmp_path, duration=0.3, name="board-map")
    text = fleet_file.read_text()
    fleet_file.write_text(text.replace('mode = "interp"\n', f'mode = "interp"\nboard_map = "{board_map}"\n', 1))
    assert "board_map" in fleet_file.read_text()
    run = FleetRun(fleet_file, tmp_path / "run-board-map")
    try:
        summary = run.wait()
        assert run.leftovers == [], run.leftovers
    finally:
        run.close()
    assert summary["completed"], summary["events"]
    cfg = RunConfig.from_table({"kp": 1000.0, "mode": "interp", "board_map": board_map}, 0.3)
    assert cfg.firmware_config().joint_index != RunConfig().firmware_config().joint_index
    traj = InProcessExecutor(cfg).run()
    assert summary["trajectory_sha256"] == traj.sha256()
    # And the map matters: the default map's run differs (the boards' rows and ring hops change the bits).
    assert traj.sha256() != InProcessExecutor(cfg.replace(board_map=RunConfig().board_map)).run().sha256()


ARMED_BY_TICK = 8000  # 0.2 s of simulated time: armed at tick 40, tracking for 195 ms


def test_killed_board_makes_its_peers_latch_stale_peer(fleet):
    run = fleet(clock="realtime", duration=2.0, name="board-fault")
    run.wait_sim_tick(ARMED_BY_TICK)
    run.kill("board1")
    summary = run.wait()
    died = run.result("plant")["boards_died"]
    assert [d["board"] for d in died] == [1]
    died_tick = died[0]["tick"]
    assert died_tick >= ARMED_BY_TICK
    assert any("board1" in e and "killed by signal SIGKILL" in e for e in summary["events"]), summary["events"]
    for b in (0, 2):
        res = run.result(f"board{b}")
        assert res["mode"] == "safe" and res["safe_reason"] == "stale_peer", res
        # Armed and applying laws before the kill.
        assert any(law["tick"] < died_tick for law in applied(run, b)), res
        # Within the stale threshold (40 ticks) plus the ring's delay, counted from the last tick board1 ran.
        assert 0 < res["safe_tick"] - died_tick <= 40 + 2 + 2, (res["safe_tick"], died_tick)
    assert summary["completed"], "the plant must keep running without the dead board"
    # A realtime run says how far it kept real time: the warning is there exactly when the dilation passed 1.05.
    from vhfi.nodes.fleet.summary import dilation_warning

    assert summary["time_dilation"] > 0
    assert summary["realtime_warning"] == dilation_warning("realtime", summary["time_dilation"])


class HealthWatch:
    """The boards' 10 Hz Health messages, as a test subscriber on the fleet's router sees them."""

    def __init__(self, endpoint: str, n_boards: int = 3):
        import zenoh

        from vhfi.nodes.transport.config import make_config

        self.latest: dict[int, object] = {}
        self.history: dict[int, list] = {b: [] for b in range(n_boards)}
        self._cond = threading.Condition()
        self.session = zenoh.open(make_config("peer", connect=[endpoint]))
        self.sub = self.session.declare_subscriber("vhfi/bolt/board/*/health", self._on)

    def _on(self, sample) -> None:
        from vhfi.schema import Health, decode

        h = decode(sample.payload.to_bytes(), Health)
        with self._cond:
            b = int(h.node.removeprefix("board"))
            self.latest[b] = h
            self.history[b].append(h)
            self._cond.notify_all()

    def wait(self, predicate, what: str, timeout_s: float = 180.0) -> None:
        """Wait until predicate(self) holds (the timeout is only a safety net)."""
        with self._cond:
            if not self._cond.wait_for(lambda: predicate(self), timeout=timeout_s):
                raise AssertionError(f"not seen within {timeout_s} s: {what}; latest {self.latest}")

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def test_killed_controller_trips_law_timeout_and_restart_recovers(fleet):
    # Long enough never to end by itself: the test stops it once the boards track again.
    run = fleet(clock="realtime", duration=600.0, controller_restart="on-failure", name="ctrl-fault")
    run.wait_sim_tick(ARMED_BY_TICK)
    watch = HealthWatch(run.endpoint_for_tests())
    try:
        watch.wait(lambda w: len(w.latest) == 3 and all(h.mode == "armed" for h in w.latest.values()), "all armed")
        assert all(h.counters["safe_latches"] == 0 for h in watch.latest.values()), watch.latest  # none yet
        run.kill("controller")
        watch.wait(lambda w: all(h.counters["safe_latches"] >= 1 for h in w.latest.values()), "the law watchdog")
        # Tracking again: re-armed after the latch, and 100 more laws applied since.
        since = {b: h.counters["laws_applied"] for b, h in watch.latest.items()}
        watch.wait(lambda w: all(h.mode == "armed" and h.counters["laws_applied"] >= since[b] + 100
                                 for b, h in w.latest.items()), "armed and applying laws again")  # fmt: skip
    finally:
        watch.close()
    summary = run.stop()
    assert any("controller" in e and "killed by signal SIGKILL" in e for e in summary["events"]), summary["events"]
    assert any("controller" in e and "restart" in e for e in summary["events"]), summary["events"]
    assert run.result("linearizer")["rearms"] >= 3, "the linearizer re-arms once laws flow again"
    for b in range(3):
        res = run.result(f"board{b}")
        assert res["health"]["safe_latches"] >= 1, res["health"]
        laws = applied(run, b, recent_only=True)  # a long realtime run: only the laws around the kill matter
        # The first latch, every run: the watchdog trips law_timeout + 1 ticks after the last law swapped in
        # (the kill's tick is wall-clock dependent, so that tick itself is not fixed).
        first_safe_tick = res["first_safe_tick"]
        assert res["first_safe_reason"] == "law_timeout", res
        last_swap = max(law["tick"] for law in laws if law["tick"] <= first_safe_tick)
        assert laws[0]["tick"] < last_swap, "the record still holds the laws before the kill"
        assert first_safe_tick - last_swap == LAW_TIMEOUT_TICKS + 1, (first_safe_tick, last_swap)
        # Re-armed after that latch (a later one, e.g. as the stop takes the linearizer down, may end the run).
        after = [law for law in laws if law["tick"] > first_safe_tick]
        assert len(after) >= 100, ("laws applied after the re-arm", len(after), res["safe_tick"], res["health"])
        assert {law["sender"] for law in laws} == {"linearizer"}


def test_lockstep_boards_give_up_on_a_dead_linearizer_once_and_latch_law_timeout(fleet):
    # A 2 s wait for the missing law instead of the default 10 s: the same behaviour, 8 s sooner.
    run = fleet(clock="lockstep", duration=1.0, name="lin-gone", run_extra="lockstep_law_wait_s = 2.0")
    run.wait_sim_tick(ARMED_BY_TICK)
    killed_at = time.monotonic()
    run.kill("linearizer")
    summary = run.wait(timeout_s=120)
    assert summary["completed"], "one 2 s wait for the missing law, then virtual time runs on"
    assert time.monotonic() - killed_at >= 2.0  # the boards did wait the 2 s before giving up
    for b in range(3):
        res = run.result(f"board{b}")
        assert res["health"]["law_waits_given_up"] == 1, res["health"]
        assert res["mode"] == "safe" and res["safe_reason"] == "law_timeout", res
        # Which law was the last depends on when (in wall time) the kill landed, so safe_tick is not fixed.
        # The watchdog's bound is: SAFE at the first tick more than law_timeout after the last swap.
        last_swap = max(law["tick"] for law in applied(run, b))
        assert last_swap >= ARMED_BY_TICK - 2 * 80
        assert res["safe_tick"] - last_swap == LAW_TIMEOUT_TICKS + 1, (res["safe_tick"], last_swap)


def test_killed_plant_lets_boards_exit_cleanly(fleet):
    run = fleet(clock="realtime", duration=30.0, name="plant-fault")
    run.wait_sim_tick(ARMED_BY_TICK)
    run.kill("plant")
    summary = run.wait(timeout_s=60)
    assert not summary["completed"]
    for b in range(3):
        assert run.result(f"board{b}")["exit_reason"] == "plant gone"
    assert any("board" in e and "exit code 0" in e for e in summary["events"]), summary["events"]


def _tamper(payload: bytes, **changes) -> bytes:
    """Re-pack a valid message with some wire fields replaced (bypasses the constructor's checks)."""
    import msgpack

    wire = msgpack.unpackb(payload, raw=False)
    wire.update(changes)
    return msgpack.packb(wire, use_bin_type=True)


# The intruder's signature: sender "intruder", this seq (far above the real ones, which are wall-clock µs, so
# an order check across senders would let such a law through), A = 0 and b = 2 Nm.
INTRUDER_SEQ = 10**17
REASONS = ("malformed", "wrong_board", "shape", "non_finite", "version", "stale_seq", "unexpected_sender")


def test_bad_input_on_a_board_key_is_rejected_counted_and_never_applied(fleet):
    import zenoh

    from vhfi.nodes.transport.config import make_config
    from vhfi.schema import ArmCommand, FeedbackLaw, Health, board_arm_key, board_health_key, board_law_key, decode, encode

    # Long enough never to end by itself (the put loop below may take a minute): stopped once counted.
    run = fleet(clock="realtime", duration=600.0, name="bad-input")
    run.wait_sim_tick(ARMED_BY_TICK)

    def law(board_id=0, **kw):
        fields = dict(sender="intruder", seq=INTRUDER_SEQ, tick=1, board_id=board_id, A_rows=np.zeros((2, 12)),
                      b_nm=np.full(2, 2.0), apply_tick=1, state_tick=0, mode="interp")  # fmt: skip
        fields.update(kw)
        return encode(FeedbackLaw(**fields))

    good = law()
    bad_payloads = {
        "malformed": b"\x93not a law",
        "wrong_board": law(board_id=1),
        "shape": _tamper(good, A_rows={"shape": [2, 10], "dtype": "<f8", "data": np.zeros(20).tobytes()}),
        "non_finite": _tamper(good, b_nm={"shape": [2], "dtype": "<f8", "data": np.array([np.nan, 1.0]).tobytes()}),
        "version": _tamper(good, version=99),
        "stale_seq": law(sender="linearizer", seq=1),
        "unexpected_sender": good,  # a valid law for this board, from a sender that is not the linearizer
    }
    health: list[Health] = []
    counted_health: list[Health] = []  # Health sent after the board had rejected every kind, the disarm too
    counted = threading.Event()

    def on_health(sample) -> None:
        h = decode(sample.payload.to_bytes(), Health)
        health.append(h)
        c = h.counters
        if all(c[f"law_{r}"] >= 1 for r in REASONS) and c["arm_wrong_board"] >= 1 and c["arm_malformed"] >= 1:
            counted_health.append(h)
            counted.set()

    with zenoh.open(make_config("peer", connect=[run.endpoint_for_tests()])) as session:
        sub = session.declare_subscriber(board_health_key("bolt", 0), on_health)
        pub = session.declare_publisher(board_law_key("bolt", 0))
        pub_arm = session.declare_publisher(board_arm_key("bolt", 0))
        first_put_tick = run.sim_tick()
        # Until the board's own Health counts every one of them: the route from here to the board works.
        for _ in range(600):
            for payload in bad_payloads.values():
                pub.put(payload)
            # A disarm addressed to another board, and garbage, on the arm key.
            pub_arm.put(encode(ArmCommand(sender="intruder", seq=INTRUDER_SEQ, tick=0, board_id=2, arm=False)))
            pub_arm.put(b"\xc1")
            if counted.wait(0.1):
                break
        sub.undeclare()
    assert counted.is_set(), f"the board never counted every bad input; last Health {health[-1:]}"
    run.stop()
    counters = run.result("board0")["health"]
    for reason in REASONS:
        assert counters[f"law_{reason}"] >= 1, (reason, counters)
    assert counters["arm_wrong_board"] >= 1 and counters["arm_malformed"] >= 1, counters
    # Nothing the intruder sent was applied: the board's record of applied laws holds the linearizer's
    # laws, each with its seq and digest, and none with the intruder's sender, seq or law.
    laws = applied(run, 0, recent_only=True)
    assert laws[0]["tick"] <= first_put_tick, "the record holds every law since the first forged put"
    assert len(laws) > 100 and {law["sender"] for law in laws} == {"linearizer"}, laws[:3]
    assert all(law["seq"] < INTRUDER_SEQ for law in laws) and len({law["seq"] for law in laws}) == len(laws)
    forged = {law_digest(np.zeros((2, 12)), np.full(2, 2.0)), law_digest(np.zeros((2, 12)), np.array([np.nan, 1.0]))}
    assert not forged & {law["digest"] for law in laws}
    # And the disarm would have left the board idle: it was still armed after rejecting it (read before the
    # stop, which ends the run however the board was).
    assert counted_health[0].mode == "armed", counted_health[0]
