"""`vhfi experiment id` and `vhfi experiment sensitivity`: sweeps with progress, JSON and figures."""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from vhfi.nodes.cli import figures
from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.inprocess.dispatch import Journal, journal_path, parse_cluster, run_records
from vhfi.dynamics.inprocess.experiment import run_many, sweep_configs, with_setting
from vhfi.dynamics.run_config import RunConfig

from vhfi.nodes.cli.run_flags import run_config_from_args
from vhfi.nodes.cli.tables import show_table

console = Console(stderr=True)


def parse_floats(text: str, what: str) -> list[float]:
    try:
        values = [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise ConfigError(f"{what} must be a comma-separated list of numbers, got {text!r}",
                          field=what, value=text, expected="a comma-separated list of numbers") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"{what} must hold finite numbers, got {text!r}", field=what, value=text,
                          expected="one or more finite numbers, comma-separated")  # fmt: skip
    return values


def parse_modes(text: str) -> list[str]:
    modes = [m.strip() for m in text.split(",") if m.strip()]
    if not modes:
        raise ConfigError("--modes must name at least one of interp, zoh, diag, local, riccati, interp-no-imu",
                          field="--modes", value=text,
                          expected="at least one of interp, zoh, diag, local, riccati, interp-no-imu")  # fmt: skip
    return modes


def _check_workers(workers: int | None) -> None:
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}", field="--workers", value=workers,
                          expected="an integer >= 1")  # fmt: skip


def _progress() -> Progress:
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TextColumn("{task.fields[last]}"), console=console)  # fmt: skip


def _last_run(rec: dict) -> str:
    if rec["aborted"]:
        status = "ABORT"
    elif "att_err_deg" in rec:
        status = f"{rec['att_err_deg']['p50']:.3f} deg"
    else:
        status = f"{rec['pos_err_mm']['p50']:.2f} mm"
    what = f"Kp={rec['kp']:g}" if rec["controller"] == "id" else f"{rec['controller']} {rec['controller_rate_hz']:g} Hz"
    return f"last: {what} {rec['mode']} {status}"


def run_with_progress(configs: list[RunConfig], workers: int | None, label: str):
    _check_workers(workers)
    with _progress() as progress:
        task = progress.add_task(label, total=len(configs), last="")
        return run_many(configs, workers=workers,
                        on_done=lambda result: progress.update(task, advance=1, last=_last_run(result.record)))


def records_with_progress(configs: list[RunConfig], workers: int | None, label: str, cluster: str | None = None,
                          json_path: str | None = None) -> list[dict]:  # fmt: skip
    """The runs' records, on the process pool or a Dask cluster (--cluster), with a journal beside --json
    (dispatch.py): a sweep interrupted and started again runs only what had not finished."""
    _check_workers(workers)
    spec = parse_cluster(cluster) if cluster else None
    journal = Journal(journal_path(json_path)) if json_path else None
    if spec is not None:
        console.print(f"runs on {spec.describe()}")
    with _progress() as progress:
        task = progress.add_task(label, total=len(configs), last="")
        restored = [0]

        def done(record: dict, from_journal: bool) -> None:
            restored[0] += from_journal
            progress.update(task, advance=1, last="(from the journal)" if from_journal else _last_run(record))

        try:
            records = run_records(configs, workers=workers, cluster=spec, journal=journal, on_done=done)
        except KeyboardInterrupt:
            if journal is not None and journal.path.exists():
                console.print(f"interrupted: the finished runs are kept in {journal.path}; the same command "
                              "resumes from them")  # fmt: skip
            raise
    if restored[0]:
        console.print(f"resumed: {restored[0]} of {len(configs)} runs taken from {journal.path}")
    return records


def print_table(records: list[dict], title: str, extra_cols: tuple[str, ...] = ()) -> None:
    if records and all("att_err_deg" in r for r in records):
        return print_stand_table(records, title, extra_cols)
    table = Table(title=title)
    for col in ("Kp", "mode", *extra_cols, "pos p50 [mm]", "pos p5–p95 [mm]", "vel p5–p95 [m/s]", "vib [rad/s]", "aborted"):
        table.add_column(col, justify="right", no_wrap=True)
    for rec in records:
        pe, ve = rec["pos_err_mm"], rec["vel_err"]
        aborted = "no"
        if rec["aborted"]:
            reasons = rec["abort_reason"].split(": ")[-1]
            aborted = f"at {rec['abort_time_s']:.2f} s ({reasons})"
        table.add_row(
            "–" if rec.get("controller") == "rl" else f"{rec['kp']:g}", rec["mode"], *[f"{rec.get(c, ''):g}" if isinstance(rec.get(c), float) else str(rec.get(c, "")) for c in extra_cols],
            f"{pe['p50']:.2f}", f"{pe['p5']:.2f}–{pe['p95']:.2f}", f"{ve['p5']:.3f}–{ve['p95']:.3f}",
            f"{rec['vibration']:.2g}", aborted,
        )  # fmt: skip
    show_table(table, width_off_terminal=140)


def print_stand_table(records: list[dict], title: str, extra_cols: tuple[str, ...] = ()) -> None:
    """A floating robot's runs: base attitude error, the IMU's own error, feet, contact changes under a law."""
    table = Table(title=title)
    for col in ("Kp", "rate [Hz]", "mode", *extra_cols, "att p50 [deg]", "att p5–p95 [deg]", "IMU err p50 [deg]",
                "feet lifted / slipped", "laws, contact changed", "vib [rad/s]", "aborted"):
        table.add_column(col, justify="right", no_wrap=True)
    for rec in records:
        att = rec["att_err_deg"]
        aborted = f"at {rec['abort_time_s']:.2f} s ({rec['abort_reason'].split(': ')[-1]})" if rec["aborted"] else "no"
        table.add_row(f"{rec['kp']:g}", f"{rec['controller_rate_hz']:g}", rec["mode"],
                      *[str(rec.get(c, "")) for c in extra_cols],
                      f"{att['p50']:.3f}", f"{att['p5']:.3f}–{att['p95']:.3f}", f"{rec['imu_att_err_deg']['p50']:.3f}",
                      f"{rec['feet_lifted']} / {rec['feet_slipped']}",
                      f"{rec['laws_contact_changed']} of {rec['laws_judged']}", f"{rec['vibration']:.2g}", aborted)  # fmt: skip
    show_table(table, width_off_terminal=160)


def cmd_experiment_id(args) -> int:
    kps = parse_floats(args.kp, "--kp")
    modes = parse_modes(args.mode)
    base = run_config_from_args(args)
    configs = sweep_configs(base, kps, modes)  # validates every Kp and mode before any run
    results = run_with_progress(configs, args.workers, f"ID sweep, {len(configs)} runs of {base.duration_s:g} s")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig2 = figures.position_error_vs_kp(results, out / "fig2_position_error_vs_kp.png")
    fig3 = figures.velocity_error_over_time(results, args.fig3_kp, out / f"fig3_velocity_error_kp{args.fig3_kp:g}.png")
    records = [r.record for r in results]
    # Also show Fig. 3 at the lowest swept gain where zoh lost stability, wherever that lies.
    onset = first_unstable_kp(records)
    fig3_onset = None
    if onset is not None and onset != args.fig3_kp:
        fig3_onset = figures.velocity_error_over_time(results, onset, out / f"fig3_velocity_error_kp{onset:g}.png")
    run_figs = run_figures(results, args.fig3_kp, base, out)
    print_table(records, f"ID experiment, {base.robot_file.name}, {base.profile.name} profile, {base.duration_s:g} s per run")
    payload = {"experiment": "id", "robot": base.robot_file.name, "profile": base.profile.name, "runs": records,
               "zoh_unstable_from_kp": onset,
               "figures": [str(p) for p in (fig2, fig3, fig3_onset, *run_figs) if p is not None]}  # fmt: skip
    if args.json:
        _write_json(args.json, payload)
    console.print(f"figures in {out}/")
    return 0


def cmd_experiment_run(args) -> int:
    """Any controller (built-in or 'package.module:Class'), a Kp and mode sweep on the foot circle: table and JSON."""
    kps = parse_floats(args.kp, "--kp")
    modes = parse_modes(args.mode)
    base = run_config_from_args(args)
    configs = sweep_configs(base, kps, modes)  # validates every run, and imports the controller, before any runs
    label = f"{base.controller}, {len(configs)} runs of {base.duration_s:g} s"
    records = [r.record for r in run_with_progress(configs, args.workers, label)]
    title = f"controller {base.controller}, {base.profile.name} profile, {base.duration_s:g} s per run"
    print_table(records, title, extra_cols=("jacobian_source",))
    if args.json:
        _write_json(args.json, {"experiment": "run", "robot": base.robot_file.name, "controller": base.controller,
                                "profile": base.profile.name,
                                "runs": records})  # fmt: skip
    return 0


def cmd_experiment_rl(args) -> int:
    """The learned policy on the hardware profile, zoh against interp: paper Fig. 4 and the ID experiment's JSON."""
    import dataclasses

    modes = parse_modes(args.mode)
    base = run_config_from_args(args, controller="rl")
    configs = [dataclasses.replace(base, mode=m) for m in modes]  # each validated on construction
    results = run_with_progress(configs, args.workers, f"RL policy, {len(configs)} runs of {base.duration_s:g} s")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for r in results:
        r.record["policy"] = str(base.policy_path)
        r.record["controller_rate_hz"] = base.controller_rate_hz
    fig4 = figures.foot_speed_over_time(results, out / "fig4_foot_velocity.png",
                                        f"Learned policy at {base.controller_rate_hz:g} Hz, {base.profile.name} profile")  # fmt: skip
    run_figs = run_figures(results, base.kp, base, out)
    records = [r.record for r in results]
    print_table(records, f"RL policy {base.policy_path}, {base.profile.name} profile, {base.duration_s:g} s per run")
    payload = {"experiment": "rl", "profile": base.profile.name, "policy": str(base.policy_path), "runs": records,
               "figures": [str(p) for p in (fig4, *run_figs)]}  # fmt: skip
    if args.json:
        _write_json(args.json, payload)
    console.print(f"figures in {out}/")
    return 0


def run_figures(results, kp: float, base, out: pathlib.Path) -> list[pathlib.Path]:
    """The same per-run figures `vhfi plot` draws from a recording, for the interp run at kp (else the first)."""
    from vhfi.dynamics.reference import CircleReference
    from vhfi.nodes.cli.run_plots import RunLog, write_run_figures

    chosen = [r for r in results if r.record["mode"] == "interp" and abs(r.record["kp"] - kp) < 1e-9] or results[:1]
    if not chosen:
        return []
    r = chosen[0]
    references = CircleReference.for_task_frames(base.robot_file, base.radius_m, base.frequency_hz, base.plane)
    title = f"{base.robot_file.name} in-process, Kp {r.record['kp']:g}, {r.record['mode']}"
    log = RunLog.from_trajectory(r.trajectory, references, title, base.robot_file)
    return write_run_figures(log, out / f"run_kp{r.record['kp']:g}_{r.record['mode']}")


# Vibration [rad/s] above which a run shakes. Measured on the hardware profile (docs/results.md): a
# stable zoh run reads 0.003–0.017, interp 0.0001–0.002, a shaking zoh run 0.15–0.95.
SHAKING_VIBRATION_RAD_S = 0.05


def tracks(record: dict) -> bool:
    """A run that ended without an abort and did not shake (vibration at most SHAKING_VIBRATION_RAD_S)."""
    return not record["aborted"] and record["vibration"] <= SHAKING_VIBRATION_RAD_S


def first_unstable_kp(records: list[dict]) -> float | None:
    """Lowest Kp where zoh aborted or shook (vibration above SHAKING_VIBRATION_RAD_S)."""
    for rec in sorted((r for r in records if r["mode"] == "zoh"), key=lambda r: r["kp"]):
        if not tracks(rec):
            return rec["kp"]
    return None


# The estimated parameters and the values the sensitivity sweep visits.
SENSITIVITY = {
    "belt_stiffness_nm_per_rad": (50.0, 150.0, 500.0, 2000.0),
    "coulomb_nm": (0.0, 0.02, 0.06),
    "velocity_cutoff_hz": (250.0, 1000.0, 4000.0),
    "latency_ticks": (8, 40, 120),
}


def sensitivity_configs(base: RunConfig, kps, modes) -> list[tuple[str, float, RunConfig]]:
    """One parameter changed at a time (the robot's others kept), at every Kp and mode."""
    return [(name, value, c) for name, values in SENSITIVITY.items() for value in values
            for c in sweep_configs(with_setting(base, name, value), kps, modes)]  # fmt: skip


def cmd_experiment_sensitivity(args) -> int:
    kps = parse_floats(args.kp, "--kp")
    modes = parse_modes(args.mode)
    triples = sensitivity_configs(run_config_from_args(args), kps, modes)
    results = run_with_progress([c for _, _, c in triples], args.workers, f"sensitivity, {len(triples)} runs")
    records = []
    for (name, value, _), result in zip(triples, results):
        rec = dict(result.record, parameter=name, value=value)
        records.append(rec)
    for name in SENSITIVITY:
        print_table([r for r in records if r["parameter"] == name], f"sensitivity to {name}", ("value",))
    if args.json:
        _write_json(args.json, {"experiment": "sensitivity", "runs": records})
    return 0


def _json_safe(value):
    """NaN (no samples, e.g. a run aborted before settling) becomes null: JSON has no NaN."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def finish(args, payload: dict, figure: pathlib.Path) -> int:
    """An experiment's end: its JSON where --json asks (then a sweep's journal is done with), and where its
    figure is."""
    if args.json:
        _write_json(args.json, payload)
        Journal(journal_path(args.json)).remove()
    console.print(f"figure in {figure}")
    return 0


def _write_json(path: str, payload: dict) -> None:
    p = pathlib.Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(_json_safe(payload), indent=2, allow_nan=False))
    console.print(f"wrote {p}")
