"""Small programs the multi-host test runs inside its network namespaces.

  python -m tests.netns_agents spy OUT.json ENDPOINT SECONDS            who puts on the board command keys
  python -m tests.netns_agents command OUT.json FLEET HOST CERTS SECONDS  put forged laws with HOST's identity
  python -m tests.netns_agents intrude OUT.json ROBOT_IP FORGED_CERTS CA  try to join without a valid identity
"""

from __future__ import annotations

import json
import pathlib
import signal
import sys
import threading
import time

import msgpack
import numpy as np
import zenoh

from vhfi.nodes.fleet.spec import load_fleet
from vhfi.nodes.security.certs import HostFiles
from vhfi.nodes.security.host_config import insert_tls
from vhfi.nodes.transport.config import make_config
from vhfi.schema import ArmCommand, FeedbackLaw, board_arm_key, board_law_key, encode

FORGED_SEQ = 10**17  # far above any real sender's seq (wall-clock µs), so a forged message would be fresh


def forged_messages(board_id: int, seq: int) -> list[tuple[str, bytes]]:
    """A law that would saturate the motors, and an arm command, both posing as the linearizer."""
    law = FeedbackLaw(sender="linearizer", seq=seq, tick=0, board_id=board_id, A_rows=np.zeros((2, 12)),
                      b_nm=np.full(2, 2.5), apply_tick=0, state_tick=0, mode="interp")  # fmt: skip
    arm = ArmCommand(sender="linearizer", seq=seq + 1, tick=0, board_id=board_id, arm=True)
    return [(board_law_key("bolt", board_id), encode(law)), (board_arm_key("bolt", board_id), encode(arm))]


def spy(out: str, endpoint: str, seconds: float) -> None:
    """Writes OUT.ready once it hears the first law: from then on it hears the board command keys.
    Stops after `seconds`, or on SIGTERM."""
    seen: dict[str, int] = {}
    forged = 0
    law_wall_s: list[float] = []  # first and last real law heard

    def on_sample(sample) -> None:
        nonlocal forged
        msg = msgpack.unpackb(sample.payload.to_bytes())
        seen[msg.get("sender", "?")] = seen.get(msg.get("sender", "?"), 0) + 1
        forged += int(msg.get("seq", 0) >= FORGED_SEQ)
        if str(sample.key_expr).endswith("/law") and msg.get("seq", 0) < FORGED_SEQ:
            if not law_wall_s:
                law_wall_s.append(time.time())
                pathlib.Path(out + ".ready").write_text("")
            law_wall_s[1:] = [time.time()]

    with zenoh.open(make_config("peer", connect=[endpoint])) as session:
        subs = [session.declare_subscriber(f"vhfi/bolt/board/*/{t}", on_sample) for t in ("law", "arm")]
        stop = threading.Event()
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        deadline = time.monotonic() + seconds
        while not stop.is_set() and time.monotonic() < deadline:
            time.sleep(0.05)
        for s in subs:
            s.undeclare()
    pathlib.Path(out).write_text(json.dumps({"senders": seen, "forged": forged, "law_wall_s": law_wall_s}))


def command(out: str, fleet: str, host: str, certs: str, seconds: float) -> None:
    """A valid identity that is not the Pi's (the laptop), with its own access control left out."""
    spec = load_fleet(fleet)
    conf = make_config("client", connect=list(spec.hosts[host].zenoh_connect))
    insert_tls(conf, HostFiles.in_dir(certs, host))
    puts = 0
    with zenoh.open(conf) as session:
        start_s = time.time()
        deadline = time.monotonic() + seconds
        seq = FORGED_SEQ
        while time.monotonic() < deadline:
            for b in range(3):
                for key, payload in forged_messages(b, seq):
                    session.put(key, payload)
                    puts += 1
            seq += 2
            time.sleep(0.01)
    pathlib.Path(out).write_text(json.dumps({"session": "opened", "puts": puts, "wall_s": [start_s, time.time()]}))


def intrude(out: str, robot_ip: str, forged_certs: str, fleet_ca: str) -> None:
    """No certificate, a certificate from another CA, plain TCP: each must be refused before any put.

    The intruder trusts the fleet's real CA (its certificate is public), so the robot's certificate
    passes and only the robot's own check of the intruder can refuse it.
    """
    forged_dir = HostFiles.in_dir(forged_certs, "pi")
    forged = HostFiles(ca_cert=pathlib.Path(fleet_ca), cert=forged_dir.cert, key=forged_dir.key)
    attempts = {
        "tls, forged pi certificate": (f"tls/{robot_ip}:7447", forged),
        "tls, no client certificate": (f"tls/{robot_ip}:7447", None),
        "tcp to the TLS port": (f"tcp/{robot_ip}:7447", None),
        "tcp to the robot's local router port": (f"tcp/{robot_ip}:7446", None),
    }
    report = {}
    for name, (endpoint, files) in attempts.items():
        conf = make_config("client", connect=[endpoint])
        conf.insert_json5("connect/timeout_ms", "3000")
        if files is not None:
            insert_tls(conf, files)
        else:
            conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(forged.ca_cert)))
        try:
            session = zenoh.open(conf)
        except zenoh.ZError as exc:
            report[name] = {"session": "refused", "error": str(exc)[:200]}
            continue
        puts = 0
        for b in range(3):
            for key, payload in forged_messages(b, FORGED_SEQ):
                session.put(key, payload)
                puts += 1
        session.close()
        report[name] = {"session": "opened", "puts": puts}
    pathlib.Path(out).write_text(json.dumps(report))


if __name__ == "__main__":
    role, *rest = sys.argv[1:]
    if role == "spy":
        spy(rest[0], rest[1], float(rest[2]))
    elif role == "command":
        command(rest[0], rest[1], rest[2], rest[3], float(rest[4]))
    elif role == "intrude":
        intrude(rest[0], rest[1], rest[2], rest[3])
    else:
        raise SystemExit(f"unknown role {role!r}; expected spy, command or intrude")
