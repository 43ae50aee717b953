"""Controllers that give τ only, for the automatic Jacobian (dynamics/controllers/jacobian.py)."""

from __future__ import annotations

import numpy as np
import torch

from vhfi.dynamics.robot import N_JOINTS, N_STATE

W = np.random.default_rng(3).normal(size=(N_JOINTS, N_STATE))
B = np.linspace(-0.5, 0.5, N_JOINTS)


class LinearTorque:
    """τ = W x + b + 0.1 sin(q): a known A, and a curvature for the differences to handle."""

    name = "linear-torque"

    def __init__(self, cfg):
        self.rate_hz = cfg.controller_rate_hz

    def torque(self, t_s, x):
        return W @ x + B + 0.1 * np.sin(x[:N_JOINTS])

    def exact_A(self, x):
        A = W.copy()
        A[:, :N_JOINTS] += np.diag(0.1 * np.cos(x[:N_JOINTS]))
        return A


class TorchTorque(torch.nn.Module):
    """The same law as a torch module: forward(t_s, x) is τ."""

    name = "torch-torque"

    def __init__(self, cfg):
        super().__init__()
        self.rate_hz = cfg.controller_rate_hz
        self.W = torch.nn.Parameter(torch.as_tensor(W), requires_grad=False)
        self.b = torch.nn.Parameter(torch.as_tensor(B), requires_grad=False)

    def forward(self, t_s, x):
        return self.W @ x + self.b + 0.1 * torch.sin(x[:N_JOINTS])
