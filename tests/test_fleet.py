"""The distributed fleet: lockstep equals in-process bit for bit; faults are survived; no orphans."""

from __future__ import annotations

import time

import pytest

from vhfi.dynamics.executor import InProcessExecutor
from vhfi.dynamics.run_config import RunConfig

from .fleet_helpers import FleetRun, next_port, processes_mentioning, write_fleet


@pytest.fixture
def fleet(tmp_path):
    runs = []

    def start(**kw) -> FleetRun:
        run = FleetRun(write_fleet(tmp_path, **kw), tmp_path / f"run{len(runs)}")
        runs.append(run)
        return run

    yield start
    leftovers = {}
    for run in runs:
        run.close()
        time.sleep(0.2)
        alive = processes_mentioning(str(run.run_dir))
        if alive:
            leftovers[str(run.run_dir)] = alive
    assert not leftovers, f"processes left behind: {leftovers}"


def test_lockstep_fleet_equals_in_process_bit_for_bit(fleet):
    run = fleet(clock="lockstep", duration=0.5, kp=1000.0, mode="interp")
    summary = run.wait()
    assert summary["completed"], summary["events"]
    reference = InProcessExecutor(RunConfig(kp=1000.0, mode="interp", duration_s=0.5, settle_s=0.125)).run()
    assert summary["trajectory_sha256"] == reference.sha256()
    assert run.result("plant")["log_samples"] == len(reference.t_s)
    for b in range(3):
        assert summary["boards"][f"board{b}"]["laws_applied"] == 250


def test_lockstep_rl_fleet_equals_in_process_bit_for_bit(tmp_path):
    import pathlib

    from vhfi.nodes.fleet.launcher import fleet_up

    repo = pathlib.Path(__file__).resolve().parents[1]
    text = (repo / "deploy" / "bolt-rl.toml").read_text()
    fleet_file = tmp_path / "bolt-rl.toml"  # the shipped file, on a port of the test's own
    fleet_file.write_text(text.replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{next_port()}")
                          .replace('"policies/circle"', f'"{repo / "policies" / "circle"}"'))  # fmt: skip
    summary = fleet_up(str(fleet_file), duration_s=0.5, run_dir=str(tmp_path / "rl"), quiet=True)
    assert summary["completed"], summary["events"]
    cfg = RunConfig(controller="rl", policy_path=str(repo / "policies" / "circle"), controller_rate_hz=200.0,
                    mode="interp", duration_s=0.5, settle_s=0.125)  # fmt: skip
    assert summary["trajectory_sha256"] == InProcessExecutor(cfg).run().sha256()
    assert not processes_mentioning(str(tmp_path / "rl"))


def test_killed_board_makes_its_peers_latch_stale_peer(fleet):
    run = fleet(clock="realtime", duration=2.0, name="board-fault")
    run.wait_started()
    time.sleep(2.0)  # armed and tracking
    run.kill("board1")
    summary = run.wait()
    died = run.result("plant")["boards_died"]
    assert [d["board"] for d in died] == [1]
    died_tick = died[0]["tick"]
    assert any("board1" in e and "killed by signal SIGKILL" in e for e in summary["events"]), summary["events"]
    for b in (0, 2):
        res = run.result(f"board{b}")
        assert res["mode"] == "safe" and res["safe_reason"] == "stale_peer", res
        # Within the stale threshold (40 ticks) plus the ring's delay, counted from the last tick board1 ran.
        assert 0 < res["safe_tick"] - died_tick <= 40 + 2 + 2, (res["safe_tick"], died_tick)
    assert summary["completed"], "the plant must keep running without the dead board"


def test_killed_controller_trips_law_timeout_and_restart_recovers(fleet):
    run = fleet(clock="realtime", duration=3.0, controller_restart="on-failure", name="ctrl-fault")
    run.wait_started()
    time.sleep(2.0)
    run.kill("controller")
    summary = run.wait()
    assert summary["completed"]
    assert any("controller" in e and "killed by signal SIGKILL" in e for e in summary["events"]), summary["events"]
    assert any("controller" in e and "restart" in e for e in summary["events"]), summary["events"]
    for b in range(3):
        health = run.result(f"board{b}")["health"]
        assert health["safe_latches"] >= 1, health  # the law watchdog fired
    assert run.result("linearizer")["rearms"] >= 3, "the linearizer re-arms once laws flow again"
    # After the restart the boards track again.
    assert all(run.result(f"board{b}")["mode"] == "armed" for b in range(3)), summary["boards"]


def test_lockstep_boards_give_up_on_a_dead_linearizer_once_and_latch_law_timeout(fleet):
    run = fleet(clock="lockstep", duration=1.0, name="lin-gone")
    run.wait_started()
    time.sleep(1.5)  # armed and tracking
    run.kill("linearizer")
    summary = run.wait(timeout_s=120)
    assert summary["completed"], "one 10 s wait for the missing law, then virtual time runs on"
    for b in range(3):
        res = run.result(f"board{b}")
        assert res["health"]["law_waits_given_up"] == 1, res["health"]
        assert res["mode"] == "safe" and res["safe_reason"] == "law_timeout", res


def test_killed_plant_lets_boards_exit_cleanly(fleet):
    run = fleet(clock="realtime", duration=30.0, name="plant-fault")
    run.wait_started()
    time.sleep(1.5)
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


def test_bad_input_on_a_board_key_is_rejected_counted_and_never_applied(fleet):
    import numpy as np
    import zenoh

    from vhfi.nodes.zenoh_config import make_config
    from vhfi.schema import ArmCommand, FeedbackLaw, Health, board_arm_key, board_health_key, board_law_key, decode, encode

    run = fleet(clock="realtime", duration=3.0, name="bad-input")
    run.wait_started()
    time.sleep(1.5)
    endpoint = (run.run_dir / "run.json").read_text().split('"zenoh_connect": [')[1].split('"')[1]

    def law(board_id=0, **kw):
        fields = dict(sender="intruder", seq=10**15, tick=1, board_id=board_id, A_rows=np.zeros((2, 12)),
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
    }
    health = []
    with zenoh.open(make_config("peer", connect=[endpoint])) as session:
        sub = session.declare_subscriber(board_health_key("bolt", 0), lambda s: health.append(s.payload.to_bytes()))
        pub = session.declare_publisher(board_law_key("bolt", 0))
        pub_arm = session.declare_publisher(board_arm_key("bolt", 0))
        time.sleep(0.5)
        for payload in bad_payloads.values():
            pub.put(payload)
        # A disarm addressed to another board, and garbage, on the arm key.
        pub_arm.put(encode(ArmCommand(sender="intruder", seq=10**15, tick=0, board_id=2, arm=False)))
        pub_arm.put(b"\xc1")
        time.sleep(3.0)
        sub.undeclare()
    summary = run.wait()
    assert summary["completed"]
    counters = run.result("board0")["health"]
    for reason in ("malformed", "wrong_board", "shape", "non_finite", "version", "stale_seq"):
        assert counters[f"law_{reason}"] >= 1, (reason, counters)
    assert counters["arm_wrong_board"] >= 1 and counters["arm_malformed"] >= 1, counters
    # Nothing the intruder sent was applied: b = 2 Nm on both motors would have saturated them,
    # and the disarm would have left the board idle.
    assert run.result("board0")["mode"] == "armed"
    assert counters["saturated"] == 0, counters
    # And the counters are visible in the board's Health messages.
    seen = [decode(p, Health) for p in health]
    assert seen and max(h.counters["law_non_finite"] for h in seen) >= 1
