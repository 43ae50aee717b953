"""The monitor's CPU per message against the floor: what Zenoh alone costs to receive it.

A child process publishes BoardStates at a steady rate, in bursts of three
as a fleet's boards do. This process receives the same stream twice: once
with a callback that only counts (the floor: Zenoh's receive and one Python
call per sample), once with a recording Monitor. Each figure is this
process's CPU time (Zenoh's threads included) per message received, taken
over the middle of the stream. Their difference is what vhfi's own code
costs per message (docs/monitor.md, "Cost").

`python -m vhfi.nodes.monitor.cost --publish --listen tcp/127.0.0.1:P` is the child;
`monitor_cost_us()` starts one per measurement.
"""

from __future__ import annotations

import argparse
import pathlib
import subprocess
import sys
import tempfile
import time

import zenoh

from vhfi.nodes.transport.config import make_config

KEY = "vhfi/bolt/board/0/state"
BURST = 3  # samples per wake-up of the publisher: the three boards' states of one 1 kHz period


def publish(listen: str, rate_hz: float, duration_s: float) -> None:
    from vhfi.schema.codec import encode
    from vhfi.schema.golden import canonical_examples

    payload = encode(canonical_examples()["board_state"])
    with zenoh.open(make_config("peer", listen=[listen])) as session:
        pub = session.declare_publisher(KEY)
        print("ready", flush=True)
        sys.stdin.readline()  # the parent's go
        period_s, start, sent = BURST / rate_hz, time.perf_counter(), 0
        while time.perf_counter() - start < duration_s:
            for _ in range(BURST):
                pub.put(payload)
            sent += BURST
            # Sleep, not spin: a spinning publisher would take the core this process is measured on.
            time.sleep(max(0.0, start + sent / rate_hz - time.perf_counter()))
        print(sent, flush=True)


def monitor_cost_us(rate_hz: float = 2000.0, duration_s: float = 3.0, port: int = 7493) -> dict:
    """CPU per message of the floor and of a recording monitor, at rate_hz, measured one after the other."""
    floor = _received_cpu_us(rate_hz, duration_s, port, record=None)
    with tempfile.TemporaryDirectory() as tmp:
        monitor = _received_cpu_us(rate_hz, duration_s, port, record=pathlib.Path(tmp) / "cost.mcap")
    return {"rate_hz": rate_hz, "floor": floor, "monitor": monitor,
            "own_us_per_message": monitor["us_per_message"] - floor["us_per_message"]}  # fmt: skip


def _received_cpu_us(rate_hz: float, duration_s: float, port: int, record: pathlib.Path | None) -> dict:
    from vhfi.nodes.monitor.monitor import Monitor
    from vhfi.nodes.monitor.readonly import ReadOnlySession

    endpoint = f"tcp/127.0.0.1:{port}"
    child = subprocess.Popen([sys.executable, "-m", "vhfi.nodes.monitor.cost", "--publish", "--listen",
                              endpoint, "--rate", str(rate_hz), "--duration", str(duration_s)],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("the receive-cost publisher did not start; run it by hand to see why")
        # A client, as the monitor is, in both measurements.
        with zenoh.open(make_config("client", connect=[endpoint])) as session:
            if record is None:
                counted = [0]
                session.declare_subscriber(KEY, lambda _sample: counted.__setitem__(0, counted[0] + 1))
                received, wait = (lambda: counted[0]), time.sleep
            else:
                monitor = Monitor(ReadOnlySession(session), robot="bolt", record=str(record), dashboard=False)
                received, wait = (lambda: monitor.view.messages), monitor.pump
            wait(0.5)  # routes settle
            child.stdin.write("go\n")
            child.stdin.flush()
            wait(0.25 * duration_s)
            cpu0, wall0, n0 = time.process_time(), time.perf_counter(), received()
            wait(0.5 * duration_s)
            cpu1, wall1, n1 = time.process_time(), time.perf_counter(), received()
            wait(0.3 * duration_s)
            sent = int(child.stdout.readline() or 0)
            if record is not None:
                missing = monitor.close()["recording"]["missing_total"]
        n, wall = n1 - n0, wall1 - wall0
        return {"us_per_message": 1e6 * (cpu1 - cpu0) / n if n else None, "messages_per_s": n / wall,
                "cpu_pct": 100.0 * (cpu1 - cpu0) / wall, "sent": sent, "received": received(),
                **({"missing": missing} if record is not None else {})}  # fmt: skip
    finally:
        if child.poll() is None:
            child.kill()
        child.wait(timeout=10)


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--publish", action="store_true", required=True)
    parser.add_argument("--listen", required=True)
    parser.add_argument("--rate", type=float, default=2000.0)
    parser.add_argument("--duration", type=float, default=3.0)
    args = parser.parse_args()
    publish(args.listen, args.rate, args.duration)
