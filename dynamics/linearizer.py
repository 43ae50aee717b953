"""The linearizer: from (τ_k, ∂τ/∂x, x_k) to one validated feedback law per board.

τ(x) ≈ τ_k + A (x − x_k) = A x + b, with b = τ_k − A x_k. The mode chooses A:

- ``interp``: A = ∂τ/∂x, the full n × 2n Jacobian (the paper's method);
- ``zoh``: A = 0, so τ = τ_k is held between evaluations (the paper's baseline);
- ``diag``: only each joint's own ∂τ_j/∂q_j and ∂τ_j/∂v_j, the joint-impedance
  law that stock firmware can run.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .errors import ConfigError

MODES = ("interp", "zoh", "diag")


@dataclasses.dataclass(frozen=True)
class BoardLaw:
    """τ_rows = A_rows · x + b_rows for one board, active from apply_tick."""

    board_id: int
    A_rows: np.ndarray  # (2, 2n) [Nm/rad | Nm.s/rad]
    b_nm: np.ndarray  # (2,)
    apply_tick: int
    state_tick: int
    mode: str


class LinearizationRejected(ConfigError):
    """The controller output cannot become a law; the message says why."""


class Linearizer:
    """Builds and splits laws; the only component allowed to command boards."""

    def __init__(self, joint_index, mode: str = "interp", latency_ticks: int = 40, max_gain: float = 1e6):
        if mode not in MODES:
            raise ConfigError(f"unknown linearizer mode {mode!r}; valid modes: {', '.join(MODES)}")
        if isinstance(latency_ticks, bool) or not isinstance(latency_ticks, (int, np.integer)) or latency_ticks < 1:
            raise ConfigError(f"host-link latency L must be an integer >= 1 tick, got {latency_ticks!r}")
        self.mode = mode
        self.latency_ticks = int(latency_ticks)
        self.max_gain = float(max_gain)
        self.joint_index = np.asarray(joint_index, dtype=np.int64)
        self.n_joints = int(self.joint_index.size)
        self._diag_mask = self._make_diag_mask(self.n_joints)
        self.rejected = 0

    @staticmethod
    def _make_diag_mask(n: int) -> np.ndarray:
        mask = np.zeros((n, 2 * n), dtype=bool)
        mask[np.arange(n), np.arange(n)] = True
        mask[np.arange(n), n + np.arange(n)] = True
        return mask

    def feedback_matrix(self, A_full: np.ndarray) -> np.ndarray:
        """A as the mode wants it."""
        if self.mode == "interp":
            return A_full.copy()
        if self.mode == "zoh":
            return np.zeros_like(A_full)
        return np.where(self._diag_mask, A_full, 0.0)

    def build(self, x_k: np.ndarray, tau_k: np.ndarray, A_full: np.ndarray, state_tick: int) -> list[BoardLaw]:
        """Validate, form A and b, split per board. Raises LinearizationRejected."""
        n = self.n_joints
        x_k = np.asarray(x_k, dtype=float)
        tau_k = np.asarray(tau_k, dtype=float)
        A_full = np.asarray(A_full, dtype=float)
        problem = None
        if x_k.shape != (2 * n,) or tau_k.shape != (n,) or A_full.shape != (n, 2 * n):
            problem = f"expected x ({2 * n},), tau ({n},), A ({n}, {2 * n}); got {x_k.shape}, {tau_k.shape}, {A_full.shape}"
        elif not (np.all(np.isfinite(x_k)) and np.all(np.isfinite(tau_k)) and np.all(np.isfinite(A_full))):
            problem = "controller output holds NaN or inf"
        elif np.max(np.abs(A_full)) > self.max_gain:
            problem = f"|A| reaches {np.max(np.abs(A_full)):.3g}, above the sanity bound {self.max_gain:.3g}"
        if problem is not None:
            self.rejected += 1
            raise LinearizationRejected(f"linearization at tick {state_tick} rejected: {problem}")
        A = self.feedback_matrix(A_full)
        b = tau_k - A @ x_k  # b = τ_k − A·x_k
        apply_tick = int(state_tick) + self.latency_ticks
        laws = []
        for board_id, rows in enumerate(self.joint_index):
            A_rows = A[rows].copy()
            b_rows = b[rows].copy()
            A_rows.setflags(write=False)
            b_rows.setflags(write=False)
            laws.append(BoardLaw(board_id, A_rows, b_rows, apply_tick, int(state_tick), self.mode))
        return laws
