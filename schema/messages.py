"""The seven wire messages: BoardState, ImuState, Linearization, FeedbackLaw, ArmCommand, Health, Telemetry.

A floating robot's state has the IMU's columns first in each half, x = (θ, q, ω, v) (boards/state_layout.py):
BASE_COLUMNS more than a robot on a stand, whose x = (q, v)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

from vhfi.schema.arrays import FloatArray, array_field, frozen_array, optional_array_field
from vhfi.schema.checks import (
    check_bool,
    check_counter_map,
    check_float,
    check_float_map,
    check_int,
    check_int_tuple,
    check_optional_str,
    check_str,
)
from vhfi.schema.errors import REASON_INVALID, REASON_SHAPE, ConfigError, DecodeError
from vhfi.schema.fields import omitted_at_default
from vhfi.schema.header import SEQ_LIMIT, Message
from vhfi.schema.modes import BOARD_MODES, HEALTH_STATUSES, LAW_MODES, LAW_WITHHELD, LAW_ZOH, MODE_SAFE, SAFE_NONE, SAFE_REASONS

JOINTS_PER_BOARD = 2  # a uOmodri board drives two motors
BASE_COLUMNS = 6  # a floating robot's base attitude θ (3) and angular velocity ω (3), from the IMU
QUAT_NORM_TOLERANCE = 1e-6  # a law's attitude must be a unit quaternion within this


def state_columns(n_joints: int, floating: bool) -> int:
    """len(x) for a robot of n_joints: 2n on a stand, 2n + BASE_COLUMNS on the ground."""
    return 2 * n_joints + (BASE_COLUMNS if floating else 0)


def _shape_error(field: str, got: tuple[int, ...], expected: str) -> DecodeError:
    return DecodeError(f"field {field!r}: got shape {got}, expected {expected}", reason=REASON_SHAPE, field=field)


def validate_n_joints(n_joints: int) -> int:
    """The receiver's n_joints argument; a bad one is the receiver's setup, so a ConfigError, not a DecodeError."""
    if isinstance(n_joints, bool) or not isinstance(n_joints, int) or n_joints < 1:
        raise ConfigError(field="n_joints", value=n_joints, expected="an int >= 1")
    return n_joints


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class BoardState(Message):
    """One board's own joints at `tick`, published every 40 ticks.

    joint_index maps the board's two motors to indices in the robot joint
    vector; tau_nm is the torque last commanded; law_seq is the seq of the
    active FeedbackLaw, or -1 when none is active.
    """

    KIND = "board_state"

    board_id: int
    joint_index: tuple[int, int]
    q_rad: FloatArray = array_field()  # [rad], shape (2,)
    v_rad_s: FloatArray = array_field()  # [rad/s], shape (2,)
    tau_nm: FloatArray = array_field()  # [N m], shape (2,)
    mode: str
    safe_reason: str
    law_seq: int

    def __post_init__(self) -> None:
        super().__post_init__()
        self._set("board_id", check_int(self.board_id, "board_id"))
        index = check_int_tuple(self.joint_index, "joint_index", length=JOINTS_PER_BOARD)
        if len(set(index)) != len(index):
            raise DecodeError(
                f"field 'joint_index': got {index}, expected distinct joint indices",
                reason=REASON_INVALID,
                field="joint_index",
            )
        self._set("joint_index", index)
        for name in ("q_rad", "v_rad_s", "tau_nm"):
            arr = frozen_array(getattr(self, name), name, ndim=1)
            if arr.shape != (JOINTS_PER_BOARD,):
                raise _shape_error(name, arr.shape, f"({JOINTS_PER_BOARD},), one value per board joint")
            self._set(name, arr)
        mode = check_str(self.mode, "mode", choices=BOARD_MODES)
        reason = check_str(self.safe_reason, "safe_reason", choices=SAFE_REASONS)
        # A SAFE board always says why; any other mode carries no reason.
        if (mode == MODE_SAFE) != (reason != SAFE_NONE):
            raise DecodeError(
                f"field 'safe_reason': got {reason!r} with mode {mode!r}, expected a non-empty reason "
                f"exactly when mode is {MODE_SAFE!r}",
                reason=REASON_INVALID,
                field="safe_reason",
            )
        self._set("mode", mode)
        self._set("safe_reason", reason)
        self._set("law_seq", check_int(self.law_seq, "law_seq", lo=-1, hi=SEQ_LIMIT - 1))

    def check_n_joints(self, n_joints: int, floating: bool = False) -> None:
        n = validate_n_joints(n_joints)
        if max(self.joint_index) >= n:
            raise DecodeError(
                f"field 'joint_index': got {self.joint_index}, expected indices below n_joints = {n}",
                reason=REASON_SHAPE,
                field="joint_index",
            )


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class ImuState(Message):
    """A floating robot's IMU member at `tick`, published every 40 ticks: the attitude estimate θ (a rotation
    vector, in the chart at the identity: world from base) and the gyroscope's ω, base frame, as the ring
    carries them. stamp_tick is when the sample they came from was measured (-1: none taken yet)."""

    KIND = "imu_state"

    theta_rad: FloatArray = array_field()  # [rad], shape (3,)
    omega_rad_s: FloatArray = array_field()  # [rad/s], shape (3,)
    stamp_tick: int

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("theta_rad", "omega_rad_s"):
            arr = frozen_array(getattr(self, name), name, ndim=1)
            if arr.shape != (3,):
                raise _shape_error(name, arr.shape, "(3,)")
            self._set(name, arr)
        stamp = check_int(self.stamp_tick, "stamp_tick", lo=-1)
        if stamp > self.tick:
            raise DecodeError(f"field 'stamp_tick': got {stamp}, expected <= tick = {self.tick} (a sample cannot "
                              "come from the future)", reason=REASON_INVALID, field="stamp_tick")  # fmt: skip
        self._set("stamp_tick", stamp)


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Linearization(Message):
    """Controller output at one state x_k: tau_k = tau(x_k) and A = dtau/dx at x_k.

    x stacks (q, v) for all n joints, shape (2n,), or (θ, q, ω, v) for a floating
    robot, shape (2n + 6,); A has shape (n, len(x)) with off-diagonal terms
    included. tau_dot_nm_s, when given, is ∂τ/∂t at (x_k, t_k),
    for a law with a time term (absent otherwise). withheld, when not empty, is
    why the controller refused its output at x_k (NaN, wrong shape: nothing the
    wire can carry); tau_nm and A are zeros then, and the linearizer counts the
    reason and commands no law for this state.
    """

    KIND = "linearization"

    state_tick: int
    x: FloatArray = array_field()  # [rad, rad/s], shape (2n,) or (2n + 6,)
    tau_nm: FloatArray = array_field()  # [N m], shape (n,)
    A: FloatArray = array_field()  # [N m/rad, N m s/rad], shape (n, len(x))
    controller: str
    compute_us: float  # [us] controller wall time for this evaluation
    withheld: str = omitted_at_default("")  # why the controller refused this output; "" when it did not
    tau_dot_nm_s: FloatArray | None = optional_array_field()  # [N m/s], shape (n,): ∂τ/∂t; None when not asked

    def __post_init__(self) -> None:
        super().__post_init__()
        self._set("state_tick", check_int(self.state_tick, "state_tick"))
        x = frozen_array(self.x, "x", ndim=1)
        if x.shape[0] < 2 or x.shape[0] % 2:
            raise _shape_error("x", x.shape, "(2n,) or (2n + 6,) with n >= 1: positions then velocities")
        tau = frozen_array(self.tau_nm, "tau_nm", ndim=1)
        n = tau.shape[0]
        if n < 1 or x.shape[0] not in (state_columns(n, False), state_columns(n, True)):
            on_ground = (x.shape[0] - BASE_COLUMNS) // 2
            also = f" or ({on_ground},) = ((len(x) - {BASE_COLUMNS}) / 2,) with the IMU's columns" if on_ground > 0 else ""
            raise _shape_error("tau_nm", tau.shape, f"({x.shape[0] // 2},) = (len(x) / 2,) on a stand{also}")
        A = frozen_array(self.A, "A", ndim=2)
        if A.shape != (n, x.shape[0]):
            raise _shape_error("A", A.shape, f"({n}, {x.shape[0]}) = (n, len(x)) with n = len(tau_nm)")
        self._set("x", x)
        self._set("tau_nm", tau)
        self._set("A", A)
        self._set("controller", check_str(self.controller, "controller"))
        self._set("compute_us", check_float(self.compute_us, "compute_us", lo=0.0))
        withheld = check_str(self.withheld, "withheld", allow_empty=True)
        # A refused output is not sent, only its reason: nothing in it may look like a law.
        if withheld and (np.any(tau != 0.0) or np.any(A != 0.0)):
            raise DecodeError(
                f"field 'withheld': got {withheld!r} with non-zero tau_nm or A, expected tau_nm == 0 and A == 0",
                reason=REASON_INVALID,
                field="withheld",
            )
        self._set("withheld", withheld)
        if self.tau_dot_nm_s is not None:
            tau_dot = frozen_array(self.tau_dot_nm_s, "tau_dot_nm_s", ndim=1)
            if tau_dot.shape != (n,):
                raise _shape_error("tau_dot_nm_s", tau_dot.shape, f"({n},) = (n,) with n = len(tau_nm)")
            if withheld:
                raise DecodeError(f"field 'tau_dot_nm_s': got a value with withheld {withheld!r}, expected none",
                                  reason=REASON_INVALID, field="tau_dot_nm_s")  # fmt: skip
            self._set("tau_dot_nm_s", tau_dot)

    @property
    def n_joints(self) -> int:
        return int(self.tau_nm.shape[0])

    def check_n_joints(self, n_joints: int, floating: bool = False) -> None:
        n = validate_n_joints(n_joints)
        cols = state_columns(n, floating)
        if self.n_joints != n or self.x.shape[0] != cols:
            raise _shape_error("A", self.A.shape, f"({n}, {cols}) for n_joints = {n}"
                               + (" with the IMU's columns" if floating else ""))  # fmt: skip


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class FeedbackLaw(Message):
    """One board's rows of tau = A x + b, valid from apply_tick, computed from the state at state_tick.

    A_rows has shape (k, len(x)): the board's k joints against the full state;
    b_nm = tau_k - A x_k for those rows. A floating robot's law also carries
    base_quat_wxyz, the attitude q_k its θ columns are read about (θ = Log(q_kᵀ q)),
    and b_no_imu_nm, its b with θ and ω frozen at x_k (the law on a stale IMU). b_dot_nm_s, when given, is the time term
    ḃ (k,): the board applies b + ḃ (t - t_k), t_k the state tick's time; absent,
    ḃ = 0 (the paper's law, and the bytes of every law before the term existed).
    Mode "withheld" is no law: the
    linearization for state_tick was rejected, A_rows and b_nm are zeros, and the
    board applies nothing (a lockstep board stops waiting for apply_tick).
    """

    KIND = "feedback_law"

    board_id: int
    A_rows: FloatArray = array_field()  # [N m/rad, N m s/rad], shape (k, 2n)
    b_nm: FloatArray = array_field()  # [N m], shape (k,)
    apply_tick: int
    state_tick: int
    mode: str
    b_dot_nm_s: FloatArray | None = optional_array_field()  # [N m/s], shape (k,); None: no time term
    base_quat_wxyz: FloatArray | None = optional_array_field()  # (4,) world from base at x_k; None on a stand
    b_no_imu_nm: FloatArray | None = optional_array_field()  # [N m], shape (k,); with base_quat_wxyz only

    def __post_init__(self) -> None:
        super().__post_init__()
        self._set("board_id", check_int(self.board_id, "board_id"))
        A = frozen_array(self.A_rows, "A_rows", ndim=2)
        k, cols = A.shape
        if cols < 2 or cols % 2:
            raise _shape_error("A_rows", A.shape, "(k, 2n) with n >= 1: an even column count")
        if not 1 <= k <= cols // 2:
            raise _shape_error("A_rows", A.shape, f"(k, {cols}) with 1 <= k <= n = {cols // 2}")
        b = frozen_array(self.b_nm, "b_nm", ndim=1)
        if b.shape != (k,):
            raise _shape_error("b_nm", b.shape, f"({k},) = (k,) with k = A_rows.shape[0]")
        self._set("A_rows", A)
        self._set("b_nm", b)
        state_tick = check_int(self.state_tick, "state_tick")
        apply_tick = check_int(self.apply_tick, "apply_tick")
        # A law cannot take effect before the state it was computed from.
        if apply_tick < state_tick:
            raise DecodeError(
                f"field 'apply_tick': got {apply_tick}, expected >= state_tick = {state_tick}",
                reason=REASON_INVALID,
                field="apply_tick",
            )
        self._set("state_tick", state_tick)
        self._set("apply_tick", apply_tick)
        mode = check_str(self.mode, "mode", choices=LAW_MODES)
        if mode in (LAW_ZOH, LAW_WITHHELD) and np.any(A != 0.0):
            raise DecodeError(
                f"field 'A_rows': got non-zero entries with mode {mode!r}, expected A_rows == 0",
                reason=REASON_INVALID,
                field="A_rows",
            )
        if mode == LAW_WITHHELD and np.any(b != 0.0):
            raise DecodeError(
                "field 'b_nm': got non-zero entries with mode 'withheld', expected b_nm == 0 (no law)",
                reason=REASON_INVALID,
                field="b_nm",
            )
        self._set("mode", mode)
        if self.b_dot_nm_s is not None:
            b_dot = frozen_array(self.b_dot_nm_s, "b_dot_nm_s", ndim=1)
            if b_dot.shape != (k,):
                raise _shape_error("b_dot_nm_s", b_dot.shape, f"({k},) = (k,) with k = A_rows.shape[0]")
            if mode == LAW_WITHHELD:
                raise DecodeError("field 'b_dot_nm_s': got a value with mode 'withheld', expected none (no law)",
                                  reason=REASON_INVALID, field="b_dot_nm_s")  # fmt: skip
            self._set("b_dot_nm_s", b_dot)
        self._check_floating_parts(k)

    def _check_floating_parts(self, k: int) -> None:
        """A floating robot's attitude and b without the IMU: both or neither, a unit quaternion, k values."""
        if (self.base_quat_wxyz is None) != (self.b_no_imu_nm is None):
            field = "b_no_imu_nm" if self.b_no_imu_nm is None else "base_quat_wxyz"
            raise DecodeError(f"field {field!r}: missing, expected base_quat_wxyz and b_no_imu_nm together "
                              "(a floating robot's law) or neither", reason=REASON_INVALID, field=field)  # fmt: skip
        if self.base_quat_wxyz is None:
            return
        if self.A_rows.shape[1] < 2 + BASE_COLUMNS:
            raise _shape_error("A_rows", self.A_rows.shape, f"(k, 2n + {BASE_COLUMNS}) for a law with base_quat_wxyz")
        quat = frozen_array(self.base_quat_wxyz, "base_quat_wxyz", ndim=1)
        if quat.shape != (4,):
            raise _shape_error("base_quat_wxyz", quat.shape, "(4,): w, x, y, z")
        norm = float(np.sqrt(quat @ quat))
        if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
            raise DecodeError(f"field 'base_quat_wxyz': got norm {norm!r}, expected a unit quaternion (within "
                              f"{QUAT_NORM_TOLERANCE:g})", reason=REASON_INVALID, field="base_quat_wxyz")  # fmt: skip
        b_no_imu = frozen_array(self.b_no_imu_nm, "b_no_imu_nm", ndim=1)
        if b_no_imu.shape != (k,):
            raise _shape_error("b_no_imu_nm", b_no_imu.shape, f"({k},) = (k,) with k = A_rows.shape[0]")
        self._set("base_quat_wxyz", quat)
        self._set("b_no_imu_nm", b_no_imu)

    def check_n_joints(self, n_joints: int, floating: bool = False) -> None:
        n = validate_n_joints(n_joints)
        cols = state_columns(n, floating)
        if self.A_rows.shape[1] != cols or self.A_rows.shape[0] > n:
            raise _shape_error("A_rows", self.A_rows.shape, f"(k, {cols}) with k <= {n} for n_joints = {n}"
                               + (" with the IMU's columns" if floating else ""))  # fmt: skip
        if floating and self.mode != LAW_WITHHELD and self.base_quat_wxyz is None:
            raise DecodeError("field 'base_quat_wxyz': missing, expected the law's attitude (a floating robot's "
                              "law)", reason=REASON_INVALID, field="base_quat_wxyz")  # fmt: skip
        if not floating and self.base_quat_wxyz is not None:
            raise DecodeError("field 'base_quat_wxyz': got one, expected none (a robot on a stand has no IMU)",
                              reason=REASON_INVALID, field="base_quat_wxyz")  # fmt: skip


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class ArmCommand(Message):
    """Arm (or re-arm after SAFE) a board with arm=True; disarm it with arm=False."""

    KIND = "arm_command"

    board_id: int
    arm: bool

    def __post_init__(self) -> None:
        super().__post_init__()
        self._set("board_id", check_int(self.board_id, "board_id"))
        self._set("arm", check_bool(self.arm, "arm"))


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Health(Message):
    """A node's status and counters (e.g. rejections per reason); mode and safe_reason for boards."""

    KIND = "health"

    node: str
    status: str
    counters: Mapping[str, int]  # read-only, sorted by key
    mode: str | None = None
    safe_reason: str | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        self._set("node", check_str(self.node, "node"))
        self._set("status", check_str(self.status, "status", choices=HEALTH_STATUSES))
        self._set("counters", check_counter_map(self.counters, "counters"))
        self._set("mode", check_optional_str(self.mode, "mode"))
        self._set("safe_reason", check_optional_str(self.safe_reason, "safe_reason", choices=SAFE_REASONS))


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Telemetry(Message):
    """Free-form named numbers from a node; names should carry units (e.g. "latency_us")."""

    KIND = "telemetry"

    node: str
    values: Mapping[str, float]  # read-only, sorted by key

    def __post_init__(self) -> None:
        super().__post_init__()
        self._set("node", check_str(self.node, "node"))
        self._set("values", check_float_map(self.values, "values"))


MESSAGE_TYPES: tuple[type[Message], ...] = (BoardState, ImuState, Linearization, FeedbackLaw, ArmCommand, Health,
                                             Telemetry)  # fmt: skip
