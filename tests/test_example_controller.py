"""The controller API from a user's side: examples/joint_pd, and controllers that give τ only."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from vhfi.dynamics.controllers.base import finite_difference_jacobian
from vhfi.dynamics.controllers.factory import make_controller
from vhfi.dynamics.controllers.jacobian import jacobian_source
from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.inprocess.experiment import run_one
from vhfi.dynamics.robot import N_JOINTS, Q_HOME_RAD
from vhfi.dynamics.run_config import RunConfig

from .fakes import torque_only_controllers as fakes

EXAMPLE = pathlib.Path(__file__).resolve().parents[1] / "examples" / "joint_pd"
def states(n: int, seed: int = 11) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [np.concatenate([Q_HOME_RAD + rng.uniform(-0.3, 0.3, N_JOINTS), rng.uniform(-2, 2, N_JOINTS)])
            for _ in range(n)]  # fmt: skip


@pytest.fixture
def example_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLE))  # as its README's PYTHONPATH does


def test_the_examples_own_jacobian_equals_finite_differences(example_on_path):
    controller = make_controller(RunConfig(controller="joint_pd:JointPD", kp=1000.0))
    assert type(controller).__name__ == "JointPD"  # it gives its own A: vhfi takes the controller as it is
    for i, x in enumerate(states(5)):
        tau, A = controller.evaluate(0.01 * i, x)
        np.testing.assert_allclose(tau, controller.torque(0.01 * i, x))
        np.testing.assert_allclose(A, finite_difference_jacobian(controller, 0.01 * i, x), atol=1e-6)


def test_the_example_runs_zoh_and_interp_and_its_record_names_the_jacobians_source(example_on_path):
    for mode in ("zoh", "interp"):
        record = run_one(RunConfig(controller="joint_pd:JointPD", kp=1000.0, mode=mode, duration_s=1.0)).record
        assert record["jacobian_source"] == "controller" and record["controller"] == "joint_pd:JointPD"
        assert not record["aborted"], record["abort_reason"]
        assert record["pos_err_mm"]["p50"] < 10.0, record["pos_err_mm"]  # on the circle, roughly: a joint PD


@pytest.mark.parametrize(("name", "source", "atol"), [("LinearTorque", "finite_differences", 1e-6),
                                                      ("ReusesItsBuffer", "finite_differences", 1e-6),
                                                      # its weights were float32: rounded at 1e-7
                                                      ("TorchTorque", "torch.func", 1e-6)])  # fmt: skip
def test_a_controller_that_gives_only_torque_gets_its_jacobian_derived(name, source, atol):
    spec = f"tests.fakes.torque_only_controllers:{name}"
    controller = make_controller(RunConfig(controller=spec))
    assert jacobian_source(controller) == source
    exact = fakes.LinearTorque(RunConfig())
    for x in states(3):
        tau, A = controller.evaluate(0.0, x)
        assert tau.dtype == A.dtype == np.float64
        np.testing.assert_allclose(tau, exact.torque(0.0, x), rtol=0, atol=atol)
        np.testing.assert_allclose(A, exact.exact_A(x), rtol=0, atol=atol)
    # Through a run, and through the fleet's controller loop, the record names the source.
    assert run_one(RunConfig(controller=spec, duration_s=0.05)).record["jacobian_source"] == source
    from vhfi.nodes.controller_node import ControllerLoop

    loop = ControllerLoop(RunConfig(controller=spec), pub=None)
    assert loop.result()["jacobian_source"] == source


def test_a_forward_method_without_a_torch_module_is_no_controller():
    with pytest.raises(ConfigError, match="gives neither evaluate.*nor torque.*nor \\(a torch.nn.Module\\) forward"):
        make_controller(RunConfig(controller="tests.fakes.torque_only_controllers:ForwardOnly"))


def test_a_built_in_controller_gives_its_own_jacobian():
    assert jacobian_source(make_controller(RunConfig())) == "controller"
    assert run_one(RunConfig(duration_s=0.05)).record["jacobian_source"] == "controller"


def test_vhfi_experiment_run_sweeps_a_user_controller_and_writes_its_json(example_on_path, tmp_path):
    import json

    from vhfi.nodes.cli.main import main

    out = tmp_path / "run.json"
    assert main(["experiment", "run", "--controller", "joint_pd:JointPD", "--kp", "500,1000", "--modes", "zoh,interp",
                 "--duration", "0.2", "--workers", "1", "--json", str(out)]) == 0  # fmt: skip
    payload = json.loads(out.read_text())
    assert payload["experiment"] == "run" and payload["controller"] == "joint_pd:JointPD"
    runs = {(r["kp"], r["mode"]): r["jacobian_source"] for r in payload["runs"]}
    assert runs == {(kp, mode): "controller" for kp in (500.0, 1000.0) for mode in ("zoh", "interp")}


def test_a_controller_parameter_reaches_the_users_class_from_the_flag_and_the_fleet_table(example_on_path):
    from vhfi.nodes.cli.main import build_parser
    from vhfi.nodes.cli.run_flags import run_config_from_args

    default = make_controller(RunConfig(controller="joint_pd:JointPD", kp=1000.0))
    args = build_parser().parse_args(["experiment", "run", "--controller", "joint_pd:JointPD",
                                      "--controller-param", "joint_kp_per_task_kp=0.008"])  # fmt: skip
    from_flag = make_controller(run_config_from_args(args).replace(kp=1000.0))  # Kp is a sweep axis: set per run
    from_table = make_controller(RunConfig.from_table({"controller": "joint_pd:JointPD", "kp": 1000.0,
                                                       "controller_params": {"joint_kp_per_task_kp": 0.008}}, 1.0))
    assert from_flag.kp == from_table.kp == 2 * default.kp == 8.0
    record = run_one(RunConfig(controller="joint_pd:JointPD", controller_params=(("joint_kp_per_task_kp", 0.008),),
                               duration_s=0.05)).record  # fmt: skip
    assert record["controller_params"] == {"joint_kp_per_task_kp": 0.008}


def test_rl_with_its_folder_is_one_controller_spec():
    from vhfi.dynamics.controllers.policy import PolicyController

    policy = str(pathlib.Path(__file__).resolve().parents[1] / "policies" / "circle")
    cfg = RunConfig(controller=f"rl:{policy}", controller_rate_hz=200.0)
    assert (cfg.controller, cfg.policy_path) == ("rl", policy) and cfg == RunConfig(controller="rl", policy_path=policy,
                                                                                    controller_rate_hz=200.0)
    assert isinstance(make_controller(cfg), PolicyController)
    with pytest.raises(ConfigError, match="names a policy, and policy_path another"):
        RunConfig(controller=f"rl:{policy}", policy_path="elsewhere", controller_rate_hz=200.0)
    with pytest.raises(ConfigError, match="controller 'id' takes no controller_params"):
        RunConfig(controller_params=(("gain", 1.0),))


def test_a_realtime_rate_the_controller_cannot_keep_is_refused_naming_the_jacobians_source():
    from vhfi.dynamics.controllers.jacobian import check_rate_budget

    home = np.concatenate([Q_HOME_RAD, np.zeros(N_JOINTS)])
    slow = make_controller(RunConfig(controller="tests.fakes.torque_only_controllers:SlowTorque"))
    with pytest.raises(ConfigError, match=r"takes \d+ µs per evaluation \(A from finite_differences\), more than its "
                                          r"2000 µs period at 500 Hz"):  # fmt: skip
        check_rate_budget(slow, home, samples=3)
    assert check_rate_budget(make_controller(RunConfig()), home) < 2000.0  # ID with its analytic A keeps 500 Hz


def test_the_example_on_solo12_gives_its_own_exact_jacobian_and_tracks_four_feet(example_on_path):
    from vhfi.dynamics.controllers.timing import random_states_near_home

    cfg = RunConfig(robot="solo12", controller="joint_pd:JointPD", kp=1000.0, duration_s=0.5)
    controller = make_controller(cfg)
    assert controller.q_star.shape[1] == 12
    for i, x in enumerate(random_states_near_home(3, seed=5, q_home_rad=np.array(cfg.robot_file.home_rad))):
        tau, A = controller.evaluate(0.01 * i, x)
        assert tau.shape == (12,) and A.shape == (12, 24)
        np.testing.assert_allclose(A, finite_difference_jacobian(controller, 0.01 * i, x), atol=1e-6)
    record = run_one(cfg).record
    assert record["robot"] == "solo12" and record["jacobian_source"] == "controller"
    assert not record["aborted"], record["abort_reason"]
    assert record["pos_err_mm"]["p50"] < 15.0, record["pos_err_mm"]  # the four feet near their circles
