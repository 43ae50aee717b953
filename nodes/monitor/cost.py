"""The monitor's CPU per message against the floor: what Zenoh alone costs to receive it.

A child process publishes BoardStates at a steady rate, three boards' keys
in bursts of three as a fleet's boards do, each key's seq counting up. This
process receives two such streams, from two children one after the other:
first with a callback that only counts (the floor: Zenoh's receive and one
Python call per sample), then with a recording Monitor. Each figure is this
process's CPU time (Zenoh's threads included) per message received, taken
over the middle of the stream. Their difference is what vhfi's own code
costs per message (docs/monitor.md, "Cost").

`python -m vhfi.nodes.monitor.cost --publish --listen tcp/127.0.0.1:P` is the child;
`monitor_cost_us()` starts one per measurement.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import subprocess
import sys
import tempfile
import threading
import time

import zenoh

from vhfi.nodes.transport.config import make_config

BOARDS = 3  # keys, and samples per wake-up of the publisher: the three boards' states of one tick
KEY_PATTERN = "vhfi/bolt/**"
CHILD_SPARE_S = 30.0  # [s] a child still running this long after its stream should have ended is killed


def _key(board: int) -> str:
    return f"vhfi/bolt/board/{board}/state"


def publish(listen: str, rate_hz: float, duration_s: float) -> None:
    from vhfi.schema.codec import encode
    from vhfi.schema.golden import canonical_examples

    example = canonical_examples()["board_state"]
    rounds = int(rate_hz * duration_s / BOARDS) + 1
    # Encoded before the stream, so that the publisher's own work cannot slow it.
    payloads = [[encode(dataclasses.replace(example, seq=n + 1, tick=40 * n)) for n in range(rounds)]] * BOARDS
    with zenoh.open(make_config("peer", listen=[listen])) as session:
        pubs = [session.declare_publisher(_key(b)) for b in range(BOARDS)]
        print("ready", flush=True)
        sys.stdin.readline()  # the parent's go
        start, sent = time.perf_counter(), 0
        for n in range(rounds):
            if time.perf_counter() - start >= duration_s:
                break
            for b in range(BOARDS):
                pubs[b].put(payloads[b][n])
            sent += BOARDS
            # Sleep, not spin: a spinning publisher would take the core this process is measured on.
            time.sleep(max(0.0, start + sent / rate_hz - time.perf_counter()))
        print(sent, flush=True)


def monitor_cost_us(rate_hz: float = 2000.0, duration_s: float = 3.0, port: int = 7493) -> dict:
    """CPU per message of the floor and of a recording monitor, at rate_hz, measured one after the other."""
    floor = _received_cpu_us(rate_hz, duration_s, port, record=None)
    with tempfile.TemporaryDirectory() as tmp:
        monitor = _received_cpu_us(rate_hz, duration_s, port, record=pathlib.Path(tmp) / "cost.mcap")
    own = None if None in (monitor["us_per_message"], floor["us_per_message"]) else \
        monitor["us_per_message"] - floor["us_per_message"]  # fmt: skip
    return {"rate_hz": rate_hz, "floor": floor, "monitor": monitor, "own_us_per_message": own}


def _received_cpu_us(rate_hz: float, duration_s: float, port: int, record: pathlib.Path | None) -> dict:
    from vhfi.nodes.monitor.monitor import Monitor
    from vhfi.nodes.monitor.readonly import ReadOnlySession

    endpoint = f"tcp/127.0.0.1:{port}"
    child = subprocess.Popen([sys.executable, "-m", "vhfi.nodes.monitor.cost", "--publish", "--listen",
                              endpoint, "--rate", str(rate_hz), "--duration", str(duration_s)],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
    # A hung child is killed, so that no readline below blocks for ever.
    watchdog = threading.Timer(duration_s + CHILD_SPARE_S, child.kill)
    watchdog.start()
    try:
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("the receive-cost publisher did not start; run it by hand to see why")
        # A client, as the monitor is, in both measurements.
        with zenoh.open(make_config("client", connect=[endpoint])) as session:
            if record is None:
                counted = [0]
                session.declare_subscriber(KEY_PATTERN, lambda _sample: counted.__setitem__(0, counted[0] + 1))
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
        watchdog.cancel()
        if child.poll() is None:
            child.kill()
        child.wait(timeout=10)
        child.stdin.close()
        child.stdout.close()


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--publish", action="store_true", required=True)
    parser.add_argument("--listen", required=True)
    parser.add_argument("--rate", type=float, default=2000.0)
    parser.add_argument("--duration", type=float, default=3.0)
    args = parser.parse_args()
    publish(args.listen, args.rate, args.duration)
