"""Does a put reach another session through a router? The reproducer behind docs/fleet.md's lowlatency note.

`python -m vhfi.nodes.transport.route_check` opens a router and two sessions on loopback for each case:
peers without gossip (they know only the router), and clients, each on Zenoh's universal and lowlatency
transports, and prints how many of 100 puts arrived. Peers that hold no direct link get nothing through a
router (its failover brokering needs gossip); clients always do.
"""

from __future__ import annotations

import time

import zenoh

from vhfi.nodes.transport.config import make_config, use_lowlatency

KEY = "vhfi/route-check"
PUTS = 100


def _config(mode: str, lowlatency: bool, connect=None, listen=None) -> zenoh.Config:
    """The fleet's config (transport/config.py) with gossip off: a session knows only the endpoints given."""
    conf = make_config(mode, connect=connect, listen=listen)
    conf.insert_json5("scouting/gossip/enabled", "false")
    if lowlatency:
        use_lowlatency(conf)
    return conf


def received(mode: str, lowlatency: bool, port: int) -> int:
    """Puts of one session that a second one received, both connected to one router only."""
    endpoint = f"tcp/127.0.0.1:{port}"
    router = zenoh.open(_config("router", lowlatency, listen=[endpoint]))
    a = zenoh.open(_config(mode, lowlatency, connect=[endpoint]))
    b = zenoh.open(_config(mode, lowlatency, connect=[endpoint]))
    try:
        got = []
        b.declare_subscriber(KEY, lambda sample: got.append(1))
        pub = a.declare_publisher(KEY)
        time.sleep(1.0)  # declarations settle
        for _ in range(PUTS):
            pub.put(b"x")
            time.sleep(0.002)
        time.sleep(0.5)
        return len(got)
    finally:
        for session in (a, b, router):
            session.close()


def main() -> None:
    port = 7591
    for mode in ("peer", "client"):
        for lowlatency in (False, True):
            port += 1
            transport = "lowlatency" if lowlatency else "universal"
            print(f"{mode:6s} {transport:10s} received {received(mode, lowlatency, port)} of {PUTS}")


if __name__ == "__main__":
    main()
