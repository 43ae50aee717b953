"""The in-process executor: plant, three boards, controller and linearizer in order.

Virtual time, like the fleet's lockstep mode: the boards publish every 40
ticks, the controller runs on the newest published full state at its own
rate, and its law swaps in L ticks later. Deterministic by construction.

A floating robot's IMU is one more ring member (boards/tick.py, imu_tick): its
emulator (dynamics/imu.py) samples the plant between the 1 ms chunks, and each
sample reaches the member its latency later, inside a chunk, as a law does.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import logging
from typing import NamedTuple

import numpy as np

from vhfi.boards.bank import BoardBank
from vhfi.boards.state import F_MODE, SAFE

from vhfi.dynamics.controllers.base import TorqueController
from vhfi.dynamics.controllers.factory import make_controller
from vhfi.dynamics.controllers.jacobian import torque_rate, with_jacobian
from vhfi.dynamics.disturbance import Pusher
from vhfi.dynamics.imu import ImuEmulator, ImuSample
from vhfi.dynamics.errors import ConfigError, ControllerStepFailed, PhysicsError
from vhfi.dynamics.inprocess.fused import FusedLoop
from vhfi.dynamics.linearizer import (
    ArmPolicy,
    BoardLaw,
    LinearizationRejected,
    Linearizer,
    RejectionRecord,
    output_problem,
)
from vhfi.boards.config import TICK_HZ, TICK_S
from vhfi.dynamics.plant import Plant
from vhfi.dynamics.robot import checked_robot
from vhfi.dynamics.run_config import RunConfig

log = logging.getLogger("vhfi.executor")
REJECTION_LOG_EVERY_TICKS = TICK_HZ  # at most one rejection log line per simulated second (the count is exact)


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """The 1 kHz log of a run: true link state (not what the encoders saw)."""

    t_s: np.ndarray  # (T,)
    q_rad: np.ndarray  # (T, 6)
    v_rad_s: np.ndarray  # (T, 6)
    tau_nm: np.ndarray  # (T, 6) torque applied by the motors
    board_mode: np.ndarray  # (T, n_boards)
    aborted: bool
    abort_reason: str
    abort_time_s: float | None
    laws_applied: int
    controller_evaluations: int
    rejections: RejectionRecord  # linearizations the linearizer refused: no law was sent for them
    base: "BaseLog | None" = None  # a floating robot's base, feet and IMU; None on a stand
    counts: dict = dataclasses.field(default_factory=dict)  # a floating robot's IMU counters, and the boards' fallbacks

    def sha256(self) -> str:
        """Fingerprint of the joint-state log (and a floating robot's base attitude), for bit-identity checks
        across executors."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.q_rad).tobytes())
        h.update(np.ascontiguousarray(self.v_rad_s).tobytes())
        if self.base is not None:
            h.update(np.ascontiguousarray(self.base.quat_wxyz).tobytes())
        return h.hexdigest()


@dataclasses.dataclass(frozen=True)
class BaseLog:
    """A floating robot's 1 kHz log beside the joints': the true base, the feet, and what the IMU published."""

    quat_wxyz: np.ndarray  # (T, 4) world from base, true
    omega_rad_s: np.ndarray  # (T, 3) base frame, true
    position_m: np.ndarray  # (T, 3) world, true (not measured: no motion capture)
    foot_m: np.ndarray  # (T, feet, 3) the contact balls' centres, world
    foot_force_n: np.ndarray  # (T, feet) the ground's normal force on each
    imu_theta_rad: np.ndarray  # (T, 3) the IMU's published attitude (chart at the identity)


class LawsInFlight(NamedTuple):
    """One linearization's laws on the host link, with the seq the boards see for them."""

    seq: int
    laws: list[BoardLaw]


class InProcessExecutor:
    """Builds every part of a run from one RunConfig and steps them in order."""

    def __init__(self, cfg: RunConfig, controller: TorqueController | None = None, compiled: bool = True):
        self.cfg = cfg
        self.fw = cfg.firmware_config()
        checked_robot(cfg.robot)  # a user's robot file against its URDF, once per process, before any tick
        self.plant = Plant.of_run(cfg)
        self.bank = BoardBank(self.fw)
        self.loop = FusedLoop(self.plant, self.bank, use_compiled=compiled)
        self.pusher = Pusher(cfg.push, self.plant.model, self.plant.data, cfg.robot_file.task_frames[0])
        self.controller = with_jacobian(controller, self.fw.layout) if controller is not None else make_controller(cfg)
        period = TICK_HZ / self.controller.rate_hz
        if abs(period - round(period)) > 1e-9:
            raise ConfigError(f"controller rate {self.controller.rate_hz} Hz must divide the {TICK_HZ} Hz tick")
        self.controller_period_ticks = int(round(period))
        self.floating = cfg.robot_file.floating
        self.linearizer = Linearizer(self.fw.joint_index, cfg.mode, cfg.latency_ticks, time_term=cfg.time_term,
                                     floating=self.floating)  # fmt: skip
        self.layout = self.fw.layout
        self.arm_policy = ArmPolicy(self.fw.n_boards)
        self._seq = 0
        self._rejection_logged_tick: int | None = None
        self._rejections_not_logged = 0
        self.x_published = np.zeros(self.fw.n_state)
        # Laws on the host link: they reach the boards' pending buffer when
        # due, so a law in flight never overwrites one about to swap in.
        self.in_flight: collections.deque[LawsInFlight] = collections.deque()
        self.imu: ImuEmulator | None = None
        self.imu_in_flight: collections.deque[ImuSample] = collections.deque()
        if self.floating:
            self.imu = ImuEmulator(cfg.robot_file.imu, cfg.imu.seed, self.plant.base_quat_wxyz.copy())
            # The IMU ran before the run started: its first sample is on the ring at tick 0 (unless the link is cut).
            first = self.imu.sample(0, self.plant.gyro_rad_s, self.plant.accel_m_s2)
            if cfg.imu.sends_at(0.0):
                self.bank.deliver_imu_sample(first.quat_wxyz, first.gyro_rad_s, 0, 0)

    def sample_imu(self, k: int) -> None:
        """A floating robot's IMU at tick k (the plant's sensors of tick k): measure when a sample is due, then hand
        the ring member what arrives before tick k + publish (one chunk)."""
        if self.imu is None:
            return
        if k % self.imu.timing.sample_every_ticks == 0 and k > 0:
            sample = self.imu.sample(k, self.plant.gyro_rad_s, self.plant.accel_m_s2)  # a dropout loses the link only
            if self.cfg.imu.sends_at(k * TICK_S):
                self.imu_in_flight.append(sample)
        chunk_end = k + self.fw.publish_every_ticks
        while self.imu_in_flight and self.imu_in_flight[0].arrival_tick <= chunk_end:
            s = self.imu_in_flight.popleft()
            self.bank.deliver_imu_sample(s.quat_wxyz, s.gyro_rad_s, s.stamp_tick, s.arrival_tick)

    def assemble_published_state(self) -> int:
        """x from the boards' last publications; returns their common tick."""
        ticks = set()
        layout = self.layout
        for b in range(self.fw.n_boards):
            tick, q, v = self.bank.published(b)
            rows = self.fw.joint_index[b]
            self.x_published[[layout.q_column(r) for r in rows]] = q
            self.x_published[[layout.v_column(r) for r in rows]] = v
            ticks.add(tick)
        if self.floating:
            tick, theta, omega = self.bank.published_imu()
            self.x_published[layout.theta] = theta
            self.x_published[layout.omega] = omega
            ticks.add(tick)
        if len(ticks) != 1:
            raise PhysicsError(f"boards published at different ticks {sorted(ticks)}")
        return ticks.pop()

    def control_step(self, k: int) -> None:
        """Controller on the state published at tick k, then linearizer, then laws to boards.

        A rejected linearization is counted by the linearizer and sends no law, as in the
        fleet: the boards' law watchdog decides what happens if laws lapse.
        """
        state_tick = self.assemble_published_state()
        try:
            t_k = state_tick * TICK_S
            try:
                tau_k, A = self.controller.evaluate(t_k, self.x_published)
                tau_dot = torque_rate(self.controller, t_k, self.x_published) if self.linearizer.time_term else None
            except ControllerStepFailed as exc:  # e.g. an MPC solve that failed: no law, as for a bad output
                raise self.linearizer.reject(state_tick, str(exc)) from None
            # What the fleet's controller node refuses to send (there is no wire here), then the linearizer's bound.
            problem = output_problem(self.x_published, tau_k, A, self.linearizer.n_joints, tau_dot, self.layout.n_state)
            if problem is not None:
                raise self.linearizer.reject(state_tick, problem)
            laws = self.linearizer.build(self.x_published, tau_k, A, state_tick, tau_dot)
        except LinearizationRejected as exc:
            self.log_rejection(state_tick, exc)
            return
        self.in_flight.append(LawsInFlight(self._seq, laws))
        self._seq += 1

    def log_rejection(self, state_tick: int, exc: LinearizationRejected) -> None:
        """One line per REJECTION_LOG_EVERY_TICKS of simulated time (a controller gone bad rejects at its full rate),
        each naming how many were not logged since the previous line; the RejectionRecord counts every one."""
        last = self._rejection_logged_tick
        if last is not None and state_tick - last < REJECTION_LOG_EVERY_TICKS:
            self._rejections_not_logged += 1
            return
        note = f" ({self._rejections_not_logged} more rejections not logged)" if self._rejections_not_logged else ""
        self._rejection_logged_tick, self._rejections_not_logged = state_tick, 0
        log.warning("%s%s", exc, note)

    def deliver_laws(self, last_tick: int) -> None:
        """Hand the boards every law whose apply tick is at or before last_tick."""
        while self.in_flight and self.in_flight[0].laws[0].apply_tick <= last_tick:
            seq, laws = self.in_flight.popleft()
            for order in self.arm_policy.orders_for(laws):  # a run ends at a latch: only the first arm comes
                self.bank.request_arm(order.board_id, at_tick=order.at_tick)
            for law in laws:
                self.bank.install_law(law.board_id, law.A_rows, law.b_nm, law.apply_tick, seq, law.state_tick,
                                      law.b_dot_nm_s, law.base_quat, law.b_no_imu_nm)  # fmt: skip

    def run(self, progress=None) -> Trajectory:
        """Run cfg.duration_s; ``progress(done_ticks, total_ticks)`` is called now and then."""
        cfg, fw = self.cfg, self.fw
        n_total = cfg.n_ticks
        publish = fw.publish_every_ticks
        n_log = n_total // publish + 1
        t_s = np.zeros(n_log)
        n = fw.n_joints
        q = np.zeros((n_log, n))
        v = np.zeros((n_log, n))
        tau = np.zeros((n_log, n))
        modes = np.zeros((n_log, fw.n_boards), dtype=np.int8)
        base = _BaseRecorder(self.plant, self.bank, n_log) if self.floating else None
        status = self.bank.mem.status
        aborted, reason, abort_time = False, "", None
        evaluations = 0

        self.loop.run(0, 1)  # tick 0: first publication
        k, i = 0, 0
        while True:
            # Tick k has run, so the plant is at tick k + 1.
            t_s[i] = (k + 1) * TICK_S
            q[i] = self.plant.q_link_rad
            v[i] = self.plant.v_link_rad_s
            tau[i] = self.loop.tau_hold_nm
            modes[i] = status[:, F_MODE]
            if base is not None:
                base.record(i)
            i += 1
            if np.any(status[:, F_MODE] == SAFE):
                aborted, abort_time = True, k * TICK_S
                reason = "board SAFE: " + ", ".join(
                    f"{b}={self.bank.status(b).safe_reason}" for b in range(fw.n_boards) if status[b, F_MODE] == SAFE
                )
                break
            if k % self.controller_period_ticks == 0:
                self.control_step(k)
                evaluations += 1
            if k + publish > n_total:
                break
            self.deliver_laws(k + publish)
            self.sample_imu(k)
            self.pusher.before_chunk(k + 1)
            self.loop.run(k + 1, publish)
            k += publish
            if not (np.all(np.isfinite(self.plant.qpos))):
                aborted, abort_time, reason = True, k * TICK_S, "plant diverged"
                break
            if progress is not None and k % 4000 == 0:
                progress(k, n_total)
        if progress is not None:
            progress(n_total, n_total)
        return Trajectory(
            t_s=t_s[:i],
            q_rad=q[:i],
            v_rad_s=v[:i],
            tau_nm=tau[:i],
            board_mode=modes[:i],
            aborted=aborted,
            abort_reason=reason,
            abort_time_s=abort_time,
            laws_applied=int(sum(self.bank.status(b).laws_applied for b in range(fw.n_boards))),
            controller_evaluations=evaluations,
            rejections=self.linearizer.rejections,
            base=None if base is None else base.log(i),
            counts=self.floating_counts() if self.floating else {},
        )

    def floating_counts(self) -> dict:
        """The IMU member's counters and the boards' evaluations without the IMU (a floating robot's run)."""
        fallbacks = sum(self.bank.status(b).imu_fallback_evaluations for b in range(self.fw.n_boards))
        return {**self.bank.imu_counts(), "imu_fallback_evaluations": int(fallbacks)}


class _BaseRecorder:
    """A floating robot's base, feet and IMU at each 1 kHz log sample."""

    def __init__(self, plant: Plant, bank, n_log: int):
        self.plant, self.bank = plant, bank
        feet = plant.foot_geoms.size
        self.quat, self.omega, self.pos = np.zeros((n_log, 4)), np.zeros((n_log, 3)), np.zeros((n_log, 3))
        self.foot, self.force = np.zeros((n_log, feet, 3)), np.zeros((n_log, feet))
        self.imu_theta = np.zeros((n_log, 3))

    def record(self, i: int) -> None:
        p = self.plant
        self.quat[i], self.omega[i], self.pos[i] = p.base_quat_wxyz, p.base_omega_rad_s, p.base_position_m
        self.foot[i], self.force[i] = p.foot_positions_m(), p.foot_normal_forces_n()
        self.imu_theta[i] = self.bank.mem.imu_pub[:3]

    def log(self, n: int) -> BaseLog:
        return BaseLog(quat_wxyz=self.quat[:n], omega_rad_s=self.omega[:n], position_m=self.pos[:n],
                       foot_m=self.foot[:n], foot_force_n=self.force[:n], imu_theta_rad=self.imu_theta[:n])  # fmt: skip
