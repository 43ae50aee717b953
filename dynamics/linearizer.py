"""The linearizer: from (τ_k, ∂τ/∂x, x_k) to one feedback law per board, and when boards are armed.

τ(x) ≈ τ_k + A (x − x_k) = A x + b, with b = τ_k − A x_k. The mode chooses A:

- ``interp``: A = ∂τ/∂x, the full n × 2n Jacobian (the paper's method);
- ``zoh``: A = 0, so τ = τ_k is held between evaluations (the paper's baseline);
- ``diag``: only each joint's own ∂τ_j/∂q_j and ∂τ_j/∂v_j, the joint-impedance
  law that stock firmware can run;
- ``local``: each board's rows keep only the columns of its own joints (their q and v): the law a
  board could run from its own encoders alone, without the ring's state of the others;
- ``riccati``: A = −K₀, the Riccati gain of an MPC's solver (controllers/mpc.py), so that
  τ = u₀ − K₀ (x − x₀). The controller gives it as its A, so here it passes like interp's;
  RunConfig allows the mode only with the mpc controller;
- ``interp-no-imu``: a floating robot's interp with the IMU's θ and ω columns zeroed, so the boards feed
  back the joints only (their ω term frozen at ω_k into b).

A floating robot's x = (θ, q, ω, v) (boards/state_layout.py): a law is expanded in the chart of its own
attitude R_k, where θ_k = 0, so b = τ_k − A x_k is taken with θ_k = 0, and the law carries R_k (base_quat)
for the firmware to read θ in that chart. It also carries b_no_imu = b + A_ω ω_k: what b becomes with the
IMU's columns frozen at x_k, the law a board runs on a stale IMU when told to (imu_stale_action).

With ``time_term`` (RunConfig.time_term; any mode) the law also expands in time: τ(x, t) ≈ τ_k + A (x − x_k)
+ ḃ (t − t_k), with ḃ = ∂τ/∂t at (x_k, t_k) from the controller (controllers/jacobian.py, torque_rate). The
paper's law holds t at t_k between evaluations, so a moving reference is tracked late by about L + T/2
(docs/results.md, "The frozen reference"); the boards apply ḃ (t − t_k) on their own clock.

The route of a law, and the one check made at each step:

1. controller output (x_k, τ_k, A): ``output_problem`` asks whether it is something the wire can carry
   (shapes, finite). The fleet's controller node asks before it sends (and sends only the reason when
   not); the in-process executor asks in place of the wire. Either way the linearizer counts the refusal.
2. linearizer (``Linearizer.build``): its own policy only, the sanity bound |A| <= max_gain on the
   controller's output; a breach is a ``LinearizationRejected``, counted, and no law is built. Then A by
   mode, b = τ_k − A x_k, and the rows of each board in board-map order (``BoardLaw``).
3. wire: ``feedback_law_fields`` is the one conversion BoardLaw -> FeedbackLaw's fields; ``feedback_law``
   builds the message from them and ``encode`` makes its bytes, or the fleet's FeedbackLawEncoder writes the
   same bytes from them directly (schema/command_encoder.py).
4. inbox (``schema/inbox.py``): the strict decoder checks format (shapes, dtypes, finite, vocabulary)
   and the Inbox per-sender order and the addressee. In-process there are no bytes and no inbox.
5. queue: the board's mailbox (fleet) or the host link's in-flight queue (in-process) holds the law
   until due. The firmware's limits (the board's row count, apply tick) are checked once, statelessly,
   in ``boards/``.
6. stage: the one compiled writer of firmware memory puts it in the pending buffer.
7. tick: the firmware swaps it in at its apply tick and applies τ_rows = A_rows x + b_rows.

A rejection at step 1 or 2 sends no law; both executors then let the boards' law watchdog decide, and the
fleet tells each board that no law comes for that apply tick (``Linearizer.withheld_laws``). ``ArmPolicy``
is when boards are armed, the same for both executors.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from vhfi.boards import so3
from vhfi.boards.state_layout import StateLayout
from vhfi.dynamics.errors import ConfigError, RejectedData
from vhfi.dynamics.parameters import HOST_LINK_LATENCY_TICKS
from vhfi.dynamics.fixed_order import matmul
from vhfi.schema.messages import FeedbackLaw
from vhfi.schema.modes import (LAW_INTERP, LAW_INTERP_NO_IMU, LAW_LOCAL, LAW_RICCATI, LAW_WITHHELD, LAW_ZOH,
                               LINEARIZER_MODES, SAFE_LAW_TIMEOUT)

MODES = LINEARIZER_MODES  # interp, zoh, diag, riccati, local, interp-no-imu
FLOATING_ONLY_MODES = (LAW_INTERP_NO_IMU,)
STAND_MODES = tuple(m for m in MODES if m not in FLOATING_ONLY_MODES)  # the modes of a robot on a stand
REJECTED_OUTPUT = "controller_output"  # not what the wire can carry (shape, NaN): refused before the wire
REJECTED_GAIN = "max_gain"  # |A| above the linearizer's sanity bound
REARM_REASONS = (SAFE_LAW_TIMEOUT,)  # only a lapse of laws is the linearizer's to repair
REARM_HOLDOFF_S = 0.1  # [s] wall time between two re-arms of one board


@dataclasses.dataclass(frozen=True)
class BoardLaw:
    """τ_rows = A_rows · x + b_rows for one board, active from apply_tick."""

    board_id: int
    A_rows: np.ndarray  # (k, 2n) [Nm/rad | Nm.s/rad], read-only
    b_nm: np.ndarray  # (k,) [Nm], read-only
    apply_tick: int
    state_tick: int
    mode: str  # one of MODES, or LAW_WITHHELD: no law for this apply tick
    b_dot_nm_s: np.ndarray | None = None  # (k,) [Nm/s] the time term ḃ, read-only; None: none
    base_quat: np.ndarray | None = None  # (4,) a floating robot's law: its attitude R_k (w, x, y, z); None on a stand
    b_no_imu_nm: np.ndarray | None = None  # (k,) [Nm] its b with the IMU's columns frozen at x_k


def feedback_law_fields(law: BoardLaw) -> dict:
    """The one conversion of a board's law to its wire message's fields (besides the header): FeedbackLaw's, and
    schema.command_encoder.FeedbackLawEncoder.encode's keywords."""
    return dict(board_id=law.board_id, A_rows=law.A_rows, b_nm=law.b_nm, apply_tick=law.apply_tick,
                state_tick=law.state_tick, mode=law.mode, b_dot_nm_s=law.b_dot_nm_s, base_quat_wxyz=law.base_quat,
                b_no_imu_nm=law.b_no_imu_nm)  # fmt: skip


def feedback_law(law: BoardLaw, *, sender: str, seq: int) -> FeedbackLaw:
    """A board's law as its wire message; the header's tick is the law's state tick."""
    return FeedbackLaw(sender=sender, seq=seq, tick=law.state_tick, **feedback_law_fields(law))


@dataclasses.dataclass(frozen=True)
class RejectionRecord:
    """How many linearizations were rejected, and why the first and the last one were (with their state ticks)."""

    count: int = 0
    first_tick: int = -1
    first_reason: str = ""
    last_tick: int = -1
    last_reason: str = ""

    def added(self, state_tick: int, problem: str) -> "RejectionRecord":
        reason = rejection_text(state_tick, problem)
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


def rejection_text(state_tick: int, problem: str) -> str:
    return f"linearization at tick {state_tick} rejected: {problem}"


def output_problem(x_k, tau_k, A_full, n_joints: int, tau_dot=None, n_state: int | None = None) -> str | None:
    """Why a controller output is not (x (S,), τ (n,), A (n, S)[, ∂τ/∂t (n,)]) of finite numbers, or None; S is
    n_state, 2n by default (2n + 6 for a floating robot).

    This is what the wire can carry (step 1 of the route): the fleet's controller node asks before it sends,
    the in-process executor in place of the wire. tau_dot None: a law without a time term.
    """
    try:
        x_k, tau_k, A_full = (np.asarray(a, dtype=float) for a in (x_k, tau_k, A_full))
        tau_dot = None if tau_dot is None else np.asarray(tau_dot, dtype=float)
    except (TypeError, ValueError) as exc:
        return f"controller output is not numeric arrays: {exc}"
    n = n_joints
    S = 2 * n if n_state is None else n_state
    if x_k.shape != (S,) or tau_k.shape != (n,) or A_full.shape != (n, S):
        return f"expected x ({S},), tau ({n},), A ({n}, {S}); got {x_k.shape}, {tau_k.shape}, {A_full.shape}"
    if tau_dot is not None and tau_dot.shape != (n,):
        return f"expected dtau/dt ({n},), got {tau_dot.shape}"
    if not (np.all(np.isfinite(x_k)) and np.all(np.isfinite(tau_k)) and np.all(np.isfinite(A_full))):
        return "controller output holds NaN or inf"
    if tau_dot is not None and not np.all(np.isfinite(tau_dot)):
        return "controller's dtau/dt holds NaN or inf"
    return None


class LinearizationRejected(RejectedData):
    """A controller output that cannot become a law; the message says why.

    Attributes: reason (REJECTED_OUTPUT or REJECTED_GAIN), state_tick, problem (the message without the
    tick), and, for the sanity bound, value (the largest |A|) and bound (max_gain); None where they do not
    apply. No board: a linearization is refused whole.
    """

    def __init__(self, state_tick: int, problem: str, *, reason: str = REJECTED_OUTPUT, value: float | None = None,
                 bound: float | None = None):  # fmt: skip
        field = "A" if reason == REJECTED_GAIN else None
        super().__init__(rejection_text(state_tick, problem), reason=reason, field=field)
        self.state_tick = int(state_tick)
        self.problem = problem
        self.value = value
        self.bound = bound


class Linearizer:
    """Builds and splits laws; the only component allowed to command boards."""

    def __init__(self, joint_index, mode: str = LAW_INTERP, latency_ticks: int = HOST_LINK_LATENCY_TICKS,
                 max_gain: float = 1e6, time_term: bool = False, floating: bool = False):  # fmt: skip
        """floating: a floating robot's x = (θ, q, ω, v), with its IMU's columns."""
        if mode not in MODES:
            raise ConfigError(f"unknown linearizer mode {mode!r}; valid modes: {', '.join(MODES)}")
        if mode in FLOATING_ONLY_MODES and not floating:
            raise ConfigError(f"mode {mode!r} zeroes the IMU's columns, which only a floating robot's law has")
        if isinstance(latency_ticks, bool) or not isinstance(latency_ticks, (int, np.integer)) or latency_ticks < 1:
            raise ConfigError(f"host-link latency L must be an integer >= 1 tick, got {latency_ticks!r}")
        if isinstance(max_gain, bool) or not isinstance(max_gain, (int, float)) or not (math.isfinite(max_gain) and max_gain > 0):
            raise ConfigError(f"max_gain must be a finite number > 0 [Nm/rad, Nm.s/rad], got {max_gain!r}")
        if not isinstance(time_term, bool):
            raise ConfigError(f"time_term must be true or false, got {time_term!r}")
        self.mode = mode
        self.time_term = time_term
        self.latency_ticks = int(latency_ticks)
        self.max_gain = float(max_gain)
        # Board b's joints, in board-map order: its law's rows.
        self.board_rows = tuple(np.asarray(rows, dtype=np.int64) for rows in joint_index)
        self.n_joints = int(sum(rows.size for rows in self.board_rows))
        self.layout = StateLayout(self.n_joints, floating=bool(floating))
        self._diag_mask = self._make_diag_mask(self.layout)
        self._local_mask = self._make_local_mask(self.board_rows, self.layout)
        self.rejections = RejectionRecord()

    @property
    def rejected(self) -> int:
        """How many linearizations were rejected so far."""
        return self.rejections.count

    @staticmethod
    def _make_diag_mask(layout: StateLayout) -> np.ndarray:
        n, joints = layout.n_joints, np.arange(layout.n_joints)
        mask = np.zeros((n, layout.n_state), dtype=bool)
        mask[joints, layout.q_column(joints)] = True
        mask[joints, layout.v_column(joints)] = True
        return mask

    @staticmethod
    def _make_local_mask(board_rows, layout: StateLayout) -> np.ndarray:
        mask = np.zeros((layout.n_joints, layout.n_state), dtype=bool)
        for rows in board_rows:
            own = np.concatenate([layout.q_column(rows), layout.v_column(rows)])  # the board's joints' q and v
            mask[np.ix_(rows, own)] = True
        return mask

    def feedback_matrix(self, A_full: np.ndarray) -> np.ndarray:
        """A as the mode wants it."""
        if self.mode in (LAW_INTERP, LAW_RICCATI):
            return A_full.copy()
        if self.mode == LAW_ZOH:
            return np.zeros_like(A_full)
        if self.mode == LAW_LOCAL:
            return np.where(self._local_mask, A_full, 0.0)
        if self.mode == LAW_INTERP_NO_IMU:
            A = A_full.copy()
            A[:, self.layout.imu_columns()] = 0.0
            return A
        return np.where(self._diag_mask, A_full, 0.0)

    def reject(self, state_tick: int, problem: str, **fields) -> LinearizationRejected:
        """Count a linearization that cannot become a law (here, or refused before the wire); returns the error."""
        self.rejections = self.rejections.added(state_tick, problem)
        return LinearizationRejected(state_tick, problem, **fields)

    def build(self, x_k: np.ndarray, tau_k: np.ndarray, A_full: np.ndarray, state_tick: int,
              tau_dot: np.ndarray | None = None) -> list[BoardLaw]:  # fmt: skip
        """Form A and b (and ḃ = tau_dot, ∂τ/∂t, with the time term) and split them per board, from an output the
        wire can carry (``output_problem``).

        Raises LinearizationRejected (counted, reason kept) when |A| is above max_gain, or when the time term
        is on and the output has no ∂τ/∂t.
        """
        x_k, tau_k, A_full = (np.asarray(a, dtype=float) for a in (x_k, tau_k, A_full))
        if self.time_term and tau_dot is None:
            raise self.reject(state_tick, "the law's time term is on but the controller output has no dtau/dt")
        b_dot = np.asarray(tau_dot, dtype=float) if self.time_term else None
        gain = np.max(np.abs(A_full))
        if not gain <= self.max_gain:  # written so that a NaN, which output_problem refuses first, fails too
            problem = f"|A| reaches {gain:.3g}, above the sanity bound {self.max_gain:.3g}"
            raise self.reject(state_tick, problem, reason=REJECTED_GAIN, value=float(gain), bound=self.max_gain)
        A = self.feedback_matrix(A_full)
        layout = self.layout
        b = tau_k - matmul(A, layout.in_law_chart(x_k))  # b = τ_k − A·x_k, θ_k = 0 in the law's own chart
        quat = b_no_imu = None
        if layout.floating:
            quat = so3.exp(x_k[layout.theta])
            b_no_imu = b + matmul(A[:, layout.omega], x_k[layout.omega])  # θ's term is 0 at x_k
        apply_tick = int(state_tick) + self.latency_ticks
        return [self._board_law(board_id, A[rows], b[rows], apply_tick, state_tick, self.mode,
                                None if b_dot is None else b_dot[rows], quat,
                                None if b_no_imu is None else b_no_imu[rows])
                for board_id, rows in enumerate(self.board_rows)]  # fmt: skip

    def withheld_laws(self, state_tick: int) -> list[BoardLaw]:
        """No law for this state's apply tick, per board (A_rows = 0, b = 0): what the fleet sends on a rejection."""
        apply_tick = int(state_tick) + self.latency_ticks
        n_state = self.layout.n_state
        return [self._board_law(board_id, np.zeros((rows.size, n_state)), np.zeros(rows.size), apply_tick,
                                state_tick, LAW_WITHHELD)
                for board_id, rows in enumerate(self.board_rows)]  # fmt: skip

    @staticmethod
    def _board_law(board_id: int, A_rows, b_nm, apply_tick: int, state_tick: int, mode: str,
                   b_dot_nm_s=None, base_quat=None, b_no_imu_nm=None) -> BoardLaw:  # fmt: skip
        A_rows, b_nm = _read_only(A_rows), _read_only(b_nm)
        return BoardLaw(board_id, A_rows, b_nm, apply_tick, int(state_tick), mode, _read_only(b_dot_nm_s),
                        _read_only(base_quat), _read_only(b_no_imu_nm))  # fmt: skip


def _read_only(array) -> np.ndarray | None:
    """A read-only float copy (a law's parts are shared with the wire and the boards), None as it is."""
    if array is None:
        return None
    copy = np.array(array, dtype=float)
    copy.setflags(write=False)
    return copy


@dataclasses.dataclass(frozen=True)
class ArmOrder:
    """Arm (or disarm) one board from the first tick >= at_tick."""

    board_id: int
    at_tick: int
    arm: bool = True
    rearm_reason: str = ""  # for a re-arm: the SAFE reason it repairs


class ArmPolicy:
    """When the linearizer arms and disarms boards; both executors follow it.

    - Every board is armed for the tick its first law applies (lockstep boards wait for both).
    - A board latched SAFE for a reason in REARM_REASONS (a lapse of laws) is re-armed with the next laws,
      at most once per rearm_holdoff_s of wall time. A stale peer or a limit violation is a hardware matter
      for the operator: never re-armed here. (In-process a latch ends the run, so no board is reported.)
    - On stop, every board is disarmed if any was armed.
    """

    def __init__(self, n_boards: int, rearm_holdoff_s: float = REARM_HOLDOFF_S):
        self.n_boards = int(n_boards)
        self.rearm_holdoff_s = float(rearm_holdoff_s)
        self.armed = False
        self.rearms = 0
        self._safe_reason: dict[int, str] = {}  # boards last reported SAFE, and why
        self._rearmed_at_s: dict[int, float] = {}

    def note_board(self, board_id: int, safe: bool, reason: str) -> None:
        """A board's latest reported mode: SAFE (and why) or not."""
        if safe:
            self._safe_reason[board_id] = reason
        else:
            self._safe_reason.pop(board_id, None)

    def orders_for(self, laws: Sequence[BoardLaw], now_s: float = 0.0) -> list[ArmOrder]:
        """The arm orders to send before these laws (all for the laws' apply tick); now_s is the wall clock [s]."""
        apply_tick = laws[0].apply_tick
        orders = []
        if not self.armed:
            orders = [ArmOrder(law.board_id, law.apply_tick) for law in laws]
            self.armed = True
        for b, reason in list(self._safe_reason.items()):
            if reason in REARM_REASONS and now_s - self._rearmed_at_s.get(b, -math.inf) > self.rearm_holdoff_s:
                orders.append(ArmOrder(b, apply_tick, rearm_reason=reason))
                self.rearms += 1
                self._rearmed_at_s[b] = now_s
                del self._safe_reason[b]
        return orders

    def disarm_orders(self) -> list[ArmOrder]:
        """On stop: every board to its safe law, if any was armed."""
        return [ArmOrder(b, 0, arm=False) for b in range(self.n_boards)] if self.armed else []
