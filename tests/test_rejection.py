"""A rejected linearization, alike in both executors: counted, no law applied, the boards' law watchdog decides.

In the fleet the linearizer tells each board that no law comes for that apply tick (a "withheld"
FeedbackLaw), so that lockstep boards run on at once and stay bit-identical to in-process.

The controllers (tests/fakes/faulty_controllers.py) are the run's ID controller until a state tick, then
return NaN or an A beyond the linearizer's bound. They are named "package.module:Class", so the fleet's
controller node imports the same class.
"""

from __future__ import annotations

import os
import pathlib
from typing import NamedTuple

import numpy as np
import pytest

from vhfi.boards.state import IDLE
from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.controllers.factory import make_controller
from vhfi.dynamics.inprocess.executor import InProcessExecutor
from vhfi.dynamics.linearizer import RejectionRecord
from vhfi.dynamics.inprocess.experiment import run_one
from vhfi.dynamics.parameters import SafetyParams
from vhfi.dynamics.run_config import RunConfig

from .fakes import faulty_controllers

FAKES = "tests.fakes.faulty_controllers"
MISFITS = "tests.fakes.misfit_controllers"
REPO = pathlib.Path(__file__).resolve().parents[1]
NAN = "controller output holds NaN or inf"
BOUND = "|A| reaches 2.5e+06, above the sanity bound 1e+06"


def faulty(name: str, duration_s: float = 0.1, **kw) -> RunConfig:
    return RunConfig(controller=f"{FAKES}:{name}", kp=1000.0, duration_s=duration_s, settle_s=0.0, **kw)


class WatchdogPlan(NamedTuple):
    """What the boards must do if every linearization from some tick on is rejected, derived from a RunConfig."""

    period: int  # [ticks] between controller evaluations
    publish: int  # [ticks] between state publications
    laws_per_board: int  # the good laws, all applied
    last_good_state: int  # state tick of the last good law
    safe_tick: int  # the watchdog trips at the first tick k with k - last swap > law timeout


def watchdog_schedule(cfg: RunConfig, from_tick: int) -> WatchdogPlan:
    fw = cfg.firmware_config()
    period = cfg.controller_period_ticks
    last_good_state = from_tick - period
    last_swap = last_good_state + cfg.latency_ticks
    return WatchdogPlan(period, fw.publish_every_ticks, last_good_state // period + 1, last_good_state,
                        last_swap + fw.law_timeout_ticks + 1)  # fmt: skip


# -- in-process --------------------------------------------------------------------------------------
def test_always_nan_sends_no_law_and_the_boards_never_arm():
    cfg = faulty("NanAlways")
    # Built here and handed over: make_controller would refuse it up front (its first evaluation is NaN), and
    # this test is about what the linearizer and boards do when such outputs come at run time.
    ex = InProcessExecutor(cfg, controller=faulty_controllers.NanAlways(cfg))
    traj = ex.run()  # no traceback: the run goes to its end
    assert not traj.aborted, traj.abort_reason
    assert traj.t_s[-1] == pytest.approx(cfg.duration_s + 1 / 40_000)
    n_evaluations = len(range(0, cfg.last_tick + 1, cfg.controller_period_ticks))
    assert traj.controller_evaluations == n_evaluations == 51
    assert traj.rejections.count == n_evaluations
    assert traj.rejections.first_reason == f"linearization at tick 0 rejected: {NAN}"
    assert traj.rejections.last_reason == f"linearization at tick {cfg.last_tick} rejected: {NAN}"
    assert traj.laws_applied == 0
    assert np.all(traj.board_mode == IDLE)  # never armed, so no law to lapse: the safe law throughout
    assert all(ex.bank.status(b).safe_latches == 0 for b in range(3))


@pytest.mark.parametrize(("name", "reason"), [("NanFrom800", NAN), ("HugeGainFrom800", BOUND)])
def test_rejections_from_a_tick_on_let_the_law_watchdog_latch_safe(name, reason):
    cfg = faulty(name)
    from_tick = getattr(faulty_controllers, name).FROM_TICK
    plan = watchdog_schedule(cfg, from_tick)
    assert (plan.laws_per_board, plan.last_good_state, plan.safe_tick) == (10, 720, 961)
    ex = InProcessExecutor(cfg)
    traj = ex.run()
    assert traj.aborted
    assert traj.abort_reason == "board SAFE: 0=law_timeout, 1=law_timeout, 2=law_timeout"
    # The run stops at the first publication at or after the latch; evaluations before it were rejected.
    stop_tick = -(-plan.safe_tick // plan.publish) * plan.publish
    assert traj.abort_time_s == pytest.approx(stop_tick / 40_000)
    rejected_ticks = list(range(from_tick, stop_tick, plan.period))
    assert rejected_ticks == [800, 880, 960]
    assert traj.rejections.count == len(rejected_ticks)
    assert traj.rejections.first_reason == f"linearization at tick {rejected_ticks[0]} rejected: {reason}"
    assert traj.rejections.last_reason == f"linearization at tick {rejected_ticks[-1]} rejected: {reason}"
    for b in range(3):
        status = ex.bank.status(b)
        assert (status.mode, status.safe_reason, status.safe_tick) == ("safe", "law_timeout", plan.safe_tick)
        # No law from a rejected linearization: the last one applied is the last good one.
        assert status.laws_applied == plan.laws_per_board
        assert status.law_state_tick == plan.last_good_state
    assert traj.laws_applied == 3 * plan.laws_per_board
    # Against the plain ID run: bit for bit the same until the first rejected law would have applied, then
    # not, because the boards kept the last good law instead.
    reference = InProcessExecutor(cfg.replace(controller="id")).run()
    n_same = int(np.sum(traj.t_s * 40_000 <= from_tick + cfg.latency_ticks + 1.5))
    assert n_same == 22
    np.testing.assert_array_equal(traj.q_rad[:n_same], reference.q_rad[:n_same])
    assert not np.array_equal(traj.q_rad[n_same], reference.q_rad[n_same])


def test_with_a_watchdog_that_waits_every_rejection_to_the_end_is_counted():
    # Law timeout 1 s: the boards hold the last good law, so the run goes on and the count covers all of it.
    cfg = faulty("HugeGainFrom800ThenNanFrom1600", safety=SafetyParams(law_timeout_s=1.0))
    ex = InProcessExecutor(cfg)
    traj = ex.run()
    assert not traj.aborted, traj.abort_reason
    assert traj.rejections.count == len(range(800, cfg.last_tick + 1, 80)) == 41
    assert (traj.rejections.first_tick, traj.rejections.last_tick) == (800, cfg.last_tick)
    assert traj.rejections.first_reason == f"linearization at tick 800 rejected: {BOUND}"
    assert traj.rejections.last_reason == f"linearization at tick {cfg.last_tick} rejected: {NAN}"
    assert [ex.bank.status(b).law_state_tick for b in range(3)] == [720] * 3
    assert traj.laws_applied == 3 * 10


def test_the_runs_json_record_carries_the_rejections():
    record = run_one(faulty("HugeGainFrom800")).record
    assert record["rejected_linearizations"] == 3
    assert record["first_rejection"] == f"linearization at tick 800 rejected: {BOUND}"
    assert record["last_rejection"] == f"linearization at tick 960 rejected: {BOUND}"
    assert record["aborted"] and "law_timeout" in record["abort_reason"]


# -- user controllers ("package.module:Class") -------------------------------------------------------
@pytest.mark.parametrize(("name", "message"), [
    ("NanAlways", r"at the home posture its tau or A holds NaN or inf"),
    ("RaisesInEvaluate", r"evaluate\(0, home posture\) raised ZeroDivisionError: no gains"),
    ("WrongShape", r"gave tau of shape \(5,\) and A of shape \(6, 12\); expected \(6,\) and \(6, 12\)"),
])  # fmt: skip
def test_a_controller_whose_first_evaluation_fails_is_refused_before_any_tick(name, message):
    module = MISFITS if name != "NanAlways" else FAKES
    with pytest.raises(ConfigError, match=message):
        make_controller(RunConfig(controller=f"{module}:{name}"))


def test_a_user_controller_is_built_from_the_run_config():
    cfg = faulty("NanFrom800")
    controller = make_controller(cfg)
    assert isinstance(controller, faulty_controllers.NanFrom800)
    assert controller.rate_hz == cfg.controller_rate_hz
    assert controller.inner.kp == cfg.kp  # constructed from this RunConfig, not from defaults


@pytest.mark.parametrize(
    ("controller", "message"),
    [
        ("tests.fakes.no_such_module:Thing", r"cannot import module 'tests\.fakes\.no_such_module': ModuleNotFoundError"),
        (f"{MISFITS}:Missing", r"module 'tests\.fakes\.misfit_controllers' has no class 'Missing'"),
        (f"{MISFITS}:NOT_A_CLASS", r"has no class 'NOT_A_CLASS'"),
        (f"{MISFITS}:NoEvaluate",
         r"class NoEvaluate has no evaluate or torque method; a controller needs name \(str\), rate_hz"),
        ("tests.fakes:", r"a user controller is named 'package\.module:Class'"),
        ("a:b:c", r"a user controller is named 'package\.module:Class'"),
        ("lqr", r"unknown controller 'lqr'; valid: id, rl, mpc, stand, or a user controller 'package\.module:Class'"),
    ],
)
def test_a_bad_controller_name_fails_when_the_run_config_is_built(controller, message):
    with pytest.raises(ConfigError, match=message):
        RunConfig(controller=controller)


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("WrongRate", r"rate_hz is 250\.0 but the run's controller_rate_hz is 500\.0; they must be equal"),
        ("NoName", r"NoName\(cfg\) does not fit the controller API; it needs name \(str\)"),
        ("FailingInit", r"FailingInit\(cfg\) failed: RuntimeError: no hardware here"),
    ],
)
def test_a_class_that_does_not_fit_the_api_fails_when_built(name, message):
    cfg = RunConfig(controller=f"{MISFITS}:{name}")
    with pytest.raises(ConfigError, match=message):
        make_controller(cfg)
    with pytest.raises(ConfigError, match=message):
        InProcessExecutor(cfg)


# -- fleet -------------------------------------------------------------------------------------------
def test_controller_node_sends_only_the_reason_for_what_the_wire_cannot_carry():
    """The fleet's ControllerLoop on a fed sequence of BoardStates: no processes, no transport."""
    from vhfi.dynamics.robot import Q_HOME_RAD
    from vhfi.nodes.controller_node import ControllerLoop
    from vhfi.schema import BoardState, Linearization, decode, encode

    cfg = faulty("HugeGainFrom800ThenNanFrom1600")
    sent: list[bytes] = []
    loop = ControllerLoop(cfg, pub=type("Pub", (), {"put": staticmethod(sent.append)})())
    loop.running = True
    for tick in range(0, 2001, 40):
        for b, rows in enumerate(cfg.firmware_config().joint_index):
            loop.on_payload(encode(BoardState(
                sender=f"board{b}", seq=tick + 1, tick=tick, board_id=b, joint_index=rows,
                q_rad=Q_HOME_RAD[list(rows)], v_rad_s=np.zeros(2), tau_nm=np.zeros(2), mode="armed", safe_reason="",
                law_seq=-1)))  # fmt: skip
    result = loop.result()
    assert result["evaluations"] == len(range(0, 2001, 80)) == 26
    sent_lins = [m for m in map(decode, sent) if isinstance(m, Linearization)]
    assert [m.state_tick for m in sent_lins] == list(range(0, 2001, 80))  # one message per evaluation
    # The too-large gains go as they are (the linearizer rejects those); a NaN output goes as its reason only,
    # with zeros in place of tau and A, and the linearizer counts it: the controller keeps no rejection count.
    withheld = [m for m in sent_lins if m.withheld]
    assert [m.state_tick for m in withheld] == list(range(1600, 2001, 80))
    assert {m.withheld for m in withheld} == {NAN}
    assert all(not m.tau_nm.any() and not m.A.any() for m in withheld)
    assert all(np.all(np.isfinite(m.A)) and m.A[0, 1] == faulty_controllers.HUGE_GAIN
               for m in sent_lins if 800 <= m.state_tick < 1600)  # fmt: skip
    assert result["withheld_linearizations"] == len(withheld) == 6
    assert "rejected_linearizations" not in result  # the fleet's count is the linearizer's alone


def test_the_controllers_tick_prefilter_drops_only_well_formed_states_between_evaluations():
    """_due reads the tick alone: a state off the controller's period is dropped unread; anything odd goes on
    to the strict decoder, which counts it (a bool, a float or a missing tick, garbage, deep nesting)."""
    import msgpack

    from vhfi.nodes.controller_node import _due

    def state(tick) -> bytes:
        return msgpack.packb({"kind": "board_state", "tick": tick, "q_rad": {"data": b"\0" * 16}}, use_bin_type=True)

    assert _due(state(80), period=80, last_tick=0) and not _due(state(80), period=80, last_tick=80)
    assert not _due(state(40), period=80, last_tick=0)  # a 1 kHz sample between 500 Hz evaluations
    odd = [state(True), state(80.0), state("80"), msgpack.packb({"kind": "board_state"}), b"\xc1", b"\x91" * 5000]
    assert all(_due(p, period=80, last_tick=0) for p in odd)


def test_a_withheld_apply_tick_releases_a_lockstep_board_as_a_law_would():
    """Mailbox.post_withheld: READY_APPLY (the tick the firmware thread may run through) under the arm rule."""
    from vhfi.nodes.dataplane.mailbox import LAWS_IN, READY_APPLY, Mailbox

    mb = Mailbox(n_state=12)
    mb.post_withheld(40)  # no law yet, so no arm is coming: an idle board runs on, as in-process
    assert mb.ctr[READY_APPLY] == 40
    assert mb.post_law(np.zeros((2, 12)), np.zeros(2), apply_tick=120, seq=5, state_tick=80)
    mb.post_withheld(200)  # the law due at 120 still waits for its arm command: 200 must not release it
    assert mb.ctr[READY_APPLY] == 40
    assert mb.post_arm(1, at_tick=120)
    assert mb.ctr[READY_APPLY] == 200
    mb.post_withheld(120)  # an older tick never moves it back
    assert mb.ctr[READY_APPLY] == 200
    assert mb.ctr[LAWS_IN] == 1  # a withheld tick stages nothing


@pytest.fixture
def fleet_with_controller(tmp_path, monkeypatch):
    """A lockstep fleet whose [run] names a user controller; the node processes import it from the repo root."""
    from .fleet_helpers import FleetRun, write_fleet

    # The launcher and its nodes inherit this environment (nodes/fleet/launcher.py): the import of
    # "tests.fakes..." must not depend on the folder pytest was started from.
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p))
    runs = []

    def start(controller: str, duration_s: float) -> FleetRun:
        path = write_fleet(tmp_path, duration=duration_s, name=f"rejection{len(runs)}",
                           run_extra=f'controller = "{controller}"')  # fmt: skip
        run = FleetRun(path, tmp_path / f"run{len(runs)}")
        runs.append(run)
        return run

    yield start
    try:
        # FleetRun.wait() read the process table when the launcher had exited by itself, before any cleanup
        # kill; None means it never did.
        left = {run.run_dir.name: run.leftovers for run in runs}
        assert all(procs == [] for procs in left.values()), f"processes left behind (None: launcher hung): {left}"
    finally:
        for run in runs:
            run.close()


def test_fleet_with_a_bad_controller_name_fails_before_any_node_starts(tmp_path):
    from vhfi.nodes.fleet.launcher import FleetRunError, fleet_up

    from .fleet_helpers import write_fleet

    path = write_fleet(tmp_path)
    path.write_text(path.read_text().replace("[run]\n", '[run]\ncontroller = "tests.fakes.no_such_module:X"\n', 1))
    with pytest.raises(FleetRunError, match=r"cannot import module 'tests\.fakes\.no_such_module'"):
        fleet_up(str(path), run_dir=str(tmp_path / "run"), quiet=True)
    assert not (tmp_path / "run").exists()  # refused before the run folder, the router or any node


def test_fleet_counts_rejections_sends_no_law_and_latches_safe_like_in_process(fleet_with_controller):
    name = "HugeGainFrom800ThenNanFrom1600"
    # To tick 4040: the last evaluation's (4000) apply tick is in the run, so the boards wait for the linearizer to
    # have handled it, and its count cannot race the stop.
    cfg = faulty(name, duration_s=0.101)
    cls = getattr(faulty_controllers, name)
    plan = watchdog_schedule(cfg, cls.FROM_TICK)
    last_evaluation = cfg.last_tick - cfg.latency_ticks
    assert (cfg.last_tick, last_evaluation % plan.period) == (4040, 0)
    run = fleet_with_controller(f"{FAKES}:{name}", cfg.duration_s)
    summary = run.wait(timeout_s=300.0)
    assert summary["completed"], (summary["events"], run.launcher_log())

    # Every rejection counted once, both reasons, in order, by the linearizer. A NaN cannot go on the wire, so the
    # controller node sends only its reason (ticks 1600..4000); the linearizer rejects |A| itself (800..1520).
    controller, linearizer = run.result("controller"), run.result("linearizer")
    assert controller["evaluations"] == len(range(0, cfg.last_tick + 1, plan.period)) == 51
    nan_ticks = range(cls.NAN_TICK, last_evaluation + 1, plan.period)
    bound_ticks = range(cls.FROM_TICK, cls.NAN_TICK, plan.period)
    assert controller["withheld_linearizations"] == len(nan_ticks) == 31
    assert linearizer["rejected_linearizations"] == len(nan_ticks) + len(bound_ticks) == 41
    assert linearizer["first_rejection"] == f"linearization at tick 800 rejected: {BOUND}"
    assert linearizer["last_rejection"] == f"linearization at tick {last_evaluation} rejected: {NAN}"
    assert linearizer["laws_sent"] == 3 * plan.laws_per_board
    assert linearizer["laws_withheld"] == 3 * 41
    for key in ("rejected_linearizations", "first_rejection", "last_rejection"):
        assert summary[key] == linearizer[key], key

    for b in range(3):
        board = summary["boards"][f"board{b}"]
        # The watchdog decided, in virtual time, at the very tick it does in-process.
        assert (board["mode"], board["safe_reason"], board["safe_tick"]) == ("safe", "law_timeout", plan.safe_tick)
        assert board["laws_applied"] == plan.laws_per_board  # no law from a rejected linearization
        # Told that no law comes for 840, 920, ..., lockstep boards never wait for one in vain.
        assert (board["health"]["laws_withheld"], board["health"]["law_waits_given_up"]) == (41, 0)

    # In-process, the same controller: the same bits up to the tick that run stops at (its first SAFE sample).
    reference = InProcessExecutor(cfg).run()
    assert reference.aborted and reference.rejections.count == 3
    fleet_traj = np.load(run.run_dir / "results" / "trajectory.npz")
    n = len(reference.t_s)
    np.testing.assert_array_equal(fleet_traj["q_rad"][:n], reference.q_rad)
    np.testing.assert_array_equal(fleet_traj["v_rad_s"][:n], reference.v_rad_s)


def test_lockstep_fleet_with_single_rejections_stays_bit_identical_to_in_process(fleet_with_controller):
    """One NaN evaluation (refused by the controller node) at 800, one |A| beyond the bound (refused by the
    linearizer) at 1600, good ones around them: the boards keep their law for one period each time, as in-process,
    and the whole run is the same bits."""
    name = "NanAt800HugeGainAt1600"
    cls = getattr(faulty_controllers, name)
    cfg = faulty(name, duration_s=0.5)
    reference = InProcessExecutor(cfg).run()
    assert not reference.aborted, reference.abort_reason  # one missing law is well inside the law timeout
    assert reference.rejections == RejectionRecord().added(cls.NAN_TICK, NAN).added(cls.BOUND_TICK, BOUND)
    n_evaluations = len(range(0, cfg.last_tick + 1, cfg.controller_period_ticks))
    # Every law but the two rejected ones and the last, which would apply after the run's end.
    assert reference.laws_applied == 3 * (n_evaluations - 3) == 744
    # Not the plain ID run: the two missing laws changed the trajectory, so the comparison below can see them.
    assert reference.sha256() != InProcessExecutor(cfg.replace(controller="id")).run().sha256()

    run = fleet_with_controller(f"{FAKES}:{name}", cfg.duration_s)
    summary = run.wait(timeout_s=300.0)
    assert summary["completed"], (summary["events"], run.launcher_log())
    assert summary["trajectory_sha256"] == reference.sha256()
    assert summary["rejected_linearizations"] == 2
    assert summary["first_rejection"] == f"linearization at tick {cls.NAN_TICK} rejected: {NAN}"
    assert summary["last_rejection"] == f"linearization at tick {cls.BOUND_TICK} rejected: {BOUND}"
    assert run.result("controller")["withheld_linearizations"] == 1  # the NaN one; the linearizer saw |A|
    for b in range(3):
        board = summary["boards"][f"board{b}"]
        assert board["safe_reason"] != "law_timeout", board  # the watchdog never tripped
        assert board["laws_applied"] == reference.laws_applied // 3
        assert (board["health"]["laws_withheld"], board["health"]["law_waits_given_up"]) == (2, 0)
