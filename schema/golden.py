"""Canonical example of each message and its golden bytes in schema/golden/<kind>.bin (`--write` regenerates)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from vhfi.schema.codec import encode
from vhfi.schema.header import Message
from vhfi.schema.messages import ArmCommand, BoardState, FeedbackLaw, Health, ImuState, Linearization, Telemetry
from vhfi.schema.modes import LAW_INTERP, MODE_SAFE, SAFE_LAW_TIMEOUT, STATUS_DEGRADED

GOLDEN_DIR = Path(__file__).resolve().parent / "golden"
WALL_NS = 1_700_000_000_123_456_789  # fixed so the bytes never depend on the clock
N_JOINTS = 6  # Bolt


def canonical_examples() -> dict[str, Message]:
    """One fixed message per kind; values are exact binary fractions so every platform agrees."""
    # Dyadic rationals (k / 16, k / 64) are exactly representable in float64.
    x = (np.arange(2 * N_JOINTS, dtype=np.float64) - 6.0) / 16.0
    A = (np.arange(N_JOINTS * 2 * N_JOINTS, dtype=np.float64).reshape(N_JOINTS, 2 * N_JOINTS) - 36.0) / 64.0
    tau = (np.arange(N_JOINTS, dtype=np.float64) - 2.5) / 4.0
    examples: list[Message] = [
        BoardState(
            sender="board1",
            seq=41,
            tick=4000,
            wall_ns=WALL_NS,
            board_id=1,
            joint_index=(2, 3),
            q_rad=[0.25, -1.5],
            v_rad_s=[0.125, -0.0625],
            tau_nm=[1.75, -2.5],
            mode=MODE_SAFE,
            safe_reason=SAFE_LAW_TIMEOUT,
            law_seq=17,
        ),
        ImuState(
            sender="imu",
            seq=40,
            tick=4000,
            wall_ns=WALL_NS,
            theta_rad=[0.125, -0.0625, 0.5],
            omega_rad_s=[-0.25, 0.03125, 1.5],
            stamp_tick=3980,
        ),
        Linearization(
            sender="controller0",
            seq=7,
            tick=3960,
            wall_ns=WALL_NS,
            state_tick=3960,
            x=x,
            tau_nm=tau,
            A=A,
            controller="id",
            compute_us=812.5,
        ),
        FeedbackLaw(
            sender="linearizer",
            seq=17,
            tick=3960,
            wall_ns=WALL_NS,
            board_id=1,
            A_rows=A[2:4],
            b_nm=tau[2:4] - A[2:4] @ x,
            apply_tick=4000,
            state_tick=3960,
            mode=LAW_INTERP,
        ),
        ArmCommand(sender="linearizer", seq=18, tick=4000, wall_ns=WALL_NS, board_id=1, arm=True),
        Health(
            sender="board1",
            seq=3,
            tick=4000,
            wall_ns=WALL_NS,
            node="board1",
            status=STATUS_DEGRADED,
            counters={"stale_seq": 2, "accepted": 120, "malformed": 1},
            mode=MODE_SAFE,
            safe_reason=SAFE_LAW_TIMEOUT,
        ),
        Telemetry(
            sender="plant",
            seq=9,
            tick=4000,
            wall_ns=WALL_NS,
            node="plant",
            values={"step_us": 18.5, "overruns": 0.0, "rtf": 0.96875},
        ),
    ]
    return {msg.KIND: msg for msg in examples}


def golden_path(kind: str, directory: Path = GOLDEN_DIR) -> Path:
    return directory / f"{kind}.bin"


def write_golden(directory: Path = GOLDEN_DIR) -> list[Path]:
    """Encode every canonical example to <directory>/<kind>.bin; returns the paths written."""
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for kind, msg in canonical_examples().items():
        path = golden_path(kind, directory)
        path.write_bytes(encode(msg))
        paths.append(path)
    return paths


def check_golden(directory: Path = GOLDEN_DIR) -> list[str]:
    """Kinds whose golden file is missing or differs from the current encoding (empty when all match)."""
    bad = []
    for kind, msg in canonical_examples().items():
        path = golden_path(kind, directory)
        if not path.is_file() or path.read_bytes() != encode(msg):
            bad.append(kind)
    return bad


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m vhfi.schema.golden", description=__doc__)
    parser.add_argument("--write", action="store_true", help="regenerate the golden files (default: check them)")
    parser.add_argument("--dir", type=Path, default=GOLDEN_DIR, help="golden directory (default: %(default)s)")
    args = parser.parse_args(argv)
    if args.write:
        for path in write_golden(args.dir):
            print(f"wrote {path} ({path.stat().st_size} bytes)")
        return 0
    bad = check_golden(args.dir)
    if bad:
        print(f"golden files differ from the encoder for: {', '.join(bad)} (rerun with --write if intended)")
        return 1
    print(f"all {len(canonical_examples())} golden files match")
    return 0


if __name__ == "__main__":
    sys.exit(main())
