"""The vibration metric on synthetic signals whose answer is known in closed form."""

from __future__ import annotations

import numpy as np
import pytest

from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.metrics import VIBRATION_CUTOFF_HZ, butterworth_highpass, vibration_rms

LOG_HZ = 1000.0
N_JOINTS = 6
# 0.5 s to 4.87 s: 4.37 turns of a 1 Hz circle, 655.5 periods of 150 Hz; nothing is periodic in the window.
T_S = np.arange(500, 4870) / LOG_HZ
RNG = np.random.default_rng(11)
AMPLITUDE_RAD_S = RNG.uniform(1.0, 3.0, N_JOINTS)
PHASE_RAD = RNG.uniform(0.0, 2 * np.pi, N_JOINTS)


def circle_joint_velocities(t_s: np.ndarray) -> np.ndarray:
    """(T, 6) joint velocities of a smooth 1 Hz task: a sine per joint with its 2nd and 3rd harmonics,
    a DC offset and a linear trend."""
    t = t_s[:, None]
    w = 2 * np.pi * 1.0
    return (0.5 + 0.2 * t + AMPLITUDE_RAD_S * np.sin(w * t + PHASE_RAD)
            + 0.3 * AMPLITUDE_RAD_S * np.sin(2 * w * t + 2 * PHASE_RAD)
            + 0.1 * AMPLITUDE_RAD_S * np.sin(3 * w * t + PHASE_RAD))  # fmt: skip


def sine(t_s: np.ndarray, hz: float, amplitude: float) -> np.ndarray:
    return amplitude * np.sin(2 * np.pi * hz * t_s[:, None] + PHASE_RAD)


def fft_brick_wall_rms(v: np.ndarray) -> float:
    """The metric this one replaced: FFT of the unwindowed segment, bins under 20 Hz zeroed."""
    spectrum = np.fft.rfft(v - v.mean(axis=0), axis=0)
    spectrum[np.fft.rfftfreq(len(v), 1.0 / LOG_HZ) < VIBRATION_CUTOFF_HZ] = 0.0
    return float(np.sqrt(np.mean(np.fft.irfft(spectrum, n=len(v), axis=0) ** 2)))


def test_a_smooth_1hz_circle_reads_near_zero():
    v = circle_joint_velocities(T_S)
    signal_rms = float(np.sqrt(np.mean(v**2)))  # about 2 rad/s
    vib = vibration_rms(v, LOG_HZ)
    # Measured 1.0e-4 rad/s (the 3rd harmonic through the filter, 0.0005 of it, and the start-up
    # transient). The old brick-wall metric read 0.04 on this signal: that floor is gone.
    assert vib < 2e-4 * signal_rms, vib
    assert fft_brick_wall_rms(v) > 100 * vib


@pytest.mark.parametrize("window_s", [(0.5, 1.0), (0.5, 0.6), (2.131, 4.87)])
def test_a_smooth_circle_reads_near_zero_in_any_window(window_s):
    # Aborted runs are judged on short windows, and a window may start anywhere on the circle.
    t = T_S[(T_S >= window_s[0]) & (T_S < window_s[1])]
    assert vibration_rms(circle_joint_velocities(t), LOG_HZ) < 1e-3


def test_a_150hz_component_reads_its_rms_on_every_joint():
    amplitude = 0.05  # [rad/s]
    v = circle_joint_velocities(T_S) + sine(T_S, 150.0, amplitude)
    # The same sine on every joint: RMS over samples and joints is a/√2.
    assert vibration_rms(v, LOG_HZ) == pytest.approx(amplitude / np.sqrt(2), rel=2e-3)


def test_joints_combine_as_a_quadratic_mean():
    amplitude = 0.05
    v = circle_joint_velocities(T_S)
    v[:, 2] += amplitude * np.sin(2 * np.pi * 150.0 * T_S)
    # One joint of six vibrating: a/√(2·6).
    assert vibration_rms(v, LOG_HZ) == pytest.approx(amplitude / np.sqrt(2 * N_JOINTS), rel=2e-3)
    two = circle_joint_velocities(T_S) + np.outer(np.sin(2 * np.pi * 150.0 * T_S), [0, 3, 0, 4, 0, 0]) * 0.01
    # Amplitudes 0.03 and 0.04 on two joints: sqrt((0.03² + 0.04²) / (2·6)).
    assert vibration_rms(two, LOG_HZ) == pytest.approx(0.05 / np.sqrt(2 * N_JOINTS), rel=2e-3)


def test_the_cutoff_is_20hz_minus_3db_and_the_slope_is_4th_order():
    a_over_sqrt2 = 1.0 / np.sqrt(2)
    read = {hz: vibration_rms(sine(T_S, hz, 1.0), LOG_HZ) / a_over_sqrt2 for hz in (5.0, 10.0, 20.0, 40.0, 150.0)}
    assert read[20.0] == pytest.approx(1 / np.sqrt(2), rel=0.01)  # half the power at the cutoff
    assert read[150.0] == pytest.approx(1.0, rel=1e-3)
    assert read[40.0] == pytest.approx(1 / np.sqrt(1 + 2.0**-8), rel=0.01)  # Butterworth |H| = 1/√(1 + (f_c/f)⁸)
    # An octave lower, 24 dB less: 4th order, not 2nd.
    assert read[5.0] == pytest.approx(read[10.0] / 16, rel=0.05)
    assert read[10.0] == pytest.approx(1 / np.sqrt(1 + 2.0**8), rel=0.05)


def test_white_noise_reads_its_standard_deviation_less_the_band_under_the_cutoff():
    sigma = 0.1  # [rad/s]
    noise = np.random.default_rng(0).normal(0.0, sigma, (20_000, N_JOINTS))
    # White noise fills 0..500 Hz evenly; a Butterworth high-pass of order n removes a band of
    # f_c·(π/2n)/sin(π/2n) (its noise bandwidth), 20.5 Hz of 500 Hz here.
    kept = 1.0 - VIBRATION_CUTOFF_HZ * (np.pi / 8) / np.sin(np.pi / 8) / (LOG_HZ / 2)
    assert vibration_rms(noise, LOG_HZ) == pytest.approx(sigma * np.sqrt(kept), rel=0.01)
    assert vibration_rms(noise + circle_joint_velocities(np.arange(20_000) / LOG_HZ), LOG_HZ) == pytest.approx(
        sigma * np.sqrt(kept), rel=0.01)  # fmt: skip


def test_shaking_at_the_end_of_a_short_window_is_not_tapered_away():
    # An aborted run: smooth for 100 ms, then 40 ms of 120 Hz shaking up to the abort.
    t = T_S[:140]
    v = circle_joint_velocities(t)
    burst = np.zeros_like(v)
    burst[100:] = sine(t[100:], 120.0, 2.0)
    expected = float(np.sqrt(np.mean(burst**2)))
    assert vibration_rms(v + burst, LOG_HZ) == pytest.approx(expected, rel=0.05)


def test_the_filter_is_causal_after_its_fit_window_and_linear():
    v = circle_joint_velocities(T_S[:1000])
    n_fit = round(LOG_HZ / VIBRATION_CUTOFF_HZ)  # the first 1/f_c seconds, which the parabola into the past fits
    y = butterworth_highpass(v, LOG_HZ)
    for k in (n_fit, 600):  # from the first sample after the fit window on: nothing before a kick sees it
        kick = np.zeros_like(v)
        kick[k] = 1.0
        y_kicked = butterworth_highpass(v + kick, LOG_HZ)
        assert np.array_equal(y[:k], y_kicked[:k]), k
        np.testing.assert_allclose(y_kicked - y, butterworth_highpass(kick, LOG_HZ), atol=1e-12)  # linear
    # Inside the fit window it is not causal: a kick at its last sample moves the outputs before it.
    kick = np.zeros_like(v)
    kick[n_fit - 1] = 1.0
    y_kicked = butterworth_highpass(v + kick, LOG_HZ)
    assert not np.allclose(y[: n_fit - 1], y_kicked[: n_fit - 1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(y_kicked - y, butterworth_highpass(kick, LOG_HZ), atol=1e-12)  # still linear


def test_too_few_samples_and_a_cutoff_past_nyquist():
    assert np.isnan(vibration_rms(np.ones((3, N_JOINTS)), LOG_HZ))
    with pytest.raises(ConfigError, match="Nyquist"):
        vibration_rms(np.ones((100, N_JOINTS)), LOG_HZ, cutoff_hz=600.0)
