"""A stand-in fleet node for the supervisor tests: ready, crash, never-ready or ignore-term."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time

from vhfi.nodes.fleet.ready import signal_ready

MODES = ("ready", "crash", "never-ready", "ignore-term")


def trace(event: str, detail: str = "") -> None:
    """One line per event in <run_dir>/trace.log; O_APPEND keeps concurrent writers' lines whole."""
    line = f"{event} {os.environ['VHFI_NODE_ID']} {os.getpid()} {time.monotonic():.6f} {detail}\n"
    fd = os.open(os.path.join(os.environ["VHFI_RUN_DIR"], "trace.log"), os.O_WRONLY | os.O_APPEND | os.O_CREAT)
    try:
        os.write(fd, line.encode())
    finally:
        os.close(fd)


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("mode", choices=MODES)
    p.add_argument("--ready-after", type=float, default=0.0, help="[s] before the ready file")
    p.add_argument("--crash-after", type=float, default=0.2, help="[s] after ready, in crash mode")
    p.add_argument("--code", type=int, default=3, help="exit code in crash mode")
    p.add_argument("--grandchild", action="store_true", help="spawn a child that sleeps, in our group")
    a = p.parse_args()

    def on_term(signum: int, _frame: object) -> None:
        if a.mode == "ignore-term":
            trace("term-ignored")
            return
        trace("term")
        sys.exit(0)

    signal.signal(signal.SIGTERM, on_term)
    trace("start")
    print(f"fake node {os.environ['VHFI_NODE_ID']} mode {a.mode}")
    if a.grandchild:
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
        trace("grandchild", str(child.pid))
    if a.mode != "never-ready":
        time.sleep(a.ready_after)
        trace("ready")
        signal_ready()
    if a.mode == "crash":
        time.sleep(a.crash_after)
        trace("crash", str(a.code))
        print(f"crashing with exit code {a.code}", file=sys.stderr)
        return a.code
    while True:
        time.sleep(1.0)


if __name__ == "__main__":
    sys.exit(main())
