"""`vhfi experiment map`: axes, settings, the boundary rule, and a small map that finds a known boundary."""

from __future__ import annotations

import json

import pytest

from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.inprocess.experiment import with_setting
from vhfi.dynamics.run_config import RunConfig
from vhfi.nodes.cli.experiment_map import boundaries, map_configs, parse_axis


def test_an_axis_is_a_run_option_or_a_plant_parameter_with_typed_values():
    base = RunConfig()
    assert parse_axis("decimation=1,4,16", base) == ("decimation", [1, 4, 16])
    assert parse_axis("velocity_filter=lpf,diff", base) == ("velocity_filter", ["lpf", "diff"])
    assert parse_axis("belt_stiffness_nm_per_rad=50,150", base) == ("belt_stiffness_nm_per_rad", [50.0, 150.0])
    assert parse_axis("encoder_counts_per_motor_turn=4000,20000", base)[1] == [4000, 20000]  # an int parameter
    for text, message in [("decimation", "expected NAME=V1,V2"), ("gain=1,2", "no sweepable run option or plant parameter"),
                          ("decimation=1.5", "not int values"), ("latency_ticks=8,8", "given twice"), ("decimation=,", "no values"),
                          ("kp=1,2", "no sweepable run option")]:  # fmt: skip
        with pytest.raises(ConfigError, match=message):
            parse_axis(text, base)


def test_a_setting_changes_one_parameter_and_keeps_the_robots_others():
    base = RunConfig()
    soft = with_setting(base, "belt_stiffness_nm_per_rad", 50.0)
    assert soft.profile.transmission.belt_stiffness_nm_per_rad == 50.0
    assert soft.profile.transmission.belt_damping_nms_per_rad == base.profile.transmission.belt_damping_nms_per_rad
    assert soft.profile.friction == base.profile.friction and soft.profile.actuator == base.profile.actuator
    assert with_setting(base, "decimation", 4).decimation == 4
    with pytest.raises(ConfigError):
        map_configs(base, [("decimation", [0])], [1000.0], ["interp"])  # refused before any run
    # Whatever the axes' order, a plant parameter survives a profile or robot axis that brings its own.
    for axes in ([("belt_stiffness_nm_per_rad", [50.0]), ("profile", ["nominal"])],
                 [("profile", ["nominal"]), ("belt_stiffness_nm_per_rad", [50.0])]):  # fmt: skip
        (_, cfg), = map_configs(base, axes, [1000.0], ["interp"])
        assert cfg.profile.name == "nominal" and cfg.profile.transmission.belt_stiffness_nm_per_rad == 50.0
    (_, solo), = map_configs(base, [("coulomb_nm", [0.05]), ("robot", ["solo12"])], [1000.0], ["interp"])
    assert solo.profile.actuator.current_limit_a == 8.0 and solo.profile.friction.coulomb_nm == 0.05


def test_the_boundary_is_the_largest_kp_before_the_first_that_fails():
    def run(kp, mode, aborted=False, vibration=0.001):
        return {"kp": kp, "mode": mode, "aborted": aborted, "vibration": vibration}

    pairs = [({"L": 8}, run(500, "zoh")), ({"L": 8}, run(1000, "zoh")), ({"L": 8}, run(2000, "zoh", vibration=0.2)),
             ({"L": 120}, run(500, "zoh", aborted=True)), ({"L": 120}, run(1000, "zoh")),
             ({"L": 120}, run(2000, "zoh"))]  # fmt: skip
    assert boundaries(pairs, [500, 1000, 2000], ["zoh"]) == [
        {"L": 8, "mode": "zoh", "max_stable_kp": 1000},  # shaking at 2000 counts as failing
        {"L": 120, "mode": "zoh", "max_stable_kp": None},  # fails at the smallest Kp: a stable Kp above it is no rescue
    ]


def test_a_small_map_finds_zoh_losing_kp_1000_to_latency(tmp_path):
    from vhfi.nodes.cli.main import main

    out = tmp_path / "map.json"
    assert main(["experiment", "map", "--axis", "latency_ticks=8,120", "--kp", "1000", "--modes", "zoh",
                 "--duration", "0.3", "--workers", "1", "--out", str(tmp_path), "--json", str(out)]) == 0  # fmt: skip
    payload = json.loads(out.read_text())
    # docs/results.md ("Which parameters drive the effect"): zoh holds Kp 1000 at L = 8 and aborts at L = 120.
    assert payload["boundaries"] == [{"latency_ticks": 8, "mode": "zoh", "max_stable_kp": 1000.0},
                                     {"latency_ticks": 120, "mode": "zoh", "max_stable_kp": None}]  # fmt: skip
    assert {r["latency_ticks"] for r in payload["runs"]} == {8, 120}
    assert (tmp_path / "stability_map.png").stat().st_size > 10_000
