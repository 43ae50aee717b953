"""The learned policy: exact Jacobian (closed form and torch.func), policy files, determinism of training."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest
import torch

from vhfi.dynamics.controllers.base import TorqueController, finite_difference_jacobian
from vhfi.dynamics.controllers.policy import (
    N_OBS,
    MlpWeights,
    PolicyController,
    PolicyError,
    TorchPolicyController,
    load_policy,
    save_policy,
)
from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.inprocess.experiment import board_safe_reasons
from vhfi.dynamics.reference import CircleReference
from vhfi.dynamics.robot import N_JOINTS, N_STATE, Q_HOME_RAD
from vhfi.dynamics.run_config import RunConfig

REFERENCE = CircleReference(radius_m=0.04, frequency_hz=1.0, plane="xz", center_m=(0.0, -0.1, -0.3))


def random_mlp(seed: int, hidden=(64, 64)) -> tuple[MlpWeights, torch.nn.Module]:
    torch.manual_seed(seed)
    sizes = [N_OBS, *hidden, N_JOINTS]
    layers = []
    for i in range(len(sizes) - 1):
        layers.append(torch.nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(torch.nn.Tanh())
    net = torch.nn.Sequential(*layers).double()
    linears = [m for m in net if isinstance(m, torch.nn.Linear)]
    weights = MlpWeights(tuple(m.weight.detach().numpy().copy() for m in linears),
                         tuple(m.bias.detach().numpy().copy() for m in linears), 1.0)  # fmt: skip
    return weights, net


def random_states(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = Q_HOME_RAD + rng.uniform(-0.5, 0.5, (n, N_JOINTS))
    v = rng.uniform(-5.0, 5.0, (n, N_JOINTS))
    return np.hstack([q, v])


def test_closed_form_jacobian_equals_jacrev_to_1e_6():
    weights, net = random_mlp(0)
    closed = PolicyController(weights, REFERENCE)
    generic = TorchPolicyController(net, REFERENCE)
    worst = 0.0
    for i, x in enumerate(random_states(50)):
        t = 0.013 * i
        tau_c, A_c = closed.evaluate(t, x)
        tau_g, A_g = generic.evaluate(t, x)
        assert A_c.shape == (N_JOINTS, N_STATE)
        np.testing.assert_allclose(tau_c, tau_g, rtol=0, atol=1e-12)
        worst = max(worst, float(np.max(np.abs(A_c - A_g))))
    assert worst < 1e-6, worst


def test_jacobian_is_with_respect_to_the_state_and_matches_finite_differences():
    weights, _ = random_mlp(1)
    ctrl = PolicyController(weights, REFERENCE)
    x = random_states(1, seed=3)[0]
    _, A = ctrl.evaluate(0.2, x)
    A_fd = finite_difference_jacobian(ctrl, 0.2, x, eps=1e-6)
    np.testing.assert_allclose(A, A_fd, rtol=1e-5, atol=1e-8)
    assert isinstance(ctrl, TorqueController)


def test_generic_path_takes_any_torch_module():
    torch.manual_seed(2)
    net = torch.nn.Sequential(torch.nn.Linear(N_OBS, 32), torch.nn.ELU(), torch.nn.Linear(32, N_JOINTS))
    ctrl = TorchPolicyController(net, REFERENCE)
    x = random_states(1, seed=4)[0]
    _, A = ctrl.evaluate(0.1, x)
    np.testing.assert_allclose(A, finite_difference_jacobian(ctrl, 0.1, x, eps=1e-6), rtol=1e-5, atol=1e-8)


def test_policy_files_round_trip(tmp_path):
    weights, _ = random_mlp(3)
    save_policy(tmp_path / "p", weights, {"note": "test"})
    loaded, meta = load_policy(tmp_path / "p")
    assert meta["note"] == "test"
    for a, b in zip(loaded.weights + loaded.biases, weights.weights + weights.biases):
        assert np.array_equal(a, b)


def test_bad_policy_files_fail_at_load_time_with_what_was_expected(tmp_path):
    with pytest.raises(PolicyError, match="no policy here"):
        load_policy(tmp_path / "nothing")
    weights, _ = random_mlp(4)
    save_policy(tmp_path / "corrupt", weights, {})
    (tmp_path / "corrupt" / "policy.npz").write_bytes(b"not a zip file")
    with pytest.raises(PolicyError, match="corrupt"):
        load_policy(tmp_path / "corrupt")
    wrong_in = MlpWeights((np.zeros((8, N_OBS + 1)), np.zeros((N_JOINTS, 8))), (np.zeros(8), np.zeros(N_JOINTS)), 1.0)
    save_policy(tmp_path / "wide", wrong_in, {})
    with pytest.raises(PolicyError, match=f"observation has {N_OBS}"):
        load_policy(tmp_path / "wide")
    wrong_out = MlpWeights((np.zeros((8, N_OBS)), np.zeros((4, 8))), (np.zeros(8), np.zeros(4)), 1.0)
    save_policy(tmp_path / "short", wrong_out, {})
    with pytest.raises(PolicyError, match=f"this robot has {N_JOINTS} joints"):
        load_policy(tmp_path / "short")
    meta = json.loads((tmp_path / "short" / "policy.json").read_text())
    (tmp_path / "short" / "policy.json").write_text(json.dumps({**meta, "format": "other"}))
    with pytest.raises(PolicyError, match="format"):
        load_policy(tmp_path / "short")
    # The run configuration loads the policy when it is built, long before the first tick.
    with pytest.raises(ConfigError, match="no policy here"):
        RunConfig(controller="rl", policy_path=str(tmp_path / "nothing"))
    with pytest.raises(ConfigError, match="needs policy_path"):
        RunConfig(controller="rl")


def test_training_is_deterministic_for_a_seed(tmp_path):
    from vhfi.dynamics.rl.ppo import PpoConfig
    from vhfi.dynamics.rl.train import train

    cfg = PpoConfig(n_envs=4, horizon=16, epochs=2, minibatch=32)
    runs = [train(tmp_path / name, steps=192, seed=seed, cfg=cfg) for name, seed in (("a", 7), ("b", 7), ("c", 8))]
    weights = [load_policy(r.out)[0] for r in runs]
    def curve(run):
        return [{k: v for k, v in point.items() if k != "wall_s"} for point in run.curve]

    assert all(np.array_equal(x, y) for x, y in zip(weights[0].weights, weights[1].weights))
    assert curve(runs[0]) == curve(runs[1])
    assert not all(np.array_equal(x, y) for x, y in zip(weights[0].weights, weights[2].weights))
    assert (runs[0].out / "learning_curve.png").is_file() and (runs[0].out / "policy.json").is_file()


def test_a_policy_runs_in_the_in_process_executor(tmp_path):
    from vhfi.dynamics.inprocess.executor import InProcessExecutor

    weights, _ = random_mlp(5)
    small = MlpWeights(weights.weights[:-1] + (weights.weights[-1] * 1e-3,), weights.biases, 1.0)
    save_policy(tmp_path / "p", small, {})
    cfg = RunConfig(controller="rl", policy_path=str(tmp_path / "p"), controller_rate_hz=200.0, duration_s=0.1,
                    settle_s=0.0)  # fmt: skip
    traj = InProcessExecutor(cfg).run()
    assert traj.controller_evaluations == 21 and traj.laws_applied > 0  # t = 0, 5 ms, ..., 100 ms


SHIPPED = pathlib.Path(__file__).resolve().parents[1] / "policies" / "circle"


def test_the_shipped_policy_loads_and_is_small():
    weights, meta = load_policy(SHIPPED)
    assert sum(W.size for W in weights.weights) < 20_000
    assert meta["plant_profile"] == "nominal" and (SHIPPED / "learning_curve.png").is_file()
    assert meta["train_wall_s"] < 3600, "must train on this machine within the hour"


def experiment_rl(tmp_path: pathlib.Path, profile: str) -> dict:
    """`vhfi experiment rl` on the shipped policy, zoh and interp, 0.5 s each; its JSON."""
    import subprocess
    import sys

    out_json = tmp_path / f"rl-{profile}.json"
    res = subprocess.run([sys.executable, "-m", "vhfi.nodes.cli", "experiment", "rl", "--policy", str(SHIPPED),
                          "--modes", "zoh,interp", "--duration", "0.5", "--profile", profile,
                          "--out", str(tmp_path / f"figs-{profile}"), "--json", str(out_json), "--workers", "1"],
                         capture_output=True, text=True, timeout=600)  # fmt: skip
    assert res.returncode == 0, res.stderr
    return json.loads(out_json.read_text())


def test_experiment_rl_on_hardware_zoh_shakes_to_the_velocity_limit_and_interp_tracks(tmp_path):
    payload = experiment_rl(tmp_path, "hardware")
    assert (tmp_path / "figs-hardware" / "fig4_foot_velocity.png").is_file()
    assert [r["mode"] for r in payload["runs"]] == ["zoh", "interp"]
    zoh, interp = payload["runs"]
    for rec in (zoh, interp):
        assert rec["controller"] == "rl" and rec["profile"] == "hardware", rec
        assert len(rec["trajectory_sha256"]) == 64
    # Held between evaluations, the policy shakes a board past its 30 rad/s limit within 20 ms
    # (measured: abort at 0.023 s, vibration 0.52 rad/s over the 23 ms that ran, 2026-12-16).
    assert zoh["aborted"] and set(board_safe_reasons(zoh["abort_reason"]).values()) == {"limit"}, zoh
    assert zoh["abort_time_s"] < 0.1, zoh
    assert zoh["vibration"] > 0.1, zoh
    # Linearized at 40 kHz, the same policy runs the whole 0.5 s and tracks the circle smoothly (measured:
    # p50 6.6 mm from 0.125 s, vibration 0.0015 rad/s; with no torque the leg swings to 100–300 mm errors).
    assert not interp["aborted"] and interp["duration_s"] == pytest.approx(0.5, abs=1e-3), interp
    assert interp["pos_err_mm"]["p50"] < 10.0, interp
    assert interp["vibration"] < 0.01, interp
    assert zoh["vibration"] > 20 * interp["vibration"], (zoh, interp)


def test_experiment_rl_on_the_nominal_plant_tracks_in_both_modes(tmp_path):
    # The plant the policy was trained on: no rotor, belt, friction or quantization, so zoh is fine too
    # (measured: p50 3.5 and 3.8 mm, vibration 0.00006 and 0.0011 rad/s for zoh and interp).
    zoh, interp = experiment_rl(tmp_path, "nominal")["runs"]
    for rec in (zoh, interp):
        assert rec["profile"] == "nominal" and not rec["aborted"], rec
        assert rec["pos_err_mm"]["p50"] < 10.0, rec
        assert rec["vibration"] < 0.01, rec
