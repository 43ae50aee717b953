"""`vhfi experiment map`: the stability boundary, the largest Kp that still tracks, over a grid of settings.

An axis is a run option (a scalar RunConfig field: decimation, velocity_filter, velocity_cutoff_hz,
latency_ticks, controller_rate_hz, ...) or a plant parameter of the run's profile (belt_stiffness_nm_per_rad,
coulomb_nm, ...). Every setting of the axes' product runs at every Kp and mode; a run tracks when it ends
without an abort and its vibration stays at or under SHAKING_VIBRATION_RAD_S.
"""

from __future__ import annotations

import itertools
import pathlib

import numpy as np

from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.inprocess.experiment import profile_parameters, sweep_configs, with_setting
from vhfi.dynamics.run_config import RunConfig
from vhfi.dynamics.run_options import run_options
from vhfi.nodes.cli.experiment import (SHAKING_VIBRATION_RAD_S, console, finish, parse_floats, parse_modes,
                                       records_with_progress, tracks)  # fmt: skip
from vhfi.nodes.cli.run_flags import run_config_from_args

SWEPT_HERE = ("kp", "mode", "duration_s")  # the map's own axes and its run length are not grid axes


def scalar_options() -> dict[str, type]:
    """The RunConfig fields an axis may name, with the type of their values."""
    out = {}
    for opt in run_options(RunConfig):
        if opt.name in SWEPT_HERE or opt.spec.parse is not None:
            continue
        if isinstance(opt.default, (bool, int, float, str)):
            out[opt.name] = opt.cli_type
    return out


def parse_axis(text: str, base: RunConfig) -> tuple[str, list]:
    """'NAME=V1,V2,...' with NAME a run option or plant parameter; values typed as the field's."""
    name, sep, values_text = (part.strip() for part in text.partition("="))
    scalars, plant = scalar_options(), profile_parameters(base)
    valid = sorted(scalars) + sorted(plant)
    if not sep or not values_text:
        raise ConfigError(f"--axis {text!r}: expected NAME=V1,V2,...", field="--axis", value=text,
                          expected="NAME=V1,V2,... with NAME one of " + ", ".join(valid))  # fmt: skip
    if name not in scalars and name not in plant:
        raise ConfigError(f"--axis {name!r} is no sweepable run option or plant parameter; valid: {', '.join(valid)}",
                          field="--axis", value=name, expected="one of " + ", ".join(valid))  # fmt: skip
    kind = scalars[name] if name in scalars else type(getattr(getattr(base.profile, plant[name]), name))
    items = [v.strip() for v in values_text.split(",") if v.strip()]
    try:
        values = [kind(v) for v in items]  # int("2.5") and float("fast") fail here
    except ValueError:
        raise ConfigError(f"--axis {name}: {values_text!r} are not {kind.__name__} values", field="--axis",
                          value=values_text, expected=f"comma-separated {kind.__name__} values") from None  # fmt: skip
    if not values:
        raise ConfigError(f"--axis {name}: no values in {values_text!r}", field="--axis", value=values_text,
                          expected="at least one value")  # fmt: skip
    if len(set(values)) != len(values):
        raise ConfigError(f"--axis {name}: a value is given twice in {values_text!r}", field="--axis", value=values_text,
                          expected="distinct values")  # fmt: skip
    return name, values


def map_configs(base: RunConfig, axes: list[tuple[str, list]], kps, modes) -> list[tuple[dict, RunConfig]]:
    """(setting, config) for every setting of the axes' product, Kp and mode; each config validated here."""
    out = []
    # Run options first (a new profile or robot brings its own plant parameters), plant parameters last, so
    # that no axis's value is replaced by a later one's.
    plant = profile_parameters(base)
    for values in itertools.product(*(vals for _, vals in axes)):
        setting = dict(zip((name for name, _ in axes), values))
        cfg = base
        for name, value in sorted(setting.items(), key=lambda item: item[0] in plant):
            cfg = with_setting(cfg, name, value)
        out += [(setting, c) for c in sweep_configs(cfg, kps, modes)]
    return out


def boundaries(settings_and_records: list[tuple[dict, dict]], kps, modes, holds=tracks) -> list[dict]:
    """Per setting and mode: max_stable_kp, the largest Kp before the first that fails (ascending), or None.
    holds(record): whether a record passes (a run tracks; `vhfi analyze`: a prediction is stable)."""
    out, seen = [], []
    for setting, _ in settings_and_records:
        if setting not in seen:
            seen.append(setting)
    for setting in seen:
        for mode in modes:
            runs = {r["kp"]: r for s, r in settings_and_records if s == setting and r["mode"] == mode}
            stable = None
            for kp in sorted(kps):
                if not holds(runs[kp]):
                    break
                stable = kp
            out.append({**setting, "mode": mode, "max_stable_kp": stable})
    return out


def grid_from_args(args, command: str) -> tuple[RunConfig, list[tuple[str, list]], list[float], list[str]]:
    """(base config, axes, Kps, modes) of a map's flags (`vhfi experiment map`, `vhfi analyze`)."""
    kps = parse_floats(args.kp, "--kp")
    modes = parse_modes(args.mode)
    base = run_config_from_args(args)
    if not args.axis:
        raise ConfigError(f"{command} needs at least one --axis NAME=V1,V2,...", field="--axis", value=None,
                          expected="NAME=V1,V2,..., e.g. decimation=1,4,16")  # fmt: skip
    axes = [parse_axis(text, base) for text in args.axis]
    if len({name for name, _ in axes}) != len(axes):
        raise ConfigError("an --axis is given twice", field="--axis", value=args.axis, expected="distinct axes")
    for flag, values in (("--kp", kps), ("--modes", modes)):
        if len(set(values)) != len(values):
            raise ConfigError(f"{flag}: a value is given twice in {values}", field=flag, value=values,
                              expected="distinct values")  # fmt: skip
    return base, axes, kps, modes


def cmd_experiment_map(args) -> int:
    base, axes, kps, modes = grid_from_args(args, "experiment map")
    pairs = map_configs(base, axes, kps, modes)  # every run validated before the first starts
    runs = records_with_progress([c for _, c in pairs], args.workers, f"stability map, {len(pairs)} runs of "
                                 f"{base.duration_s:g} s", cluster=args.cluster, json_path=args.json)  # fmt: skip
    records = [dict(record, **setting) for (setting, _), record in zip(pairs, runs)]
    found = boundaries([(s, r) for (s, _), r in zip(pairs, records)], kps, modes)
    print_boundaries(found, [name for name, _ in axes], modes)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    figure = boundary_figure(found, axes, kps, modes, out / "stability_map.png")
    payload = {"experiment": "map", "robot": base.robot_file.name, "profile": base.profile.name,
               "controller": base.controller, "axes": {name: values for name, values in axes}, "kps": kps, "modes": modes,
               "shaking_vibration_rad_s": SHAKING_VIBRATION_RAD_S, "boundaries": found, "runs": records,
               "figures": [str(figure)]}  # fmt: skip
    return finish(args, payload, figure)


def print_boundaries(found: list[dict], axis_names: list[str], modes,
                      title: str = "largest Kp that tracks without abort or shaking [1/s^2]") -> None:  # fmt: skip
    from rich.table import Table

    from vhfi.nodes.cli.tables import show_table

    table = Table(title=title)
    for col in (*axis_names, *modes):
        table.add_column(col, justify="right")
    settings = []
    for b in found:
        key = tuple(b[n] for n in axis_names)
        if key not in settings:
            settings.append(key)
    for key in settings:
        row = {b["mode"]: b["max_stable_kp"] for b in found if tuple(b[n] for n in axis_names) == key}
        table.add_row(*(f"{v:g}" if isinstance(v, float) else str(v) for v in key),
                      *("none" if row[m] is None else f"{row[m]:g}" for m in modes))  # fmt: skip
    show_table(table, width=140)


def boundary_figure(found: list[dict], axes, kps, modes, path: pathlib.Path, what: str = "tracks") -> pathlib.Path:
    """One axis: the boundary against it, a line per mode. Two or more: a heat map per mode over the first two
    axes (the others at their first value)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vhfi.nodes.cli.figures import MODE_STYLE

    (name0, values0), *rest = axes
    if not rest:
        fig, ax = plt.subplots(figsize=(6.5, 4.2))
        for mode in modes:
            color, marker = MODE_STYLE.get(mode, ("k", "o"))
            ys = [next(b["max_stable_kp"] for b in found if b[name0] == v and b["mode"] == mode) for v in values0]
            ax.plot(range(len(values0)), [np.nan if y is None else y for y in ys], color=color, marker=marker,
                    label=mode)  # fmt: skip
        ax.set_xticks(range(len(values0)), [f"{v:g}" if isinstance(v, float) else str(v) for v in values0])
        if any(b["max_stable_kp"] is not None for b in found):  # a log axis needs one value; none: an empty plot
            ax.set_yscale("log")
        ax.set_xlabel(name0)
        ax.set_ylabel(f"largest Kp that {what} [1/s²] (missing: none)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    else:
        name1, values1 = rest[0]
        others = {n: v[0] for n, v in rest[1:]}
        fig, axs = plt.subplots(1, len(modes), figsize=(4.5 * len(modes), 4.0), squeeze=False)
        for ax, mode in zip(axs[0], modes):
            grid = np.full((len(values1), len(values0)), np.nan)
            for b in found:
                if b["mode"] == mode and all(b[n] == v for n, v in others.items()) and b["max_stable_kp"] is not None:
                    grid[values1.index(b[name1]), values0.index(b[name0])] = np.log10(b["max_stable_kp"])
            image = ax.imshow(grid, origin="lower", cmap="viridis", aspect="auto",
                              vmin=np.log10(min(kps)), vmax=np.log10(max(kps)))  # one scale for every mode
            for (row, col), value in np.ndenumerate(grid):
                ax.text(col, row, "none" if np.isnan(value) else f"{10 ** value:g}", ha="center", va="center",
                        fontsize=7, color="k" if np.isnan(value) else "w")  # a blank cell is white  # fmt: skip
            ax.set_xticks(range(len(values0)), [str(v) for v in values0])
            ax.set_yticks(range(len(values1)), [str(v) for v in values1])
            ax.set_xlabel(name0)
            ax.set_ylabel(name1)
            ax.set_title(f"{mode}: log10 of the largest Kp that {what} (blank: none)", fontsize=8)
            fig.colorbar(image, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
