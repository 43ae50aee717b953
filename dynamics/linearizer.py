"""The linearizer: from (τ_k, ∂τ/∂x, x_k) to one validated feedback law per board.

τ(x) ≈ τ_k + A (x − x_k) = A x + b, with b = τ_k − A x_k. The mode chooses A:

- ``interp``: A = ∂τ/∂x, the full n × 2n Jacobian (the paper's method);
- ``zoh``: A = 0, so τ = τ_k is held between evaluations (the paper's baseline);
- ``diag``: only each joint's own ∂τ_j/∂q_j and ∂τ_j/∂v_j, the joint-impedance
  law that stock firmware can run.

A controller output that cannot become a law (wrong shape, NaN or inf, |A| above
the sanity bound) is rejected: counted, its reason kept, and no law is built.
Both executors then apply no law and let the boards' law watchdog decide.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from vhfi.dynamics.errors import ConfigError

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


@dataclasses.dataclass(frozen=True)
class RejectionRecord:
    """How many linearizations were rejected, and why the first and the last one were (with their state ticks)."""

    count: int = 0
    first_tick: int = -1
    first_reason: str = ""
    last_tick: int = -1
    last_reason: str = ""

    def added(self, state_tick: int, problem: str) -> "RejectionRecord":
        reason = f"linearization at tick {state_tick} rejected: {problem}"
        if self.count == 0:
            return RejectionRecord(1, int(state_tick), reason, int(state_tick), reason)
        return RejectionRecord(self.count + 1, self.first_tick, self.first_reason, int(state_tick), reason)

    def as_dict(self) -> dict:
        """The keys a run's JSON record, the fleet nodes' results and the fleet's summary carry."""
        return {"rejected_linearizations": self.count, "first_rejection": self.first_reason,
                "first_rejection_tick": self.first_tick, "last_rejection": self.last_reason,
                "last_rejection_tick": self.last_tick}  # fmt: skip

    @classmethod
    def from_dict(cls, d: dict) -> "RejectionRecord":
        """Inverse of as_dict; a dict without the keys (a node that did not report) is no rejection."""
        if not d.get("rejected_linearizations"):
            return cls()
        return cls(int(d["rejected_linearizations"]), int(d["first_rejection_tick"]), str(d["first_rejection"]),
                   int(d["last_rejection_tick"]), str(d["last_rejection"]))  # fmt: skip


def output_problem(x_k, tau_k, A_full, n_joints: int) -> str | None:
    """Why a controller output is not (x (2n,), τ (n,), A (n, 2n)) of finite numbers, or None.

    The wire cannot carry such an output either: the fleet's controller node checks this before sending.
    """
    try:
        x_k, tau_k, A_full = (np.asarray(a, dtype=float) for a in (x_k, tau_k, A_full))
    except (TypeError, ValueError) as exc:
        return f"controller output is not numeric arrays: {exc}"
    n = n_joints
    if x_k.shape != (2 * n,) or tau_k.shape != (n,) or A_full.shape != (n, 2 * n):
        return f"expected x ({2 * n},), tau ({n},), A ({n}, {2 * n}); got {x_k.shape}, {tau_k.shape}, {A_full.shape}"
    if not (np.all(np.isfinite(x_k)) and np.all(np.isfinite(tau_k)) and np.all(np.isfinite(A_full))):
        return "controller output holds NaN or inf"
    return None


class LinearizationRejected(ConfigError):
    """The controller output cannot become a law; the message says why."""


class Linearizer:
    """Builds and splits laws; the only component allowed to command boards."""

    def __init__(self, joint_index, mode: str = "interp", latency_ticks: int = 40, max_gain: float = 1e6):
        if mode not in MODES:
            raise ConfigError(f"unknown linearizer mode {mode!r}; valid modes: {', '.join(MODES)}")
        if isinstance(latency_ticks, bool) or not isinstance(latency_ticks, (int, np.integer)) or latency_ticks < 1:
            raise ConfigError(f"host-link latency L must be an integer >= 1 tick, got {latency_ticks!r}")
        if isinstance(max_gain, bool) or not isinstance(max_gain, (int, float)) or not (math.isfinite(max_gain) and max_gain > 0):
            raise ConfigError(f"max_gain must be a finite number > 0 [Nm/rad, Nm.s/rad], got {max_gain!r}")
        self.mode = mode
        self.latency_ticks = int(latency_ticks)
        self.max_gain = float(max_gain)
        self.joint_index = np.asarray(joint_index, dtype=np.int64)
        self.n_joints = int(self.joint_index.size)
        self._diag_mask = self._make_diag_mask(self.n_joints)
        self.rejections = RejectionRecord()

    @property
    def rejected(self) -> int:
        """How many linearizations were rejected so far."""
        return self.rejections.count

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

    def problem(self, x_k, tau_k, A_full) -> str | None:
        """Why (x_k, τ_k, A) cannot become a law, or None."""
        problem = output_problem(x_k, tau_k, A_full, self.n_joints)
        if problem is None:
            gain = np.max(np.abs(A_full))
            if gain > self.max_gain:
                problem = f"|A| reaches {gain:.3g}, above the sanity bound {self.max_gain:.3g}"
        return problem

    def reject(self, state_tick: int, problem: str) -> LinearizationRejected:
        """Count a linearization that cannot become a law (here, or refused by the controller); returns the error."""
        self.rejections = self.rejections.added(state_tick, problem)
        return LinearizationRejected(self.rejections.last_reason)

    def build(self, x_k: np.ndarray, tau_k: np.ndarray, A_full: np.ndarray, state_tick: int) -> list[BoardLaw]:
        """Validate, form A and b, split per board. Raises LinearizationRejected (counted, reason kept)."""
        problem = self.problem(x_k, tau_k, A_full)
        if problem is not None:
            raise self.reject(state_tick, problem)
        x_k, tau_k, A_full = (np.asarray(a, dtype=float) for a in (x_k, tau_k, A_full))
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
