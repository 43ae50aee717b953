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
        # float32, as torch makes modules by default: vhfi converts the module to float64
        self.W = torch.nn.Parameter(torch.as_tensor(W, dtype=torch.float32), requires_grad=False)
        self.b = torch.nn.Parameter(torch.as_tensor(B, dtype=torch.float32), requires_grad=False)

    def forward(self, t_s, x):
        return self.W @ x + self.b + 0.1 * torch.sin(x[:N_JOINTS])


class ReusesItsBuffer(LinearTorque):
    """LinearTorque's τ, written into one array it hands back every time (numpy's out= style)."""

    def __init__(self, cfg):
        super().__init__(cfg)
        self._out = np.zeros(N_JOINTS)

    def torque(self, t_s, x):
        self._out[:] = super().torque(t_s, x)
        return self._out


class ForwardOnly:
    """A forward method but no torch module: not a controller."""

    name = "forward-only"

    def __init__(self, cfg):
        self.rate_hz = cfg.controller_rate_hz

    def forward(self, t_s, x):
        return np.zeros(N_JOINTS)


class SlowTorque(LinearTorque):
    """LinearTorque, 1 ms per τ: its finite-difference A (25 of them) takes far longer than a 2 ms period."""

    def torque(self, t_s, x):
        import time

        time.sleep(0.001)
        return super().torque(t_s, x)
