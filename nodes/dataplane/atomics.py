"""Acquire/release int64 loads and stores, and polite waiting, for compiled loops.

Two processes share plain memory; the counters that say "tick k is written"
must be ordered with the data they guard. These intrinsics emit LLVM atomic
loads (acquire), stores and adds (sequentially consistent) on one int64
array element.
"""

from __future__ import annotations

import pathlib

import numba
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from vhfi.boards.jit_cache import flush_stale_caches


def _int64_array(arr) -> bool:
    return isinstance(arr, types.Array) and arr.dtype == types.int64


def _element_pointer(context, builder, signature, args):
    """Pointer to arr[idx] for an intrinsic whose first two arguments are (arr, idx)."""
    aryty = signature.args[0]
    ary = context.make_array(aryty)(context, builder, args[0])
    return cgutils.get_item_pointer(context, builder, aryty, ary, [args[1]])


@intrinsic
def load_acquire(typingctx, arr, idx):
    """arr[idx] with acquire ordering (int64 arrays)."""
    if not _int64_array(arr):
        return None

    def codegen(context, builder, signature, args):
        return builder.load_atomic(_element_pointer(context, builder, signature, args), "acquire", 8)

    return types.int64(arr, idx), codegen


@intrinsic
def store_seq_cst(typingctx, arr, idx, value):
    """arr[idx] = value, sequentially consistent (int64 arrays).

    Not merely release: the futex hand-off below needs the store of the
    counter and the load of the sleeper count to be ordered.
    """
    if not _int64_array(arr):
        return None

    def codegen(context, builder, signature, args):
        val = context.cast(builder, args[2], signature.args[2], types.int64)
        builder.store_atomic(val, _element_pointer(context, builder, signature, args), "seq_cst", 8)
        return context.get_dummy_value()

    return types.void(arr, idx, value), codegen


@intrinsic
def fetch_add(typingctx, arr, idx, value):
    """Atomically arr[idx] += value; returns the old value (int64 arrays, seq_cst)."""
    if not _int64_array(arr):
        return None

    def codegen(context, builder, signature, args):
        val = context.cast(builder, args[2], signature.args[2], types.int64)
        return builder.atomic_rmw("add", _element_pointer(context, builder, signature, args), val, "seq_cst")

    return types.int64(arr, idx, value), codegen


@numba.njit(nogil=True, cache=True)
def atomic_load(arr, idx):
    """load_acquire, callable from Python (intrinsics are not)."""
    return load_acquire(arr, idx)


@numba.njit(nogil=True, cache=True)
def atomic_store(arr, idx, value):
    """store_seq_cst, callable from Python."""
    store_seq_cst(arr, idx, value)


import platform

from llvmlite import ir


# libc's calls are declared by symbol name, resolved when the code is linked into the process, so that no
# ctypes address is baked into the compiled loops and numba can cache them (cache=True) across processes.
@intrinsic
def sched_yield(typingctx):
    """sched_yield(2)."""

    def codegen(context, builder, signature, args):
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.IntType(32), []), "sched_yield")
        builder.call(fn, [])
        return context.get_dummy_value()

    return types.void(), codegen


@intrinsic
def _syscall(typingctx, number, a1, a2, a3, a4, a5, a6):
    """syscall(2) with six integer arguments; returns its long result."""

    def codegen(context, builder, signature, args):
        i64 = ir.IntType(64)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(i64, [i64] * 7, var_arg=True), "syscall")
        values = [context.cast(builder, v, t, types.int64) for v, t in zip(args, signature.args)]
        return builder.call(fn, values)

    return types.int64(number, a1, a2, a3, a4, a5, a6), codegen


@intrinsic
def clock_gettime(typingctx, clock_id, timespec_addr):
    """clock_gettime(2) into the struct timespec at timespec_addr; returns its int result."""

    def codegen(context, builder, signature, args):
        i32, i64 = ir.IntType(32), ir.IntType(64)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(i32, [i32, i64]), "clock_gettime")
        clock = context.cast(builder, args[0], signature.args[0], types.int32)
        addr = context.cast(builder, args[1], signature.args[1], types.int64)
        return context.cast(builder, builder.call(fn, [clock, addr]), types.int32, types.int64)

    return types.int64(clock_id, timespec_addr), codegen


# futex(2) on the shared counters: a waiter sleeps in the kernel until the
# writer's wake, so a 2-core machine is never eaten by spinning processes.
SYS_FUTEX = {"x86_64": 202, "aarch64": 98}.get(platform.machine(), 202)
FUTEX_WAIT, FUTEX_WAKE = 0, 1  # shared (not PRIVATE): the memory is mapped by several processes

SPIN_CHECKS = 64  # a µs of checks first
YIELD_CHECKS = 1000  # then tens of µs of yielding: most hand-offs end here
FUTEX_TIMEOUT_NS = 1_000_000  # wake up once a millisecond regardless, to look at the stop flag


WAIT_OK, WAIT_STOP, WAIT_TIMEOUT = 0, 1, 2


@numba.njit(nogil=True, cache=True)
def publish(arr, sleepers, idx, value):
    """arr[idx] = value, then wake its sleepers, if any (a syscall only when needed)."""
    store_seq_cst(arr, idx, value)
    if load_acquire(sleepers, idx) > 0:
        _syscall(SYS_FUTEX, arr.ctypes.data + 8 * idx, FUTEX_WAKE, 0x7FFFFFFF, 0, 0, 0)


@numba.njit(nogil=True, cache=True)
def wait_at_least(arr, sleepers, idx, target, stop, stop_idx, max_sleeps, timespec):
    """Block until arr[idx] >= target. Returns WAIT_OK, WAIT_STOP or WAIT_TIMEOUT.

    Three stages, so a 2-core machine running more processes than cores is
    never eaten by spinning: SPIN_CHECKS plain checks, then YIELD_CHECKS
    sched_yield calls (a hand-off between running processes takes a few µs),
    then futex sleeps of at most 1 ms each on the counter's low 32 bits, at
    most max_sleeps of them, so the caller can check whether its peer is still
    alive. ``timespec`` is an int64[2] scratch array.
    """
    return _wait(arr, sleepers, idx, target, stop, stop_idx, max_sleeps, timespec, YIELD_CHECKS)


@numba.njit(nogil=True, cache=True)
def sleep_until_at_least(arr, sleepers, idx, target, stop, stop_idx, max_sleeps, timespec):
    """wait_at_least without the yielding stage: for waits that are usually long
    (a thread between two samples), where yielding would only take CPU from the
    40 kHz loops."""
    return _wait(arr, sleepers, idx, target, stop, stop_idx, max_sleeps, timespec, 0)


@numba.njit(nogil=True, cache=True)
def _wait(arr, sleepers, idx, target, stop, stop_idx, max_sleeps, timespec, yield_checks):
    """The stages shared by both waits; yield_checks may be 0."""
    n = 0
    sleeps = 0
    addr = arr.ctypes.data + 8 * idx
    while True:
        value = load_acquire(arr, idx)
        if value >= target:
            return WAIT_OK
        if load_acquire(stop, stop_idx) != 0:
            return WAIT_STOP
        n += 1
        if n < SPIN_CHECKS:
            continue
        if n < SPIN_CHECKS + yield_checks:
            sched_yield()
            continue
        fetch_add(sleepers, idx, 1)
        value = load_acquire(arr, idx)
        if value < target:
            timespec[0] = 0
            timespec[1] = FUTEX_TIMEOUT_NS
            # Returns at once if the counter moved since `value` was read: no lost wake-up.
            _syscall(SYS_FUTEX, addr, FUTEX_WAIT, value & 0xFFFFFFFF, timespec.ctypes.data, 0, 0)
        fetch_add(sleepers, idx, -1)
        sleeps += 1
        if sleeps >= max_sleeps:
            return WAIT_TIMEOUT


flush_stale_caches(globals(), (pathlib.Path(__file__).resolve().parent,))
