"""Zenoh session configs, built in one place: every node and tool takes the same flags."""

from __future__ import annotations

import json
import os

import zenoh

# "1": Zenoh's lowlatency transport (and so no QoS) on every session of this process and of the nodes it
# starts. Off by default, for a measured reason: docs/fleet.md, "Zenoh's lowlatency transport".
LOWLATENCY_ENV = "VHFI_ZENOH_LOWLATENCY"

# A peer listens for its peers' direct links. Zenoh's default is every interface ("tcp/[::]:0"), which on a
# shared lab network would open each node to anyone; a one-host fleet needs loopback only. A fleet spread
# over machines names the interface to listen on.
PEER_LISTEN_DEFAULT = "tcp/127.0.0.1:0"


def make_config(mode: str = "peer", connect: list[str] | None = None, listen: list[str] | None = None,
                config_file: str | None = None) -> zenoh.Config:  # fmt: skip
    """Explicit endpoints and no multicast scouting: lab networks often block multicast."""
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen is None and mode == "peer" and config_file is None:
        listen = [PEER_LISTEN_DEFAULT]
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if mode == "router" and not connect:
        # A router that only listens has nobody to scout for (multicast is off): without this, zenoh.open
        # waits out the scouting delay, 0.5 s of every fleet's start.
        conf.insert_json5("scouting/delay", "0")
    # Zenoh's own shared memory is not needed (the 40 kHz data plane has its own, nodes/dataplane/) and leaves
    # its segments in /dev/shm behind a process that was stopped the hard way (found after a realtime fleet's
    # bad-input test): off.
    conf.insert_json5("transport/shared_memory/enabled", "false")
    if os.environ.get(LOWLATENCY_ENV) == "1":
        use_lowlatency(conf)
    return conf


def use_lowlatency(conf: zenoh.Config) -> None:
    """Zenoh's lowlatency transport, which needs QoS off (Zenoh refuses both at once)."""
    conf.insert_json5("transport/unicast/lowlatency", "true")
    conf.insert_json5("transport/unicast/qos/enabled", "false")
