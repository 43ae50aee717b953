"""Zenoh round trip between two processes on this machine: the reference for the fleet's latencies.

`python -m vhfi.nodes.transport.ping --echo --connect tcp/127.0.0.1:P` answers pings;
`round_trip_us()` starts one, pings it and returns the percentiles.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import threading
import time

import numpy as np
import zenoh

from vhfi.nodes.transport.config import make_config

PING_KEY, PONG_KEY = "vhfi/bench/ping", "vhfi/bench/pong"


def echo(connect: str) -> None:
    with zenoh.open(make_config("peer", connect=[connect])) as session:
        pub = session.declare_publisher(PONG_KEY, express=True)
        session.declare_subscriber(PING_KEY, lambda s: pub.put(s.payload.to_bytes()))
        print("ready", flush=True)
        sys.stdin.read()  # until the parent closes our stdin


def round_trip_us(n: int = 2000, port: int = 7491, payload_bytes: int = 300) -> dict:
    endpoint = f"tcp/127.0.0.1:{port}"
    router = zenoh.open(make_config("router", listen=[endpoint]))
    child = subprocess.Popen([sys.executable, "-m", "vhfi.nodes.transport.ping", "--echo", "--connect", endpoint],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        child.stdout.readline()
        got = threading.Event()
        with zenoh.open(make_config("peer", connect=[endpoint])) as session:
            session.declare_subscriber(PONG_KEY, lambda s: got.set())
            pub = session.declare_publisher(PING_KEY, express=True)
            time.sleep(0.5)  # routes settle
            samples = []
            body = b"x" * payload_bytes
            for _ in range(n):
                got.clear()
                t0 = time.perf_counter()
                pub.put(body)
                if got.wait(1.0):
                    samples.append(time.perf_counter() - t0)
        arr = np.asarray(samples) * 1e6
        return {"p50": float(np.percentile(arr, 50)), "p99": float(np.percentile(arr, 99)),
                "lost": n - len(samples), "payload_bytes": payload_bytes}  # fmt: skip
    finally:
        child.stdin.close()
        child.wait(timeout=10)
        router.close()


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--echo", action="store_true")
    parser.add_argument("--connect", required=True)
    args = parser.parse_args()
    echo(args.connect)
