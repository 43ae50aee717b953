"""User controllers (RunConfig.controller = "tests.fakes.faulty_controllers:Class") whose output goes bad.

Each is the run's own ID controller until its state tick reaches FROM_TICK; from then on
it spoils (τ, A) so that the linearizer must reject it. Ticks, not seconds: no rounding.
"""

from __future__ import annotations

import numpy as np

from vhfi.dynamics.controllers.factory import make_controller
from vhfi.boards.config import TICK_HZ

HUGE_GAIN = 2.5e6  # [Nm/rad] above the linearizer's 1e6 bound, as ID reached under zoh at Kp 2000


class _SpoiledFrom:
    FROM_TICK = 0

    def __init__(self, cfg):
        self.inner = make_controller(cfg.replace(controller="id"))
        self.name = type(self).__name__
        self.rate_hz = self.inner.rate_hz

    def evaluate(self, t_s: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tau, A = self.inner.evaluate(t_s, x)
        tick = int(round(t_s * TICK_HZ))
        return self.spoil(tick, tau, A) if tick >= self.FROM_TICK else (tau, A)

    def spoil(self, tick: int, tau: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError


class NanAlways(_SpoiledFrom):
    """τ is NaN at every evaluation: no law is ever built."""

    def spoil(self, tick, tau, A):
        return np.full_like(tau, np.nan), A


class NanFrom800(NanAlways):
    """Good laws from the states of ticks 0..720, then τ = NaN."""

    FROM_TICK = 800


class HugeGainFrom800(_SpoiledFrom):
    """Good laws until tick 800, then one off-diagonal entry of A beyond the sanity bound."""

    FROM_TICK = 800

    def spoil(self, tick, tau, A):
        A = A.copy()
        A[0, 1] = HUGE_GAIN
        return tau, A


class HugeGainFrom800ThenNanFrom1600(HugeGainFrom800):
    """Both rejection reasons in one run: |A| too large from tick 800, τ = NaN from tick 1600."""

    NAN_TICK = 1600

    def spoil(self, tick, tau, A):
        if tick >= self.NAN_TICK:
            return np.full_like(tau, np.nan), A
        return super().spoil(tick, tau, A)


class NanAt800HugeGainAt1600(_SpoiledFrom):
    """The ID controller, bad for exactly two evaluations: τ = NaN at state tick 800, |A| too large at 1600."""

    FROM_TICK = 800
    NAN_TICK = 800
    BOUND_TICK = 1600

    def spoil(self, tick, tau, A):
        if tick == self.NAN_TICK:
            return np.full_like(tau, np.nan), A
        if tick == self.BOUND_TICK:
            A = A.copy()
            A[0, 1] = HUGE_GAIN
        return tau, A
