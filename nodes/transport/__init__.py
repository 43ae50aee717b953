"""Zenoh as the fleet uses it: session configs, QoS classes, the round-trip probe, the delaying relay."""
