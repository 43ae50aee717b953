"""`vhfi experiment mpc`: the MPC at several rates and modes, beside ID and RL on the same foot circle."""

from __future__ import annotations

import pathlib

from rich.table import Table

from vhfi.dynamics.controllers.mpc import RESOLVE_MODES
from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.mpc_params import MpcParams
from vhfi.dynamics.run_config import RunConfig, drives_bolt
from vhfi.nodes.cli import figures
from vhfi.nodes.cli.experiment import (SHAKING_VIBRATION_RAD_S, console, finish, parse_floats, parse_modes,
                                       run_with_progress, tracks)  # fmt: skip
from vhfi.nodes.cli.run_flags import run_config_from_args
from vhfi.nodes.cli.tables import show_table

REFERENCE_MODES = ("zoh", "interp")  # ID's and RL's modes beside the MPC's


def mpc_configs(base: RunConfig, rates: list[float], modes: list[str], id_kp: float, rl_policy: str | None):
    """The MPC at every (rate, mode); ID at id_kp at every rate (0: none); RL at its own rate (None: none)."""
    configs = [base.replace(controller="mpc", controller_rate_hz=rate, mode=mode) for rate in rates for mode in modes]
    plain = base.replace(mpc=MpcParams())  # ID and RL take no MPC parameters
    if id_kp > 0:
        configs += [plain.replace(controller="id", kp=id_kp, controller_rate_hz=rate, mode=mode)
                    for rate in rates for mode in REFERENCE_MODES]  # fmt: skip
    if rl_policy:
        configs += [plain.replace(controller="rl", policy_path=rl_policy, controller_rate_hz=200.0, mode=mode)
                    for mode in REFERENCE_MODES]  # fmt: skip
    return configs


def lowest_good_rate(records: list[dict], controller: str, mode: str) -> float | None:
    """The lowest rate at which this controller and mode ran to the end without shaking, if every faster rate
    did too (a rate above which it fails again would make "lowest" misleading: None then)."""
    runs = sorted((r for r in records if r["controller"] == controller and r["mode"] == mode),
                  key=lambda r: r["controller_rate_hz"])  # fmt: skip
    good = [tracks(r) for r in runs]
    if not runs or not good[-1]:
        return None
    i = len(good) - 1
    while i > 0 and good[i - 1]:
        i -= 1
    return runs[i]["controller_rate_hz"]


def riccati_against_interp(records: list[dict]) -> list[dict]:
    """Per rate: the MPC's riccati and interp runs side by side (same bits or not, and the error of each)."""
    by = {(r["controller_rate_hz"], r["mode"]): r for r in records if r["controller"] == "mpc"}
    out = []
    for rate in sorted({rate for rate, _ in by}):
        ric, itp = by.get((rate, "riccati")), by.get((rate, "interp"))
        if ric and itp:
            out.append({"rate_hz": rate, "same_trajectory": ric["trajectory_sha256"] == itp["trajectory_sha256"],
                        "riccati_pos_err_mm_p50": ric["pos_err_mm"]["p50"],
                        "interp_pos_err_mm_p50": itp["pos_err_mm"]["p50"],
                        "riccati_vibration": ric["vibration"], "interp_vibration": itp["vibration"]})  # fmt: skip
    return out


def print_mpc_table(records: list[dict], title: str) -> None:
    table = Table(title=title)
    for col in ("controller", "rate [Hz]", "mode", "pos p50 [mm]", "pos p5–p95 [mm]", "vel p50 [m/s]", "vib [rad/s]",
                "solve p50/p99 [µs]", "overruns", "failed", "aborted"):  # fmt: skip
        table.add_column(col, justify="right", no_wrap=True)
    for rec in records:
        pe, ve = rec["pos_err_mm"], rec["vel_err"]
        name = rec["controller"] + (f" Kp {rec['kp']:g}" if rec["controller"] == "id" else "")
        solve = (f"{rec['mpc_solve_us_p50']:.0f}/{rec['mpc_solve_us_p99']:.0f}" if "mpc_solve_us_p50" in rec else "–")
        aborted = f"at {rec['abort_time_s']:.2f} s ({rec['abort_reason'].split(': ')[-1]})" if rec["aborted"] else "no"
        table.add_row(name, f"{rec['controller_rate_hz']:g}", rec["mode"], f"{pe['p50']:.2f}",
                      f"{pe['p5']:.2f}–{pe['p95']:.2f}", f"{ve['p50']:.3f}", f"{rec['vibration']:.2g}", solve,
                      str(rec.get("mpc_overruns", "–")), str(rec.get("mpc_failures", "–")), aborted)  # fmt: skip
    show_table(table, width_off_terminal=160)


def cmd_experiment_mpc(args) -> int:
    rates = parse_floats(args.rate, "--rate")
    modes = parse_modes(args.mode)
    rl_policy = args.rl_policy or None
    if rl_policy and not pathlib.Path(rl_policy).is_dir():
        raise ConfigError(f"--rl-policy {rl_policy!r} is no folder; give a folder of `vhfi train rl`, or '' for none",
                          field="--rl-policy", value=rl_policy, expected="a policy folder or ''")  # fmt: skip
    base = run_config_from_args(args, controller="mpc")
    if rl_policy and not drives_bolt(base.robot_file):
        console.print(f"no RL comparison: the policy drives Bolt only, this run's robot is {base.robot_file.name}")
        rl_policy = None
    configs = mpc_configs(base, rates, modes, args.id_kp, rl_policy)  # every run validated before the first
    interp_runs = sum(c.controller == "mpc" and c.mode in RESOLVE_MODES for c in configs)
    if interp_runs:
        console.print(f"{interp_runs} MPC runs in {', '.join(RESOLVE_MODES)} differentiate the solve by re-solves: "
                      f"{4 * base.n_joints} more solves per call, so they take longest")  # fmt: skip
    results = run_with_progress(configs, args.workers, f"MPC sweep, {len(configs)} runs of {base.duration_s:g} s")
    records = [r.record for r in results]
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    figure = figures.error_and_vibration_vs_rate(records, out / "mpc_rate_sweep.png", SHAKING_VIBRATION_RAD_S)
    print_mpc_table(records, f"MPC against ID and RL, {base.robot_file.name}, {base.profile.name} profile, "
                             f"{base.duration_s:g} s per run")  # fmt: skip
    lowest = {f"{c}:{m}": lowest_good_rate(records, c, m)
              for c, m in dict.fromkeys((r["controller"], r["mode"]) for r in records)}  # fmt: skip
    comparison = riccati_against_interp(records)
    overran = [r for r in records if r.get("mpc_overruns")]
    for r in overran:
        console.print(f"[yellow]mpc at {r['controller_rate_hz']:g} Hz, {r['mode']}: the solve overran its period in "
                      f"{r['mpc_overruns']} of {r['mpc_solves']} calls on this machine (p99 "
                      f"{r['mpc_solve_us_p99']:.0f} µs); in virtual time the run went on, a realtime fleet would "
                      "apply those laws late or refuse the rate[/]")  # fmt: skip
    for name, rate in lowest.items():
        console.print(f"{name}: lowest rate that tracks without shaking: "
                      f"{'none of those swept' if rate is None else f'{rate:g} Hz'}")  # fmt: skip
    payload = {"experiment": "mpc", "robot": base.robot_file.name, "profile": base.profile.name,
               "mpc": dict(vars(base.mpc)), "shaking_vibration_rad_s": SHAKING_VIBRATION_RAD_S,
               "lowest_good_rate_hz": lowest, "riccati_against_interp": comparison, "runs": records,
               "figures": [str(figure)]}  # fmt: skip
    return finish(args, payload, figure)
