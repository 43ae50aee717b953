"""Process-level helpers: die-with-parent spawning, /proc identity checks, group signals.

Limitation: PR_SET_PDEATHSIG covers a node's own process only, and it fires
when the *thread* that spawned the node exits, so spawn from the launcher's
main thread. A node's own children (grandchildren of the launcher) are not
covered by it; they share the node's process group, and the supervisor kills
that whole group on stop and whenever the node itself exits. If the launcher
is SIGKILLed, a grandchild outlives its dead node unless the node arranged its
own death signal for it. A node forked by the zygote (nodes/zygote/) has its death signal tied to the
zygote, whose own is tied to the launcher: the chain ends the same way.
"""

from __future__ import annotations

import ctypes
import os
import pathlib
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>

_libc: ctypes.CDLL | None = None
if sys.platform.startswith("linux"):
    # Loaded here, in the parent: a preexec_fn must not import or allocate much after fork.
    _libc = ctypes.CDLL(None, use_errno=True)


def pdeathsig_supported() -> bool:
    return _libc is not None


def set_death_signal(parent_pid: int) -> None:
    """This process receives SIGKILL when parent_pid (its parent) dies; it exits at once if that already
    happened (between fork and here, when the death signal would never come)."""
    if _libc is not None:
        _libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent_pid:
        os._exit(70)


def make_preexec(launcher_pid: int) -> Callable[[], None]:
    """A preexec_fn that makes the child receive SIGKILL when the launcher dies."""

    def preexec() -> None:
        set_death_signal(launcher_pid)

    return preexec


def popen_node(cmd: list[str], env: Mapping[str, str], log_path: pathlib.Path, launcher_pid: int) -> subprocess.Popen:
    """Exec a node: its own session (a terminal's Ctrl-C reaches only the launcher), its log on stdout and
    stderr, SIGKILL when the launcher dies. Raises OSError or SubprocessError when it cannot start."""
    with open(log_path, "ab", buffering=0) as logf:
        return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=logf, stderr=subprocess.STDOUT, env=dict(env),
                                close_fds=True, start_new_session=True, preexec_fn=make_preexec(launcher_pid))  # fmt: skip


def proc_stat(pid: int) -> tuple[str, int, int, int] | None:
    """(state letter, ppid, pgid, start time [clock ticks since boot]) from /proc/<pid>/stat, or None."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            raw = f.read().decode("ascii", "replace")
    except OSError:
        return None
    # The command name may hold spaces and parentheses; the fields after the last ')' are fixed.
    rest = raw[raw.rfind(")") + 2:].split()
    try:
        return rest[0], int(rest[1]), int(rest[2]), int(rest[19])
    except (IndexError, ValueError):
        return None


def start_ticks(pid: int) -> int | None:
    st = proc_stat(pid)
    return None if st is None else st[3]


def pid_alive(pid: int | None, expected_start_ticks: int | None = None) -> bool:
    """True when pid runs (not a zombie) and, if given, is the same process that started at those ticks."""
    if pid is None or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # exists, owned by someone else
    st = proc_stat(pid)
    if st is None:
        return not sys.platform.startswith("linux")  # no /proc elsewhere: trust kill(0)
    if st[0] in ("Z", "X"):
        return False
    return expected_start_ticks is None or st[3] == expected_start_ticks


def group_members(pgids: set[int]) -> list[int]:
    """Live (non-zombie) processes whose process group is one of pgids, from a /proc scan."""
    found = []
    try:
        entries = os.listdir("/proc")
    except OSError:
        return found
    for entry in entries:
        if entry.isdigit():
            st = proc_stat(int(entry))
            if st is not None and st[2] in pgids and st[0] not in ("Z", "X"):
                found.append(int(entry))
    return found


def wait_groups_gone(pgids: set[int], timeout_s: float) -> list[int]:
    """Wait until SIGKILLed group members have really died; returns any still alive at the timeout."""
    deadline = time.monotonic() + timeout_s
    left = group_members(pgids)
    while left and time.monotonic() < deadline:
        time.sleep(0.005)
        left = group_members(pgids)
    return left


def signal_group(pgid: int, sig: int) -> bool:
    """Send sig to a process group; False when the group no longer exists."""
    if pgid <= 1 or pgid == os.getpgrp():  # never the launcher's own group (killpg(0) means ours)
        return False
    try:
        os.killpg(pgid, sig)
    except ProcessLookupError:
        return False
    except PermissionError:
        return False
    return True


def exit_reason(returncode: int) -> tuple[int | None, str | None, str]:
    """(exit code, signal name, human reason) from a Popen returncode."""
    if returncode < 0:
        name = signal_name(-returncode)
        return None, name, f"killed by signal {name}"
    return returncode, None, f"exit code {returncode}"


def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"
