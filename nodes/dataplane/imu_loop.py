"""A floating robot's IMU member across processes: its 40 kHz loop, compiled, the ring's last member.

Per tick k, as the in-process executor orders the same steps (dynamics/inprocess/executor.py, sample_imu):

    wait PLANT_TICK >= k and the predecessor's (the last board's) DONE >= k-H;
    at k = 0: the sample measured at the reset (imu_raw row 0), taken at once;
    at the first tick of each 1 ms chunk (k - 1 a multiple of P): when a sample is due at k - 1 (the chunk
        before's last tick, where the in-process executor samples between its chunks), measure it from
        what the plant's step k - 1 left in imu_raw[k % 2] (the filter runs here, compiled: dynamics/imu.py,
        imu_measure) and put it in flight unless a dropout cuts the link; then stage every sample that arrives
        by the chunk's end (stage_imu_sample), for imu_tick to take at its arrival tick;
    imu_tick on the ring links; DONE_{M-1} = k; every P ticks leave θ, ω for the communication thread.

The member needs no law and no arm command, so lockstep and realtime run the same loop: the plant paces it.
"""

from __future__ import annotations

import pathlib
from typing import NamedTuple

import numba
import numpy as np

from vhfi.boards.config import TICK_S
from vhfi.boards.jit_cache import BOARDS_FOLDER, flush_stale_caches
from vhfi.boards.stage import stage_imu_sample
from vhfi.boards.state import FI_PUB_TICK, IMU_SAMPLE, P_HOP, P_N_MEMBERS, P_PUBLISH
from vhfi.boards.tick import imu_tick
from vhfi.dynamics.imu import ImuEmulator, imu_measure
from vhfi.dynamics.plant import DYNAMICS_FOLDER

from vhfi.nodes.dataplane.atomics import WAIT_OK, publish
from vhfi.nodes.dataplane.loops import LAW_WAIT_SLEEPS, RUN_HALTED, wait_for_tick
from vhfi.nodes.dataplane.layout import DONE0
from vhfi.nodes.dataplane.mailbox import put_sample

# The loop's schedule, by index of ImuLoopMemory.ints.
I_SAMPLE_EVERY, I_LATENCY, I_HEAD, I_TAIL = range(4)
RUN_NOISE_EXHAUSTED = 4  # more samples than the run's noise table holds (a run longer than it was sized for)


class ImuLoopMemory(NamedTuple):
    """The IMU member's emulator and its samples in flight, as the compiled loop takes them."""

    filter: object  # dynamics/imu.py ImuFilter
    noise: np.ndarray  # (N, 6) the run's standard normals, one row per sample, in order
    ints: np.ndarray  # int64, by the I_* indices: sample period and latency [ticks], the queue's head and tail
    dropout_s: np.ndarray  # (2,) start and length of the window whose samples do not reach the ring (0: none)
    flight: np.ndarray  # (S, IMU_SAMPLE) samples measured, not yet staged: S more than latency / sample period
    flight_ticks: np.ndarray  # int64 (S, 2): stamp, arrival
    sample: np.ndarray  # (IMU_SAMPLE,) scratch

    @classmethod
    def of_run(cls, cfg, quat0_wxyz: np.ndarray) -> "ImuLoopMemory":
        """The emulator of cfg's robot and [run.imu], its filter started at quat0_wxyz, with a noise table for
        every sample up to the run's last tick."""
        emulator = ImuEmulator(cfg.robot_file.imu, cfg.imu.seed, quat0_wxyz)
        timing = emulator.timing
        ints = np.zeros(4, dtype=np.int64)
        ints[I_SAMPLE_EVERY], ints[I_LATENCY] = timing.sample_every_ticks, timing.latency_ticks
        n_samples = max(cfg.last_tick, 0) // timing.sample_every_ticks + 2
        # Samples in flight at once: one per sample period of latency, the newest one, and one staged late.
        slots = timing.latency_ticks // timing.sample_every_ticks + 3
        return cls(filter=emulator.filter, noise=emulator.noise(n_samples), ints=ints,
                   dropout_s=np.array([cfg.imu.dropout_start_s, cfg.imu.dropout_s], dtype=float),
                   flight=np.zeros((slots, IMU_SAMPLE)), flight_ticks=np.zeros((slots, 2), dtype=np.int64),
                   sample=np.zeros(IMU_SAMPLE))  # fmt: skip

    def start_at(self, quat0_wxyz: np.ndarray) -> None:
        """Start the filter at the true attitude of the reset (the plant's base0_quat_wxyz), before the first tick."""
        self.filter.estimate[:] = quat0_wxyz
        self.filter.published[:] = quat0_wxyz


@numba.njit(cache=True, nogil=True)
def _sends_at(dropout_s, t_s) -> bool:
    """ImuRunParams.sends_at, compiled: the sample measured at t_s reaches the ring unless a dropout cuts it."""
    return not (dropout_s[1] > 0 and dropout_s[0] <= t_s < dropout_s[0] + dropout_s[1])


@numba.njit(cache=True, nogil=True)
def _measure(imu, raw) -> bool:
    """One sample from the IMU site's readings raw (gyroscope, accelerometer) into imu.sample; False when the
    noise table is used up."""
    n = imu.filter.count[0]
    if n >= imu.noise.shape[0]:
        return False
    imu_measure(imu.filter, imu.noise[n], raw[0:3], raw[3:6], imu.sample)
    return True


@numba.njit(cache=True, nogil=True)
def _samples_at(k, fw, imu, raw, publish_every) -> bool:
    """Tick k's measuring and staging (the module's docstring); False when the noise table is used up."""
    ints = imu.ints
    if k == 0:
        # The IMU ran before the run: the reset's sample is on the ring at tick 0 (unless the link is cut).
        if not _measure(imu, raw[0]):
            return False
        if _sends_at(imu.dropout_s, 0.0):
            stage_imu_sample(fw, imu.sample, 0, 0)
        return True
    if (k - 1) % publish_every != 0:
        return True
    stamp = k - 1  # the last tick of the chunk before: where the in-process executor samples
    slots = imu.flight.shape[0]
    if stamp > 0 and stamp % ints[I_SAMPLE_EVERY] == 0:
        if not _measure(imu, raw[k % 2]):
            return False
        if _sends_at(imu.dropout_s, stamp * TICK_S):
            slot = ints[I_TAIL] % slots
            for c in range(IMU_SAMPLE):
                imu.flight[slot, c] = imu.sample[c]
            imu.flight_ticks[slot, 0] = stamp
            imu.flight_ticks[slot, 1] = stamp + ints[I_LATENCY]
            ints[I_TAIL] += 1
    while ints[I_HEAD] < ints[I_TAIL]:
        slot = ints[I_HEAD] % slots
        if imu.flight_ticks[slot, 1] > stamp + publish_every:  # arrives in a later chunk
            break
        stage_imu_sample(fw, imu.flight[slot], imu.flight_ticks[slot, 0], imu.flight_ticks[slot, 1])
        ints[I_HEAD] += 1
    return True


@numba.njit(nogil=True, cache=True)
def imu_run(k_last, realtime, state, plant, fw, inl, outl, mb, imu):
    """The IMU member's ticks from state[0].k through k_last (a loops.RUN_STATE record, of which only k is used).

    ``plant`` is the PlantShm, ``fw`` the FirmwareMemory, ``inl``/``outl`` the RingLinks from the last board and
    to board 0, ``imu`` the ImuLoopMemory, ``mb`` the MailboxMemory its 1 kHz publications go through: a sample
    whose six floats are θ (3) then ω (3), and whose law_seq slot is the stamp of the IMU sample they came from.
    """
    run = state[0]
    ctr, sleepers = plant.ctr, plant.sleepers
    ip = fw.int_params
    n_members = ip[P_N_MEMBERS]
    me = n_members - 1
    pred = me - 1
    hop = ip[P_HOP]
    publish_every = ip[P_PUBLISH]
    timespec = np.zeros(2, dtype=np.int64)
    k = run.k
    while k <= k_last:
        status = wait_for_tick(k, mb.ctr, pred, n_members, hop, ctr, sleepers, timespec)
        if status != WAIT_OK:
            run.k = k
            return status
        if not _samples_at(k, fw, imu, plant.imu_raw, publish_every):
            run.k = k
            return RUN_NOISE_EXHAUSTED
        imu_tick(k, fw, inl, outl)
        publish(ctr, sleepers, DONE0 + me, k)
        if k % publish_every == 0:
            # The mailbox's sample: tick, mode and reason unused (0), the stamp of the sample θ, ω came from.
            status = put_sample(mb, realtime, fw.imu_status[FI_PUB_TICK], 0, 0, fw.known_tick[me, me],
                                fw.imu_pub[0:4], fw.imu_pub[4:6], timespec, LAW_WAIT_SLEEPS)  # fmt: skip
            if status != WAIT_OK:
                run.k = k + 1
                return RUN_HALTED
        k += 1
    run.k = k
    return WAIT_OK


flush_stale_caches(globals(), (BOARDS_FOLDER, DYNAMICS_FOLDER, pathlib.Path(__file__).resolve().parent))
