"""Figures of the paper's ID experiment (Fig. 2 and Fig. 3), written as PNG."""

from __future__ import annotations

import pathlib

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

MODE_STYLE = {"zoh": ("tab:red", "o"), "interp": ("tab:blue", "s"), "diag": ("tab:green", "^"),
              "riccati": ("tab:purple", "D"), "local": ("tab:orange", "v"), "interp-no-imu": ("tab:cyan", "P")}
CONTROLLER_LINE = {"mpc": "-", "id": "--", "rl": ":"}


def position_error_vs_kp(results, path: pathlib.Path) -> pathlib.Path:
    """Paper Fig. 2: foot position error (p5/p50/p95) against Kp, per mode; aborts marked."""
    fig, (ax, ax_vib) = plt.subplots(1, 2, figsize=(11, 4.2))
    modes = sorted({r.record["mode"] for r in results}, key=lambda m: list(MODE_STYLE).index(m))
    for offset, mode in zip(_offsets(len(modes)), modes):
        color, marker = MODE_STYLE.get(mode, ("k", "o"))
        runs = sorted((r for r in results if r.record["mode"] == mode), key=lambda r: r.record["kp"])
        for r in runs:
            rec = r.record
            x = rec["kp"] * offset
            pe = rec["pos_err_mm"]
            if rec["aborted"]:
                ax.plot([x], [_top(results)], marker="x", color=color, markersize=10, linestyle="none")
                ax.annotate("abort", (x, _top(results)), textcoords="offset points", xytext=(0, 6),
                            ha="center", fontsize=7, color=color)
            elif pe["p50"] == pe["p50"]:  # not NaN
                ax.errorbar([x], [pe["p50"]], yerr=[[pe["p50"] - pe["p5"]], [pe["p95"] - pe["p50"]]],
                            color=color, marker=marker, capsize=3, linestyle="none")
        ax.plot([], [], color=color, marker=marker, linestyle="none", label=mode)
        ok = [r.record for r in runs if r.record["vibration"] == r.record["vibration"]]
        ax_vib.plot([rec["kp"] for rec in ok], [rec["vibration"] for rec in ok], color=color, marker=marker,
                    label=mode)
        for rec in (r.record for r in runs if r.record["aborted"]):
            ax_vib.axvline(rec["kp"], color=color, linestyle=":", alpha=0.6)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("Kp [1/s²]")
    ax.set_ylabel(f"{_tracked(results)} position error [mm] (p5–p50–p95)")
    ax.set_title("Tracking error vs gain (hardware profile)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax_vib.set_xscale("log")
    ax_vib.set_yscale("log")
    ax_vib.set_xlabel("Kp [1/s²]")
    ax_vib.set_ylabel("joint velocity RMS, 20 Hz high-pass [rad/s]")
    ax_vib.set_title("Vibration (dotted: run aborted)")
    ax_vib.grid(True, which="both", alpha=0.3)
    ax_vib.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def velocity_error_over_time(results, kp: float, path: pathlib.Path) -> pathlib.Path | None:
    """Paper Fig. 3: foot velocity error over time at one Kp, zoh against interp."""
    chosen = [r for r in results if abs(r.record["kp"] - kp) < 1e-9]
    if not chosen:
        return None

    def label(rec) -> str:
        ve = rec["vel_err"]
        return f"{rec['mode']} (p5–p95 {ve['p5']:.3f}–{ve['p95']:.3f} m/s)"

    return _per_mode_over_time(chosen, lambda r: r.vel_err_m_s, label, f"{_tracked(results)} velocity error [m/s]",
                               f"Velocity error at Kp = {kp:g} 1/s²", path)  # fmt: skip


def foot_speed_over_time(results, path: pathlib.Path, title: str) -> pathlib.Path:
    """Paper Fig. 4: the right foot's velocity norm over time, one line per mode."""
    return _per_mode_over_time(results, lambda r: r.foot_speed_m_s,
                               lambda rec: f"{rec['mode']} (vibration {rec['vibration']:.2g} rad/s)",
                               f"{_tracked(results)} velocity norm [m/s]", title, path)  # fmt: skip


def _per_mode_over_time(results, series, label, ylabel: str, title: str, path: pathlib.Path) -> pathlib.Path:
    fig, ax = plt.subplots(figsize=(8, 4))
    for r in sorted(results, key=lambda r: r.record["mode"], reverse=True):
        color, _ = MODE_STYLE.get(r.record["mode"], ("k", "o"))
        text = label(r.record)
        if r.record["aborted"]:
            text += f", aborted at {r.record['abort_time_s']:.2f} s"
        ax.plot(r.t_s, series(r), color=color, linewidth=0.8, label=text)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _tracked(results) -> str:
    return _tracked_records([r.record for r in results])


def _offsets(n: int):
    # Side by side on a log axis so the error bars do not overlap.
    return [1.0 + 0.06 * (i - (n - 1) / 2) for i in range(n)]


def _top(results) -> float:
    values = [r.record["pos_err_mm"]["p95"] for r in results if not r.record["aborted"]]
    values = [v for v in values if v == v]
    return max(values) * 1.5 if values else 100.0


def error_and_vibration_vs_rate(records: list[dict], path: pathlib.Path, shaking_rad_s: float | None = None) -> pathlib.Path:
    """`vhfi experiment mpc`: position error (p50, p5–p95) and vibration against controller rate, one line per
    controller and mode (MPC solid, ID dashed, RL dotted); an aborted run is an x at the top; shaking_rad_s: the
    vibration above which a run shakes, drawn as a line."""
    fig, (ax, ax_vib) = plt.subplots(1, 2, figsize=(12, 4.5))
    ok = [r["pos_err_mm"]["p95"] for r in records if not r["aborted"] and r["pos_err_mm"]["p95"] == r["pos_err_mm"]["p95"]]
    top = max(ok) * 1.5 if ok else 100.0
    series = dict.fromkeys((r["controller"], r["mode"]) for r in records)
    for i, (controller, mode) in enumerate(series):
        color, marker = MODE_STYLE.get(mode, ("k", "o"))
        line = CONTROLLER_LINE.get(controller, "-.")
        runs = sorted((r for r in records if (r["controller"], r["mode"]) == (controller, mode)),
                      key=lambda r: r["controller_rate_hz"])  # fmt: skip
        label = f"{controller} {mode}" + (f" (Kp {runs[0]['kp']:g})" if controller == "id" else "")
        shift = 1.0 + 0.04 * (i - (len(series) - 1) / 2)  # side by side on the log axis
        good = [r for r in runs if not r["aborted"]]
        rates = [r["controller_rate_hz"] * shift for r in good]
        p50 = [r["pos_err_mm"]["p50"] for r in good]
        err = [[r["pos_err_mm"]["p50"] - r["pos_err_mm"]["p5"] for r in good],
               [r["pos_err_mm"]["p95"] - r["pos_err_mm"]["p50"] for r in good]]  # fmt: skip
        hollow = {"markerfacecolor": "none", "markersize": 10} if mode == "riccati" else {}  # riccati meets interp
        ax.errorbar(rates, p50, yerr=err, color=color, marker=marker, linestyle=line, capsize=3, label=label, **hollow)
        aborted = [r["controller_rate_hz"] * shift for r in runs if r["aborted"]]
        ax.plot(aborted, [top] * len(aborted), marker="x", color=color, markersize=9, linestyle="none")
        ax_vib.plot([r["controller_rate_hz"] for r in runs], [r["vibration"] for r in runs], color=color,
                    marker=marker, linestyle=line, label=label, **hollow)  # fmt: skip
        for r in runs:
            if r["aborted"]:
                ax_vib.plot([r["controller_rate_hz"]], [r["vibration"]], marker="x", color=color, markersize=9)
    rates = sorted({r["controller_rate_hz"] for r in records})
    for a in (ax, ax_vib):
        a.set_xscale("log")
        a.set_yscale("log")
        a.set_xticks(rates, [f"{rate:g}" for rate in rates])
        a.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        a.set_xlabel("controller rate [Hz]")
        a.grid(True, which="both", alpha=0.3)
    if shaking_rad_s is not None:
        ax_vib.axhline(shaking_rad_s, color="grey", linestyle=":", linewidth=1)
        ax_vib.annotate("shaking", (rates[0], shaking_rad_s), textcoords="offset points", xytext=(2, 3),
                        fontsize=7, color="grey")  # fmt: skip
    ax.set_ylabel(f"{_tracked_records(records)} position error [mm] (p5–p50–p95; x: aborted)")
    ax.set_title("Tracking error vs controller rate (hardware profile)")
    ax.legend(fontsize=7)
    ax_vib.set_ylabel("joint velocity RMS, 20 Hz high-pass [rad/s]")
    ax_vib.set_title("Vibration (x: aborted)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _tracked_records(records: list[dict]) -> str:
    """What the error is of: Bolt's right foot, or the mean over another robot's task frames."""
    robot = records[0].get("robot", "bolt") if records else "bolt"
    return "right-foot" if robot == "bolt" else f"{robot} task-frame mean"
