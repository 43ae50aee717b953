"""The monitor's terminal dashboard: one rich renderable, drawn from a FleetView."""

from __future__ import annotations

import numpy as np
from rich.console import Group
from rich.markup import escape
from rich.table import Table
from rich.text import Text


from vhfi.boards import so3

from vhfi.nodes.monitor.view import FleetView

SPARKS = "▁▂▃▄▅▆▇█"
MODE_STYLE = {"armed": "green", "idle": "yellow", "safe": "bold red"}
REJECT_PREFIXES = ("law_", "arm_", "firmware_")
REJECT_SKIP = ("law_waits_given_up",)
IMU_REJECTED = ("imu_rejected_invalid", "imu_rejected_out_of_order", "imu_rejected_stale")


def sparkline(values, lo: float | None = None, hi: float | None = None) -> str:
    if not values:
        return ""
    v = np.asarray(values, dtype=float)
    lo = float(v.min()) if lo is None else lo
    hi = float(v.max()) if hi is None else hi
    if hi - lo < 1e-12:
        return SPARKS[len(SPARKS) // 2] * len(v)
    idx = np.clip(((v - lo) / (hi - lo) * (len(SPARKS) - 1)).round().astype(int), 0, len(SPARKS) - 1)
    return "".join(SPARKS[i] for i in idx)


def _pct(values, q) -> str:
    return f"{np.percentile(np.asarray(values), q):.0f}" if len(values) else "–"


def _age(now_ns: int, last_ns: int) -> str:
    if not last_ns:
        return "–"
    age_s = (now_ns - last_ns) / 1e9
    return f"{age_s * 1e3:.0f} ms" if age_s < 10 else f"{age_s:.0f} s"


def render(view: FleetView, now_ns: int, title: str = "vhfi monitor") -> Group:
    nodes = Table(title=title, title_justify="left", expand=False)
    for col in ("node", "alive", "rates [Hz]", "last message"):
        nodes.add_column(escape(col))  # "[Hz]" is a unit, not a style
    for name in sorted(view.nodes):
        n = view.nodes[name]
        alive = {True: Text("yes", "green"), False: Text("gone", "bold red"), None: Text("?", "yellow")}[n.alive]
        rates = "  ".join(f"{t} {n.rate_hz(t, now_ns):.0f}" for t in sorted(n.arrivals))
        nodes.add_row(name, alive, rates, _age(now_ns, n.last_ns))

    boards = Table(title="boards", title_justify="left")
    for col in ("board", "mode", "latched", "tick", "rejected", "ring stale [ticks]", "state→law p50/p99 [µs]",
                "torque [N m] (last ~10 s)"):  # fmt: skip
        boards.add_column(escape(col))
    for b in sorted(view.boards):
        st = view.boards[b]
        counters = view.board_health.get(b, {})
        rejected = sum(v for k, v in counters.items() if k.startswith(REJECT_PREFIXES) and k not in REJECT_SKIP)
        lat = (f"{counters['latency_p50_us']} / {counters['latency_p99_us']}" if "latency_p50_us" in counters else "–")
        sparks = "\n".join(f"{view.joint_name(j):>6} {sparkline(view.torque_history[j])} {st['tau_nm'][i]:+.3f}"
                           for i, j in enumerate(st["joints"]))  # fmt: skip
        boards.add_row(str(b), Text(st["mode"], MODE_STYLE.get(st["mode"], "")), st["safe_reason"] or "–",
                       str(st["tick"]), Text(str(rejected), "bold red" if rejected else ""),
                       str(counters.get("ring_stale_ticks", "–")), lat, sparks)  # fmt: skip

    ctrl = view.nodes.get("controller0")
    rate = ctrl.rate_hz("linearization", now_ns) if ctrl else 0.0
    path = Table(title="command path", title_justify="left", show_header=False)
    path.add_column("figure")
    path.add_column("value")
    path.add_row("controller rate", f"{rate:.0f} Hz")
    path.add_row("controller compute p50 / p99", f"{_pct(view.compute_us, 50)} / {_pct(view.compute_us, 99)} µs")
    path.add_row("linearizer latency p50 / p99",
                 f"{_pct(view.linearizer_latency_us, 50)} / {_pct(view.linearizer_latency_us, 99)} µs")  # fmt: skip
    worst = [c["latency_p99_us"] for c in view.board_health.values() if "latency_p99_us" in c]
    path.add_row("end to end (state → law active), worst board p99", f"{max(worst)} µs" if worst else "–")
    foot = "–" if view.foot_error_mm is None else f"{view.foot_error_mm:.1f} mm"
    path.add_row("right-foot tracking error", foot)
    path.add_row("messages / undecodable", f"{view.messages} / {view.undecodable}")
    return Group(nodes, boards, path) if view.imu is None else Group(nodes, boards, imu_table(view), path)


def imu_table(view: FleetView) -> Table:
    """A floating robot's IMU member: the attitude it puts on the ring, ω, its sample's age, what it refused."""
    imu, counters = view.imu, view.imu_health
    roll, pitch, yaw = np.degrees(so3.roll_pitch_yaw(so3.exp(imu["theta_rad"])))
    table = Table(title="IMU (ring member)", title_justify="left", show_header=False)
    table.add_column("figure")
    table.add_column("value")
    table.add_row("tick", str(imu["tick"]))
    table.add_row("roll / pitch / yaw [°]", f"{roll:+.2f} / {pitch:+.2f} / {yaw:+.2f}")
    table.add_row("ω (rad/s)", " ".join(f"{w:+.3f}" for w in imu["omega_rad_s"]))
    age = "never" if imu["stamp_tick"] < 0 else f"{imu['tick'] - imu['stamp_tick']} ticks"
    table.add_row("sample age", age)
    rejected = sum(counters.get(k, 0) for k in IMU_REJECTED)
    table.add_row("samples taken / refused", Text(f"{counters.get('imu_samples_accepted', '–')} / {rejected}",
                                                  "bold red" if rejected else ""))  # fmt: skip
    return table
