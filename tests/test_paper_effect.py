"""The paper's qualitative results, emerging from the plant and firmware models.

Both modes run on the same plant with the same parameters; nothing here or in
the code under test special-cases a mode or a gain. Thresholds sit between
values measured on 2026-12-16 (quoted beside each), with the vibration metric of
dynamics/metrics.py (4th-order 20 Hz Butterworth high-pass).
"""

from __future__ import annotations

from typing import NamedTuple

import pytest

from vhfi.dynamics.inprocess.experiment import LOG_HZ, RunResult, board_safe_reasons, run_many
from vhfi.dynamics.metrics import percentiles, vibration_rms
from vhfi.dynamics.plant_model import PlantProfile
from vhfi.dynamics.run_config import RunConfig
from vhfi.nodes.cli.experiment import first_unstable_kp

BASE = RunConfig(duration_s=2.0, settle_s=0.5)
KPS = (100.0, 500.0, 2000.0, 5000.0)


@pytest.fixture(scope="module")
def hardware_sweep() -> dict[tuple[float, str], RunResult]:
    configs = [BASE.replace(kp=kp, mode=mode) for kp in KPS for mode in ("zoh", "interp")]
    return {(r.record["kp"], r.record["mode"]): r for r in run_many(configs)}


class Window(NamedTuple):
    """Vibration [rad/s] and foot velocity-error spread p95 − p5 [m/s] of a run over one time window."""

    vibration: float
    vel_spread: float

    @classmethod
    def until(cls, result: RunResult, until_s: float) -> "Window":
        """Over [0, until_s]: both modes judged on the same stretch of time."""
        inside = result.t_s <= until_s
        vel = percentiles(result.vel_err_m_s[inside])
        return cls(vibration_rms(result.trajectory.v_rad_s[inside], LOG_HZ), vel["p95"] - vel["p5"])


def assert_zoh_shook_to_the_velocity_limit(zoh: RunResult, interp: RunResult) -> None:
    """zoh latched SAFE on the velocity limit; interp ran on; up to zoh's abort, zoh shook more and spread wider.

    Measured over [0, zoh's abort] (start-up included) at Kp 900, 2000, 5000: vibration 14–26 times interp's,
    foot velocity-error spread (p95 − p5) 2.1–4.2 times.
    """
    rec = zoh.record
    assert rec["aborted"] and set(board_safe_reasons(rec["abort_reason"]).values()) == {"limit"}, rec
    assert not interp.record["aborted"], interp.record
    until_s = float(zoh.t_s[-1])
    z, i = Window.until(zoh, until_s), Window.until(interp, until_s)
    assert z.vibration > 5 * i.vibration, (z.vibration, i.vibration)
    assert z.vel_spread > 1.5 * i.vel_spread, (z.vel_spread, i.vel_spread)


def test_interp_error_falls_as_kp_rises(hardware_sweep):
    p50 = [hardware_sweep[(kp, "interp")].record["pos_err_mm"]["p50"] for kp in KPS]
    assert all(a > b for a, b in zip(p50, p50[1:])), p50
    assert p50[-1] < p50[0] / 5


def test_interp_stays_smooth_at_every_gain(hardware_sweep):
    # Measured 0.0003–0.0021 rad/s; zoh shaking reads 0.3–0.6.
    for kp in KPS:
        rec = hardware_sweep[(kp, "interp")].record
        assert not rec["aborted"], rec
        assert rec["vibration"] < 0.01, rec


def test_zoh_shakes_to_the_velocity_limit_at_high_gain(hardware_sweep):
    # zoh aborts at 0.066 s (Kp 2000) and 0.036 s (Kp 5000): vibration 0.37 and 0.58 rad/s against interp's
    # 0.026 and 0.038 over the same window.
    for kp in (2000.0, 5000.0):
        assert_zoh_shook_to_the_velocity_limit(hardware_sweep[(kp, "zoh")], hardware_sweep[(kp, "interp")])
    assert first_unstable_kp([r.record for r in hardware_sweep.values()]) == 2000.0


def test_zoh_is_fine_at_low_gain(hardware_sweep):
    # The instability is a gain threshold, not a property of zoh as such.
    zoh, interp = hardware_sweep[(100.0, "zoh")].record, hardware_sweep[(100.0, "interp")].record
    assert not zoh["aborted"], zoh
    # Measured 0.0035 rad/s: the held law's 500 Hz torque steps, a hundred times less than zoh shaking;
    # p50 31.35 mm against interp's 31.14.
    assert zoh["vibration"] < 0.02, zoh
    assert zoh["pos_err_mm"]["p50"] == pytest.approx(interp["pos_err_mm"]["p50"], rel=0.05), (zoh, interp)


def test_velocity_error_range_narrower_with_interp_where_zoh_shakes():
    # zoh aborts at 0.23 s: over [0, 0.23 s] its velocity-error spread is 0.83 m/s against interp's 0.20.
    zoh, interp = run_many([BASE.replace(kp=900.0, mode=m) for m in ("zoh", "interp")])
    assert_zoh_shook_to_the_velocity_limit(zoh, interp)


def test_nominal_plant_tracks_in_both_modes():
    # Without rotor, belt, friction and quantization the gap disappears: it is sim-to-real.
    nominal = PlantProfile("nominal")
    results = run_many([BASE.replace(kp=2000.0, mode=m, profile=nominal) for m in ("zoh", "interp")])
    for r in results:
        rec = r.record
        assert not rec["aborted"], rec
        assert rec["pos_err_mm"]["p50"] < 2.0, rec
        assert rec["vibration"] < 0.01, rec  # measured 0.00001 (zoh) and 0.0003 (interp); p50 0.01 and 0.50 mm


# Where the ring matters: with a host-link latency of L = 120 ticks (3 ms) a law acts 3–5 ms after its
# state, so what A leaves out is held that long. Diag tracks almost like interp at L = 40.
RING = RunConfig(duration_s=1.0, settle_s=0.5, latency_ticks=120)


@pytest.fixture(scope="module")
def ring_runs() -> dict[str, RunResult]:
    configs = {"interp": RING.replace(kp=3000.0, mode="interp"), "diag": RING.replace(kp=3000.0, mode="diag"),
               "interp_kp1e5": RING.replace(kp=1e5, mode="interp")}  # fmt: skip
    return dict(zip(configs, run_many(list(configs.values()))))


def test_full_A_tracks_better_and_shakes_less_than_diag_where_the_ring_matters(ring_runs):
    interp, diag = ring_runs["interp"].record, ring_runs["diag"].record
    assert not interp["aborted"] and not diag["aborted"], (interp, diag)
    # Measured at Kp 3000: p50 3.53 mm against 4.56 mm (0.77), vibration 0.0017 against 0.0051 rad/s (0.33).
    # A law that sends diag's terms reads 1.0 on both; A × 0.5 shakes like diag (0.0049 rad/s).
    assert interp["pos_err_mm"]["p50"] < 0.9 * diag["pos_err_mm"]["p50"], (interp, diag)
    assert interp["vibration"] < 0.6 * diag["vibration"], (interp, diag)
    assert interp["trajectory_sha256"] != diag["trajectory_sha256"]


def test_full_A_stays_smooth_at_a_gain_where_an_incomplete_A_shakes(ring_runs):
    # What A leaves out is a held law, and a held law shakes at high gain. Measured, vibration at Kp 1e5
    # over Kp 3000: 1.5 with the full A; 3.9 with A's position columns zeroed, 4.7 with diag's terms,
    # 650 with A × 0.5 (1.1 rad/s). (Zeroing the position columns *lowers* the tracking error here:
    # the law's stiffness pulls the foot back toward x_k while the reference moves on.)
    high, low = ring_runs["interp_kp1e5"].record, ring_runs["interp"].record
    assert not high["aborted"], high
    assert high["vibration"] < 2.5 * low["vibration"], (high, low)
