"""Classes that do not fit the controller API, for RunConfig/make_controller's error messages."""

from __future__ import annotations

import numpy as np

NOT_A_CLASS = 3


class NoEvaluate:
    def __init__(self, cfg):
        self.name, self.rate_hz = "no-evaluate", cfg.controller_rate_hz


class WrongRate:
    def __init__(self, cfg):
        self.name, self.rate_hz = "wrong-rate", 250.0

    def evaluate(self, t_s, x):
        return np.zeros(6), np.zeros((6, 12))


class NoName:
    def __init__(self, cfg):
        self.rate_hz = cfg.controller_rate_hz

    def evaluate(self, t_s, x):
        return np.zeros(6), np.zeros((6, 12))


class FailingInit:
    def __init__(self, cfg):
        raise RuntimeError("no hardware here")

    def evaluate(self, t_s, x):
        return np.zeros(6), np.zeros((6, 12))


class RaisesInEvaluate:
    def __init__(self, cfg):
        self.name, self.rate_hz = "raises", cfg.controller_rate_hz

    def evaluate(self, t_s, x):
        raise ZeroDivisionError("no gains")


class WrongShape:
    def __init__(self, cfg):
        self.name, self.rate_hz = "wrong-shape", cfg.controller_rate_hz

    def evaluate(self, t_s, x):
        return np.zeros(5), np.zeros((6, 12))
