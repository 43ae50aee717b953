"""The closed loop's linear model (dynamics/closed_loop.py) predicts what the simulation does, and
`vhfi analyze` sets its boundaries beside a map's."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from vhfi.dynamics.closed_loop import LoopTiming, predict
from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.inprocess.executor import InProcessExecutor
from vhfi.dynamics.inprocess.experiment import with_setting
from vhfi.dynamics.run_config import RunConfig
from vhfi.nodes.cli.analyze import agrees
from vhfi.nodes.cli.main import main


def linear_conditions(**fields) -> RunConfig:
    """Where the model is exact to first order: a still reference (home is an equilibrium), no Coulomb
    friction (no derivative at rest), encoders fine enough that quantization does not count."""
    cfg = RunConfig(frequency_hz=0.0, duration_s=0.45, **fields)
    return with_setting(with_setting(cfg, "coulomb_nm", 0.0), "encoder_counts_per_motor_turn", 10**12)


def envelope_growth_per_period(cfg: RunConfig, t0_s: float, t1_s: float) -> float:
    """log of the joint-velocity envelope's growth per controller period, from a small push at t = 0."""
    executor = InProcessExecutor(cfg)
    executor.plant.data.qvel[3] += 1e-4  # [rad/s] a right-leg link
    traj = executor.run()
    speed = np.linalg.norm(traj.v_rad_s, axis=1)
    window = 0.02  # [s] longer than any mode's period here

    def peak(t_s: float) -> float:
        return float(speed[(traj.t_s >= t_s) & (traj.t_s < t_s + window)].max())

    return math.log(peak(t1_s) / peak(t0_s)) / ((t1_s - t0_s) * cfg.controller_rate_hz)


@pytest.mark.parametrize("mode, rate_hz, kp, t_s", [
    ("zoh", 1000.0, 1000.0, (0.05, 0.4)),  # slowly unstable (the hold at 1 kHz, L = 1 ms, the belt mode)
    ("interp", 500.0, 1000.0, (0.1, 0.4)),  # stable, decaying (after the first transient)
])  # fmt: skip
def test_the_period_maps_spectral_radius_is_the_simulated_growth(mode, rate_hz, kp, t_s):
    cfg = linear_conditions(kp=kp, mode=mode, controller_rate_hz=rate_hz)
    predicted = math.log(predict(cfg).spectral_radius)
    simulated = envelope_growth_per_period(cfg, *t_s)
    assert np.sign(predicted) == np.sign(simulated)
    assert simulated == pytest.approx(predicted, rel=0.2), (predicted, simulated)  # measured: 1 % and 13 %


def test_interp_does_not_depend_on_the_controller_rate_or_the_latency_zoh_does():
    """To first order a board's interp law is full-state feedback at its own rate, whatever T and L."""
    base = RunConfig(kp=2000.0, mode="interp")
    radius = {(rate, L): predict(base.replace(controller_rate_hz=rate, latency_ticks=L)).spectral_radius
              for rate in (250.0, 1000.0) for L in (1, 120)}  # fmt: skip
    per_tick = {k: math.log(r) / (40_000 / k[0]) for k, r in radius.items()}
    assert max(per_tick.values()) - min(per_tick.values()) < 1e-6, per_tick
    zoh = [predict(base.replace(mode="zoh", latency_ticks=L)).spectral_radius for L in (1, 120)]
    assert zoh[1] > zoh[0] + 0.1


def test_a_decimation_that_does_not_divide_the_period_is_refused():
    with pytest.raises(ConfigError, match="divide"):
        LoopTiming.of(RunConfig(decimation=3))


@pytest.mark.parametrize("predicted, simulated, ok", [
    (1000.0, 1000.0, True), (2000.0, 1000.0, True), (5000.0, 1000.0, False), (None, 500.0, True),
    (None, 2000.0, False), (None, None, True),
])  # fmt: skip
def test_agreement_is_one_grid_step_or_30_percent(predicted, simulated, ok):
    assert agrees(predicted, simulated, [500.0, 1000.0, 2000.0, 5000.0]) is ok


def test_on_a_fine_grid_30_percent_is_agreement_too():
    fine = [1000.0, 1100.0, 1200.0, 1300.0, 1400.0]
    assert agrees(1300.0, 1000.0, fine) and not agrees(1400.0, 1000.0, fine)


def test_analyze_compares_with_a_map_of_the_same_grid_and_refuses_another(tmp_path, capsys):
    fake_map = {"experiment": "map", "robot": "bolt", "profile": "hardware", "controller": "id", "axes": {"controller_rate_hz": [250.0, 1000.0]}, "kps": [500.0, 5000.0],
                "modes": ["zoh", "interp"],
                "boundaries": [{"controller_rate_hz": r, "mode": m, "max_stable_kp": kp}
                               for r, m, kp in ((250.0, "zoh", None), (250.0, "interp", 5000.0),
                                                (1000.0, "zoh", 500.0), (1000.0, "interp", 5000.0))]}  # fmt: skip
    (tmp_path / "map.json").write_text(json.dumps(fake_map))
    args = ["analyze", "--axis", "controller_rate_hz=250,1000", "--kp", "500,5000", "--modes", "zoh,interp",
            "--compare", str(tmp_path / "map.json"), "--json", str(tmp_path / "a.json"), "--out", str(tmp_path)]  # fmt: skip
    assert main(args) == 0
    out = json.loads((tmp_path / "a.json").read_text())
    assert {(c["controller_rate_hz"], c["mode"]) for c in out["comparison"]} == {
        (250.0, "zoh"), (250.0, "interp"), (1000.0, "zoh"), (1000.0, "interp")}
    assert all({"predicted_kp", "simulated_kp", "agrees"} <= set(c) for c in out["comparison"])
    assert len(out["predictions"]) == 8 and all(p["spectral_radius"] > 0 for p in out["predictions"])
    capsys.readouterr()
    assert main([*args[:2], "controller_rate_hz=250,500", *args[3:]]) == 2
    assert "not this one" in capsys.readouterr().err
    assert main([*args, "--profile", "nominal"]) == 2  # the map ran on the hardware profile
    assert "another setup" in capsys.readouterr().err
