"""A learned torque policy τ = π(x, p*(t)) as a TorqueController, with its exact Jacobian A = ∂τ/∂x.

The network is an MLP with tanh hidden layers and a linear output, scaled to
newton metres. Its input o = S·x + (terms of the command only), so by the
chain rule

    A = ∂τ/∂x = s_τ · W_L · D_{L-1} · W_{L-1} ··· D_1 · W_1 · S,   D_i = diag(1 − h_i²)

in closed form: one forward pass and a few small matrix products. The
command p*(t) and the phase enter o but not x: A is with respect to the robot
state only, as the interpolation needs. The generic path (any torch module)
is torch.func.jacrev on the same composition.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib

import numpy as np

from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.reference import CircleReference
from vhfi.dynamics.robot import N_JOINTS, N_STATE, Q_HOME_RAD

POLICY_FORMAT = "vhfi-policy-1"
V_SCALE = 0.1  # [s/rad]: joint velocities of a few rad/s enter the network at order 1
N_COMMAND = 5  # (p* − c)/r (3), cos ωt, sin ωt
N_OBS = N_STATE + N_COMMAND


class PolicyError(ConfigError):
    """A policy file is missing, corrupt, or does not fit the robot; raised at load time."""


def observation(x: np.ndarray, t_s: float, reference: CircleReference) -> np.ndarray:
    """o = (q − q_home, V_SCALE·v, (p*(t) − c)/r, cos ωt, sin ωt)."""
    o = np.empty(N_OBS)
    o[:N_JOINTS] = x[:N_JOINTS] - Q_HOME_RAD
    o[N_JOINTS:N_STATE] = V_SCALE * x[N_JOINTS:]
    w_t = reference.omega_rad_s * t_s
    o[N_STATE:N_STATE + 3] = (reference.position_m(t_s) - np.asarray(reference.center_m)) / reference.radius_m
    o[N_STATE + 3] = math.cos(w_t)
    o[N_STATE + 4] = math.sin(w_t)
    return o


STATE_SCALE = np.concatenate([np.ones(N_JOINTS), np.full(N_JOINTS, V_SCALE)])  # S = ∂o/∂x, diagonal


@dataclasses.dataclass(frozen=True)
class MlpWeights:
    """float64 weights W_i (out, in) and biases b_i; tanh between layers, linear output scaled by tau_scale_nm."""

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    tau_scale_nm: float

    def forward(self, o: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """τ [N m] and the hidden activations h_1..h_{L-1}."""
        hidden = []
        h = o
        for W, b in zip(self.weights[:-1], self.biases[:-1]):
            h = np.tanh(W @ h + b)
            hidden.append(h)
        return self.tau_scale_nm * (self.weights[-1] @ h + self.biases[-1]), hidden

    def jacobian_wrt_obs(self, hidden: list[np.ndarray]) -> np.ndarray:
        """∂τ/∂o from the activations of one forward pass (output side first: small matrices)."""
        J = self.tau_scale_nm * self.weights[-1]
        for W, h in zip(reversed(self.weights[:-1]), reversed(hidden)):
            J = (J * (1.0 - h * h)) @ W
        return J


class PolicyController:
    """The policy behind the TorqueController interface, so the linearizer and the fleet run it unchanged."""

    name = "rl"

    def __init__(self, weights: MlpWeights, reference: CircleReference, rate_hz: float = 200.0):
        self.mlp = weights
        self.reference = reference
        self.rate_hz = rate_hz

    def torque(self, t_s: float, x: np.ndarray) -> np.ndarray:
        return self.mlp.forward(observation(np.asarray(x, dtype=float), t_s, self.reference))[0]

    def evaluate(self, t_s: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tau, hidden = self.mlp.forward(observation(np.asarray(x, dtype=float), t_s, self.reference))
        J_obs = self.mlp.jacobian_wrt_obs(hidden)
        return tau, J_obs[:, :N_STATE] * STATE_SCALE


class TorchPolicyController:
    """Any torch module mapping the observation to τ: A by torch.func.jacrev (the generic, slower path)."""

    name = "rl-torch"

    def __init__(self, module, reference: CircleReference, rate_hz: float = 200.0):
        import torch

        self._torch = torch
        self.module = module.double().eval()
        self.reference = reference
        self.rate_hz = rate_hz
        self._scale = torch.as_tensor(STATE_SCALE)
        self._home = torch.as_tensor(np.concatenate([Q_HOME_RAD, np.zeros(N_JOINTS)]))

    def evaluate(self, t_s: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        torch = self._torch
        command = torch.as_tensor(observation(np.asarray(x, dtype=float), t_s, self.reference)[N_STATE:])

        def tau_of_x(x_t):
            return self.module(torch.cat([(x_t - self._home) * self._scale, command]))

        x_t = torch.as_tensor(np.asarray(x, dtype=float))
        with torch.no_grad():
            tau = tau_of_x(x_t)
        A = torch.func.jacrev(tau_of_x)(x_t)
        return tau.numpy().copy(), A.detach().numpy().copy()


# -- files -----------------------------------------------------------------
def save_policy(path: pathlib.Path, weights: MlpWeights, meta: dict) -> pathlib.Path:
    """policy.npz (weights) and policy.json (format, sizes, training config) in the folder ``path``."""
    path = pathlib.Path(path)
    path.mkdir(parents=True, exist_ok=True)
    arrays = {f"W{i}": W for i, W in enumerate(weights.weights)}
    arrays.update({f"b{i}": b for i, b in enumerate(weights.biases)})
    np.savez(path / "policy.npz", **arrays)
    doc = {"format": POLICY_FORMAT, "n_obs": N_OBS, "n_act": N_JOINTS, "layers": len(weights.weights),
           "tau_scale_nm": weights.tau_scale_nm, "v_scale": V_SCALE, **meta}  # fmt: skip
    (path / "policy.json").write_text(json.dumps(doc, indent=2))
    return path


def load_policy(path: str | pathlib.Path) -> tuple[MlpWeights, dict]:
    """Read and check a policy folder (or its policy.json); every problem is a PolicyError naming it."""
    folder = pathlib.Path(path)
    if folder.name == "policy.json":
        folder = folder.parent
    meta_path, npz_path = folder / "policy.json", folder / "policy.npz"
    if not meta_path.is_file() or not npz_path.is_file():
        raise PolicyError(f"{folder}: no policy here; expected policy.json and policy.npz (written by `vhfi train rl`)")
    try:
        meta = json.loads(meta_path.read_text())
    except ValueError as exc:
        raise PolicyError(f"{meta_path}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != POLICY_FORMAT:
        raise PolicyError(f"{meta_path}: format {meta.get('format') if isinstance(meta, dict) else meta!r}, "
                          f"expected {POLICY_FORMAT!r}")  # fmt: skip
    try:
        with np.load(npz_path) as z:
            n = int(meta["layers"])
            Ws = tuple(np.asarray(z[f"W{i}"], dtype=float) for i in range(n))
            bs = tuple(np.asarray(z[f"b{i}"], dtype=float) for i in range(n))
        tau_scale = float(meta["tau_scale_nm"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise PolicyError(f"{npz_path}: corrupt or incomplete weights ({type(exc).__name__}: {exc})") from None
    _check_shapes(folder, Ws, bs)
    if not (math.isfinite(tau_scale) and tau_scale > 0):
        raise PolicyError(f"{meta_path}: tau_scale_nm {tau_scale!r}, expected a finite number > 0")
    if not all(np.all(np.isfinite(a)) for a in (*Ws, *bs)):
        raise PolicyError(f"{npz_path}: weights hold NaN or inf")
    return MlpWeights(Ws, bs, tau_scale), meta


def _check_shapes(folder, Ws, bs) -> None:
    if Ws[0].ndim != 2 or Ws[0].shape[1] != N_OBS:
        raise PolicyError(f"{folder}: the policy takes {Ws[0].shape[1:] or Ws[0].shape} inputs, but this robot's "
                          f"observation has {N_OBS} (q, v of {N_JOINTS} joints, then {N_COMMAND} command terms)")  # fmt: skip
    if Ws[-1].shape[0] != N_JOINTS:
        raise PolicyError(f"{folder}: the policy outputs {Ws[-1].shape[0]} torques, but this robot has {N_JOINTS} joints")
    for i, (W, b) in enumerate(zip(Ws, bs)):
        if W.ndim != 2 or b.shape != (W.shape[0],) or (i > 0 and W.shape[1] != Ws[i - 1].shape[0]):
            raise PolicyError(f"{folder}: layer {i} has W {W.shape} and b {b.shape}, which do not chain")
