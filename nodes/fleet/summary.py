"""A fleet run's summary (the --json payload of `vhfi fleet up`), from the nodes' result files."""

from __future__ import annotations

import json
import pathlib

import numpy as np

from vhfi.dynamics.linearizer import RejectionRecord

from vhfi.nodes.fleet.spec import FleetSpec


# A realtime run slower than this is said to be so, in the summary and in `vhfi fleet up`'s table.
DILATION_WARN = 1.05


def dilation_warning(clock: str, time_dilation: float | None) -> str | None:
    """'this run was 1.70× slower than real time on this machine', for a realtime run past DILATION_WARN."""
    if clock != "realtime" or time_dilation is None or time_dilation <= DILATION_WARN:
        return None
    return f"this run was {time_dilation:.2f}× slower than real time on this machine"


RING_MEMBERS = ("board", "imu")  # kinds whose firmware thread is a 40 kHz loop


def cpu_split_s(results: dict[str, dict]) -> dict[str, float]:
    """The run's CPU from the go [s], as docs/fleet.md's model counts it ("How it scales with cores").

    hot_loops: the plant's loop thread and every ring member's firmware thread. command_path: the controller,
    the linearizer, and each ring member's other threads (its communication thread, Zenoh's, whose callbacks
    take in laws and arm commands). monitor: a monitor node from its first message to its last (it sees no
    go). other: the rest of the plant's and the monitor's CPU (their Zenoh threads, before and after the
    loop), and any other node."""
    split = {"hot_loops": 0.0, "command_path": 0.0, "monitor": 0.0, "other": 0.0}
    for r in results.values():
        kind, run_cpu = r.get("kind"), r.get("run_cpu_s") or 0.0
        if kind == "plant" and r.get("loop_thread_cpu_s") is not None:
            split["hot_loops"] += r["loop_thread_cpu_s"]
            split["other"] += run_cpu - r["loop_thread_cpu_s"]
        elif kind in RING_MEMBERS and r.get("firmware_thread_cpu_s") is not None:
            split["hot_loops"] += r["firmware_thread_cpu_s"]
            split["command_path"] += run_cpu - r["firmware_thread_cpu_s"]
        elif kind in ("controller", "linearizer"):
            split["command_path"] += run_cpu
        elif kind == "monitor" and r.get("loop_cpu_s") is not None:
            split["monitor"] += r["loop_cpu_s"]
            split["other"] += run_cpu - r["loop_cpu_s"]
        else:
            split["other"] += run_cpu
    return split


def summarize(rd: pathlib.Path, spec: FleetSpec, events: list[str], run_wall_s: float | None) -> dict:
    results = {}
    for f in sorted((rd / "results").glob("*.json")):
        results[f.stem] = json.loads(f.read_text())
    plant = results.get("plant", {})
    boards = {k: v for k, v in results.items() if v.get("kind") == "board"}
    lat = np.concatenate([np.asarray(b.get("latency_us", [])) for b in boards.values()]) if boards else np.zeros(0)
    latency = None
    if spec.clock == "realtime" and lat.size:
        p50, p99, p999 = np.percentile(lat, [50, 99, 99.9])
        latency = {"p50": float(p50), "p99": float(p99), "p999": float(p999), "samples": int(lat.size)}
    return {
        "fleet": spec.name,
        "clock": spec.clock,
        "duration_s": spec.duration_s,
        "completed": bool(plant) and not plant.get("stopped_early", True),
        "rtf": plant.get("rtf"),
        "trajectory_sha256": plant.get("trajectory_sha256"),
        "latency_us": latency,
        "overruns": plant.get("overruns"),
        "time_dilation": plant.get("time_dilation"),
        "realtime_warning": dilation_warning(spec.clock, plant.get("time_dilation")),
        "cpu_s": {k: v.get("cpu_s") for k, v in results.items()},
        "cpu_split_s": cpu_split_s(results),
        "recording": results.get("monitor", {}).get("recording"),
        "jacobian_source": results.get("controller", {}).get("jacobian_source"),  # where A came from; None: elsewhere
        # An MPC's solves (controllers/mpc.py): times, overruns of its period, failures; None for other controllers.
        "mpc": {k: v for k, v in results.get("controller", {}).items() if k.startswith("mpc_")} or None,
        # Linearizations refused (a withheld law sent instead), counted once, by the linearizer: the controller
        # forwards its own refusals to it (Linearization.withheld).
        **RejectionRecord.from_dict(results.get("linearizer", {})).as_dict(),
        "boards": {k: {f: v.get(f) for f in ("mode", "safe_reason", "safe_tick", "laws_applied", "exit_reason", "health")}
                   for k, v in boards.items()},  # fmt: skip
        # A floating robot's IMU member: why it ended, its samples taken and refused by reason; None on a stand.
        "imu": next(({k: v for k, v in r.items() if k not in ("cpu_s", "kind")} for r in results.values()
                     if r.get("kind") == "imu"), None),  # fmt: skip
        "events": events,
        "run_wall_s": run_wall_s,
        "run_dir": str(rd),
    }
