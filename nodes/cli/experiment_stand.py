"""`vhfi experiment stand`: a floating robot standing on the ground, its base attitude tracked, per mode, gain and
controller rate, and a push on its base: a table, JSON and figures (docs/results.md, "On the ground")."""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from vhfi.dynamics.attitude_reference import AttitudeReference
from vhfi.dynamics.inprocess.experiment import sweep_configs
from vhfi.dynamics.run_options import push_from
from vhfi.nodes.cli.experiment import (_write_json, console, parse_floats, parse_modes, print_table,
                                       run_with_progress)  # fmt: skip
from vhfi.nodes.cli.figures import MODE_STYLE, plt
from vhfi.nodes.cli.run_flags import run_config_from_args


def cmd_experiment_stand(args) -> int:
    kps = parse_floats(args.kp, "--kp")
    rates = parse_floats(args.rate, "--rate")
    modes = parse_modes(args.mode)
    base = run_config_from_args(args, controller="stand")
    configs = [c for rate in rates for c in sweep_configs(base.replace(controller_rate_hz=rate), kps, modes)]
    push = None if args.push_test == "none" else push_from(args.push_test)
    push_configs = []
    if push is not None:
        # The push alone: the base held level, pushed once, at --push-rate and --push-kp.
        still = base.replace(controller_rate_hz=args.push_rate, kp=args.push_kp,
                             attitude=dataclasses.replace(base.attitude, amplitude_rad=0.0), push=push)  # fmt: skip
        push_configs = [still.replace(mode=m) for m in modes]
    label = f"{base.robot_file.name} standing, {len(configs) + len(push_configs)} runs of {base.duration_s:g} s"
    results = run_with_progress(configs + push_configs, args.workers, label)
    sweep, pushed = results[:len(configs)], results[len(configs):]
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    figures = [attitude_vs_kp([r.record for r in sweep], rates, base.attitude, out / "attitude_vs_kp.png")]
    if pushed:
        figures.append(push_response_figure(pushed, out / "push_attitude.png"))
    records = [r.record for r in sweep]
    print_table(records, f"{base.robot_file.name} standing, {base.profile.name} profile, {base.duration_s:g} s per run")
    if pushed:
        print_table([r.record for r in pushed], f"push {push.fx_n:g}, {push.fy_n:g}, {push.fz_n:g} N for "
                                                f"{push.duration_s * 1e3:g} ms at {push.start_s:g} s")  # fmt: skip
    payload = {"experiment": "stand", "robot": base.robot_file.name, "profile": base.profile.name,
               "attitude": dataclasses.asdict(base.attitude), "runs": records,
               "push_runs": [r.record for r in pushed], "figures": [str(p) for p in figures]}  # fmt: skip
    if args.json:
        _write_json(args.json, payload)
    console.print(f"figures in {out}/")
    return 0


def attitude_vs_kp(records: list[dict], rates: list[float], reference: AttitudeReference,
                   path: pathlib.Path) -> pathlib.Path:  # fmt: skip
    """One panel per controller rate: the base attitude error (p5–p50–p95) against Kp per mode; aborts marked."""
    fig, axes = plt.subplots(1, len(rates), figsize=(5.2 * len(rates), 4.2), squeeze=False, sharey=True)
    modes = [m for m in MODE_STYLE if any(r["mode"] == m for r in records)]
    top = max([r["att_err_deg"]["p95"] for r in records if not r["aborted"]] or [1.0]) * 1.6
    for ax, rate in zip(axes[0], rates):
        for i, mode in enumerate(modes):
            color, marker = MODE_STYLE[mode]
            offset = 1.0 + 0.06 * (i - (len(modes) - 1) / 2)
            runs = sorted((r for r in records if r["mode"] == mode and r["controller_rate_hz"] == rate),
                          key=lambda r: r["kp"])  # fmt: skip
            for r in runs:
                x, att = r["kp"] * offset, r["att_err_deg"]
                if r["aborted"]:
                    ax.plot([x], [top], marker="x", color=color, markersize=9, linestyle="none")
                else:
                    ax.errorbar([x], [att["p50"]], yerr=[[att["p50"] - att["p5"]], [att["p95"] - att["p50"]]],
                                color=color, marker=marker, capsize=3, linestyle="none")  # fmt: skip
            ax.plot([], [], color=color, marker=marker, linestyle="none", label=mode)
        ax.plot([], [], color="k", marker="x", linestyle="none", label="aborted (a board latched SAFE)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("Kp [1/s²]")
        ax.set_title(f"controller at {rate:g} Hz")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("base attitude error [deg] (p5–p50–p95)")
    axes[0][-1].legend(fontsize=8)
    fig.suptitle(f"Standing, {reference.axis} ±{np.degrees(reference.amplitude_rad):.0f}° at "
                 f"{reference.frequency_hz:g} Hz, hardware profile")  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def push_response_figure(results, path: pathlib.Path) -> pathlib.Path:
    """The base attitude error around the push, per mode; the push's window shaded."""
    fig, ax = plt.subplots(figsize=(7.5, 4.0))
    push = results[0].record["push"]
    for r in results:
        color, _ = MODE_STYLE.get(r.record["mode"], ("k", "o"))
        rec = r.record
        label = rec["mode"] + (" (aborted)" if rec["aborted"] else
                               f" (peak {rec['push_peak_err_deg']:.2f}°, back in {_seconds(rec['push_recovery_s'])})")
        ax.plot(r.t_s, np.degrees(r.att_err_rad), color=color, linewidth=0.9, label=label)
    ax.axvspan(push["start_s"], push["start_s"] + push["duration_s"], color="0.85", label="push")
    ax.set_xlim(push["start_s"] - 0.2, min(max(r.t_s[-1] for r in results), push["start_s"] + 0.8))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("base attitude error [deg]")
    ax.set_title(f"A push on the base: ({push['fx_n']:g}, {push['fy_n']:g}, {push['fz_n']:g}) N for "
                 f"{push['duration_s'] * 1e3:g} ms")  # fmt: skip
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _seconds(value) -> str:
    return "never" if value is None else f"{value:.2f} s"
