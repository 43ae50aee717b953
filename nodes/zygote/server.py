"""The zygote: `python -m vhfi.nodes.zygote.server --run-dir D --kinds board,plant,...`.

A node started by exec pays for its interpreter, numpy, numba, MuJoCo and Pinocchio and for loading its
compiled loops from the disk cache: about 2 s of CPU each on the 2-core development VM, six processes at
once. The zygote pays that once, then forks every node from its warm image (copy-on-write), so a node is
ready in the time it takes to open its Zenoh session.

The protocol, one JSON object per line. The launcher writes on our stdin: first {"run": table,
"duration_s": s}, the fleet's [run] to warm up with; then {"node": id, "argv": [...], "env": {...},
"log": path, "id": n} per node to fork. We write on our stdout: {"compiling": [functions]} when the warm-up
will compile rather than load, {"ready": warm_s, "failed": {kind: error}, "threads": n} once,
{"id": n, "node": id, "pid": pid} or {"id": n, "node": id, "error": text} per request (n: the
request's "id"), and {"exit": pid, "returncode": rc}
(Popen's convention: -N for signal N) whenever a child ends. At EOF on stdin (the launcher is done, or
gone) the zygote SIGKILLs whatever children are left, reaps them and exits.

The zygote stays single-threaded, so that fork is safe: it never opens a Zenoh session, never runs a torch
op, and each child gets its own session (setsid), dies with the zygote (PR_SET_PDEATHSIG), as the zygote
dies with the launcher.
"""

from __future__ import annotations

import argparse
import atexit
import logging
import os
import select
import signal
import sys
import threading
import time
import traceback

from vhfi.nodes.fleet.procs import set_death_signal
from vhfi.nodes.zygote.jsonlines import JsonLines, line_of

READ_CHUNK = 65536
CHILD_SETUP_TIMEOUT_S = 5.0  # a forked child takes microseconds to lead its own session
_REPLIES = sys.stdout.buffer  # main() gives the replies a descriptor of their own


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="vhfi's fork server for one fleet's nodes")
    parser.add_argument("--run-dir", required=True, help="the fleet's run folder (named here for `ps` and leftovers checks)")
    parser.add_argument("--kinds", default="", help="comma-separated node kinds to warm up")
    args = parser.parse_args(argv)
    # Replies get stdout's pipe to themselves; whatever a library prints goes to stderr instead.
    global _REPLIES
    _REPLIES = os.fdopen(os.dup(sys.stdout.fileno()), "wb", buffering=0)
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    inbox = _Lines(sys.stdin.fileno())
    t0 = time.perf_counter()
    kinds = [k for k in args.kinds.split(",") if k]
    failed = _import_kinds(kinds)
    first = inbox.next_message(block=True)
    if first is None:
        return 0  # the launcher left before it said what to run
    failed.update(_warm_up(kinds, first))
    threads = _thread_count()
    _say({"ready": round(time.perf_counter() - t0, 3), "failed": failed, "threads": threads})
    if threads != 1:
        return _serve_nothing(inbox)  # the client execs every node then
    return _serve(inbox)


def _thread_count() -> int:
    """This process's threads, native ones (a BLAS pool, a runtime) included: forking is safe only at 1."""
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return threading.active_count()


def _serve_nothing(inbox: "_Lines") -> int:
    """Answer every request with an error until EOF."""
    while inbox.fill():
        while (request := inbox.next_message(block=False)) is not None:
            _say({"id": request.get("id"), "node": request.get("node"),
                  "error": "the zygote is not single-threaded; fork is unsafe"})
    return 0


def _import_kinds(kinds: list[str]) -> dict:
    """Import the node modules (most of the warm-up) and say what will compile rather than load."""
    try:
        from vhfi.nodes.zygote.warmup import compiling, import_kind
    except Exception as exc:  # noqa: BLE001 - the nodes then load on their own, and report any real error
        return {"all": repr(exc)}
    failed = _for_each_kind(kinds, import_kind)
    if compiling():
        _say({"compiling": compiling()})
    return failed


def _warm_up(kinds: list[str], first: dict) -> dict:
    try:
        from vhfi.nodes.context import run_config_from_table
        from vhfi.nodes.zygote.warmup import warm

        cfg = run_config_from_table(first["run"], float(first["duration_s"]))
    except Exception as exc:  # noqa: BLE001 - as above
        return {"all": repr(exc)}
    return _for_each_kind(kinds, lambda kind: warm(kind, cfg))


def _for_each_kind(kinds: list[str], step) -> dict:
    """step(kind) for each kind; {kind: error} of those that failed (a cold node later, never a wrong one)."""
    failed = {}
    for kind in kinds:
        try:
            step(kind)
        except Exception as exc:  # noqa: BLE001 - reported in the ready message; the node loads on its own
            failed[kind] = repr(exc)
    return failed


def _serve(inbox: "_Lines") -> int:
    children: set[int] = set()
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # the wake-up fd does the work
    signal.set_wakeup_fd(wake_w)
    private_fds = (inbox.fd, _REPLIES.fileno(), wake_r, wake_w)
    try:
        while True:
            _reap(children)
            readable, _, _ = select.select([inbox.fd, wake_r], [], [], 1.0)
            if wake_r in readable:
                _drain(wake_r)
            if inbox.fd not in readable:
                continue
            if not inbox.fill():
                return 0  # EOF: the launcher is done
            while (request := inbox.next_message(block=False)) is not None:
                _fork(request, children, private_fds)
    finally:
        for pid in children:
            _kill(pid)
        for pid in list(children):
            _wait(pid)


def _fork(request: dict, children: set[int], private_fds: tuple[int, ...]) -> None:
    """Fork the node of request; answer with its pid once it leads its own session, or with an error. A
    failed fork (EAGAIN, ENOMEM) fails this request only: the client then starts the node by exec."""
    reply = {"id": request.get("id"), "node": request.get("node")}
    try:
        log_fd = os.open(request["log"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    except (KeyError, OSError) as exc:
        _say({**reply, "error": f"cannot open the node's log: {exc}"})
        return
    try:
        sync_r, sync_w = os.pipe()
    except OSError as exc:
        os.close(log_fd)
        _say({**reply, "error": f"cannot make the start-up pipe: {exc}"})
        return
    sys.stdout.flush()
    sys.stderr.flush()
    zygote_pid = os.getpid()
    try:
        pid = os.fork()
    except OSError as exc:
        for fd in (log_fd, sync_r, sync_w):
            os.close(fd)
        _say({**reply, "error": f"fork failed: {exc}"})
        return
    if pid == 0:
        os.close(sync_r)
        _child(request, log_fd, sync_w, private_fds, zygote_pid)  # never returns
    os.close(log_fd)
    os.close(sync_w)
    children.add(pid)
    # The pid is said only once the child leads its own group, so that a signal to the group reaches it.
    readable, _, _ = select.select([sync_r], [], [], CHILD_SETUP_TIMEOUT_S)
    os.close(sync_r)
    if not readable:
        _kill(pid)
        _say({**reply, "error": f"the forked child did not start within {CHILD_SETUP_TIMEOUT_S} s"})
        return
    _say({**reply, "pid": pid})


def _child(request: dict, log_fd: int, sync_w: int, private_fds: tuple[int, ...], zygote_pid: int) -> None:
    rc = 1
    try:
        os.setsid()
        set_death_signal(zygote_pid)
        os.write(sync_w, b"1")
        os.close(sync_w)
        atexit._clear()  # the zygote's exit functions are not the node's
        signal.set_wakeup_fd(-1)
        for sig in (signal.SIGCHLD, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a fresh interpreter
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        os.dup2(log_fd, 1)
        os.dup2(log_fd, 2)
        for fd in (devnull, log_fd, *private_fds):
            if fd > 2:
                os.close(fd)
        os.environ.clear()
        os.environ.update(request["env"])
        sys.argv = ["vhfi.nodes.node_main", *request["argv"]]
        from vhfi.nodes import node_main

        rc = node_main.main(request["argv"])
    except SystemExit as exc:
        rc = _exit_code(exc)
    except KeyboardInterrupt:
        traceback.print_exc()
        rc = -signal.SIGINT
    except BaseException:  # noqa: BLE001 - as an exec'd interpreter would: the traceback, exit code 1
        traceback.print_exc()
        rc = 1
    finally:
        # As an interpreter's exit: wait for the non-daemon threads, run the node's exit functions, flush;
        # never the zygote's own cleanup (its finally blocks).
        try:
            for thread in threading.enumerate():
                if thread is not threading.main_thread() and not thread.daemon:
                    thread.join()
            atexit._run_exitfuncs()
            logging.shutdown()
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            if rc == -signal.SIGINT:  # as CPython does after an uncaught KeyboardInterrupt
                signal.signal(signal.SIGINT, signal.SIG_DFL)
                os.kill(os.getpid(), signal.SIGINT)
            os._exit(rc & 0xFF if isinstance(rc, int) else 1)


def _exit_code(exc: SystemExit) -> int:
    """An interpreter's exit status for SystemExit: its int, 0 for None, else 1 with the message printed."""
    if exc.code is None:
        return 0
    if isinstance(exc.code, int):
        return exc.code
    print(exc.code, file=sys.stderr)
    return 1


def _reap(children: set[int]) -> None:
    for pid in list(children):
        try:
            done, status = os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            children.discard(pid)
            continue
        if done:
            children.discard(pid)
            _say({"exit": pid, "returncode": _returncode(status)})


def _returncode(status: int) -> int:
    return -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)


def _kill(pid: int) -> None:
    try:
        os.killpg(pid, signal.SIGKILL)  # the node leads its own group; its children go too
    except (ProcessLookupError, PermissionError):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _wait(pid: int) -> None:
    try:
        os.waitpid(pid, 0)
    except ChildProcessError:
        pass


def _drain(fd: int) -> None:
    try:
        while os.read(fd, READ_CHUNK):
            pass
    except BlockingIOError:
        pass


def _say(message: dict) -> None:
    try:
        _REPLIES.write(line_of(message))
        _REPLIES.flush()
    except BrokenPipeError:
        pass  # the launcher is gone; EOF on stdin follows


class _Lines:
    """The launcher's requests, from a file descriptor."""

    def __init__(self, fd: int):
        self.fd = fd
        self._lines = JsonLines()
        self._ready: list[dict] = []

    def fill(self) -> bool:
        """Read what is there; False at EOF. A line that is not a JSON object is answered and skipped."""
        chunk = os.read(self.fd, READ_CHUNK)
        for message in self._lines.feed(chunk):
            if isinstance(message, dict):
                self._ready.append(message)
            else:
                _say({"error": f"not a JSON object: {message!r}"})
        return bool(chunk)

    def next_message(self, block: bool) -> dict | None:
        """The next message; None when none is complete (block: at EOF)."""
        while not self._ready:
            if not block or not self.fill():
                return None
        return self._ready.pop(0)


if __name__ == "__main__":
    code = main()
    _REPLIES.flush()
    # Every child is reaped and every reply written: skip the interpreter's teardown of numba, MuJoCo and
    # Pinocchio (0.4 s that the launcher would wait for at the end of every run).
    os._exit(code)
