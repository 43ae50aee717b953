"""The paper's qualitative results, emerging from the plant and firmware models.

Both modes run on the same plant with the same parameters; nothing here or in
the code under test special-cases a mode or a gain.
"""

from __future__ import annotations

import pytest

from vhfi.dynamics.experiment import run_many
from vhfi.dynamics.plant_model import PlantProfile
from vhfi.dynamics.run_config import RunConfig

BASE = RunConfig(duration_s=2.0, settle_s=0.5)


@pytest.fixture(scope="module")
def hardware_sweep():
    kps = (100.0, 500.0, 2000.0, 5000.0)
    configs = [BASE.replace(kp=kp, mode=mode) for kp in kps for mode in ("zoh", "interp")]
    results = run_many(configs)
    return {(r.record["kp"], r.record["mode"]): r.record for r in results}


def test_interp_error_falls_as_kp_rises(hardware_sweep):
    p50 = [hardware_sweep[(kp, "interp")]["pos_err_mm"]["p50"] for kp in (100.0, 500.0, 2000.0, 5000.0)]
    assert all(a > b for a, b in zip(p50, p50[1:])), p50
    assert p50[-1] < p50[0] / 5


def test_interp_stays_smooth_at_every_gain(hardware_sweep):
    for kp in (100.0, 500.0, 2000.0, 5000.0):
        rec = hardware_sweep[(kp, "interp")]
        assert not rec["aborted"], rec
        assert rec["vibration"] < 0.2, rec


def test_zoh_shakes_or_aborts_at_high_gain(hardware_sweep):
    for kp in (2000.0, 5000.0):
        zoh, interp = hardware_sweep[(kp, "zoh")], hardware_sweep[(kp, "interp")]
        assert zoh["aborted"] or zoh["vibration"] > 5 * interp["vibration"], (zoh, interp)


def test_zoh_is_fine_at_low_gain(hardware_sweep):
    # The instability is a gain threshold, not a property of zoh as such.
    zoh = hardware_sweep[(100.0, "zoh")]
    assert not zoh["aborted"]
    assert zoh["vibration"] < 2 * hardware_sweep[(100.0, "interp")]["vibration"] + 0.01


def test_velocity_error_range_narrower_with_interp_where_zoh_shakes():
    results = run_many([BASE.replace(kp=900.0, mode=m) for m in ("zoh", "interp")])
    zoh, interp = (r.record for r in results)
    spread = lambda rec: rec["vel_err"]["p95"] - rec["vel_err"]["p5"]  # noqa: E731
    assert zoh["aborted"] or zoh["vibration"] > 3 * interp["vibration"]
    assert spread(interp) < spread(zoh)


def test_nominal_plant_tracks_in_both_modes():
    # Without rotor, belt, friction and quantization the gap disappears: it is sim-to-real.
    nominal = PlantProfile("nominal")
    results = run_many([BASE.replace(kp=2000.0, mode=m, profile=nominal) for m in ("zoh", "interp")])
    for r in results:
        rec = r.record
        assert not rec["aborted"], rec
        assert rec["pos_err_mm"]["p50"] < 2.0, rec
        assert rec["vibration"] < 0.2, rec
