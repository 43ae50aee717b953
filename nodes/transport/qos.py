"""Zenoh QoS per message kind, chosen once (see docs/fleet.md, "QoS").

- Commands (FeedbackLaw, ArmCommand) and the Linearization they come from:
  REAL_TIME priority, express (no batching: each message is due at once),
  BLOCK congestion control. A dropped law costs a watchdog trip, and in
  lockstep a stall, so a full queue should block rather than drop.
- BoardState: DATA_HIGH, express; BLOCK in lockstep (the controller must see
  every 500 Hz sample to stay bit-identical), DROP in realtime (a stale state
  is worthless and the board's loop must never block on the network).
- Health and Telemetry: DATA_LOW, DROP, batched: at 10 Hz, they must never
  delay the control traffic.
"""

from __future__ import annotations

import zenoh

COMMAND = {"priority": zenoh.Priority.REAL_TIME, "express": True, "congestion_control": zenoh.CongestionControl.BLOCK}
STATE_LOCKSTEP = {"priority": zenoh.Priority.DATA_HIGH, "express": True, "congestion_control": zenoh.CongestionControl.BLOCK}
STATE_REALTIME = {"priority": zenoh.Priority.DATA_HIGH, "express": True, "congestion_control": zenoh.CongestionControl.DROP}
HOUSEKEEPING = {"priority": zenoh.Priority.DATA_LOW, "express": False, "congestion_control": zenoh.CongestionControl.DROP}


def state_qos(clock: str) -> dict:
    return STATE_LOCKSTEP if clock == "lockstep" else STATE_REALTIME
