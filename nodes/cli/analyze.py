"""`vhfi analyze`: the stability boundary predicted by the closed loop's linear model (dynamics/closed_loop.py),
for the grid `vhfi experiment map` simulates, and the two side by side with --compare MAP.json."""

from __future__ import annotations

import json
import pathlib

from vhfi.dynamics.closed_loop import controller_jacobian, linear_plant, predict
from vhfi.dynamics.controllers.factory import make_controller
from vhfi.dynamics.errors import ConfigError
from vhfi.nodes.cli.experiment import console, finish
from vhfi.nodes.cli.experiment_map import boundaries, boundary_figure, grid_from_args, map_configs, print_boundaries

RELATIVE_AGREEMENT = 0.3  # predicted and simulated boundaries agree within one grid step or 30 %
# What the controller's A does not depend on: the board, the ring, the link and the plant (its own model).
TIMING_FIELDS = ("latency_ticks", "decimation", "hop_ticks", "velocity_filter", "velocity_cutoff_hz", "profile",
                 "duration_s", "settle_s", "lockstep_law_wait_s", "safety", "time_term")  # fmt: skip


def cmd_analyze(args) -> int:
    base, axes, kps, modes = grid_from_args(args, "analyze")
    kps = sorted(kps)
    compare = _read_map(args.compare, base, axes, kps, modes) if args.compare else None
    predictions = []
    plants, jacobians = {}, {}
    for setting, cfg in map_configs(base, axes, kps, modes):
        plant_key = (cfg.robot, repr(cfg.profile), cfg.urdf_path)
        if plant_key not in plants:
            plants[plant_key] = linear_plant(cfg)
        controller_key = repr(cfg.replace(**{f: getattr(base, f) for f in TIMING_FIELDS}))
        if controller_key not in jacobians:
            jacobians[controller_key] = controller_jacobian(make_controller(cfg), cfg)
        verdict = predict(cfg, plants[plant_key], jacobians[controller_key])
        predictions.append({**setting, "kp": cfg.kp, "mode": cfg.mode, "spectral_radius": verdict.spectral_radius,
                            "stable": verdict.stable})  # fmt: skip
    found = boundaries([({n: p[n] for n, _ in axes}, p) for p in predictions], kps, modes, holds=lambda p: p["stable"])
    print_boundaries(found, [name for name, _ in axes], modes, title="largest Kp predicted stable [1/s^2]")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    figure = boundary_figure(found, axes, kps, modes, out / "predicted_map.png", what="is predicted stable")
    payload = {"experiment": "analyze", "robot": base.robot_file.name, "profile": base.profile.name,
               "controller": base.controller, "axes": {name: values for name, values in axes}, "kps": kps,
               "modes": modes, "boundaries": found, "predictions": predictions, "figures": [str(figure)]}  # fmt: skip
    if compare is not None:
        payload["comparison"] = comparison(found, compare, [name for name, _ in axes], kps)
        _print_comparison(payload["comparison"], [name for name, _ in axes])
    return finish(args, payload, figure)


def _read_map(path: str, base, axes, kps, modes) -> list[dict]:
    """A map's boundaries, checked to be for this robot, profile, controller and grid."""
    try:
        data = json.loads(pathlib.Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f"--compare {path}: cannot read a map's JSON ({exc})", field="--compare", value=path,
                          expected="the --json of `vhfi experiment map`") from None  # fmt: skip
    if data.get("experiment") != "map":
        raise ConfigError(f"--compare {path}: not the JSON of `vhfi experiment map`", field="--compare", value=path,
                          expected="a map's JSON")  # fmt: skip
    ours = {"robot": base.robot_file.name, "profile": base.profile.name, "controller": base.controller}
    differ = {k: (data.get(k), v) for k, v in ours.items() if data.get(k) != v}
    if differ:
        raise ConfigError(f"--compare {path}: the map ran another setup: "
                          + ", ".join(f"{k} {theirs!r} there, {mine!r} here" for k, (theirs, mine) in differ.items()),
                          field="--compare", value=path, expected="a map of the same robot, profile and controller")  # fmt: skip
    grid = ({n: v for n, v in axes}, kps, modes)
    theirs = (data["axes"], sorted(data["kps"]), data["modes"])
    if theirs != grid:
        raise ConfigError(f"--compare {path}: its grid (axes {theirs[0]}, kps {theirs[1]}, modes {theirs[2]}) is "
                          f"not this one (axes {grid[0]}, kps {grid[1]}, modes {grid[2]}): give analyze the map's "
                          "--axis, --kp and --modes", field="--compare", value=path, expected="the same grid")  # fmt: skip
    return data["boundaries"]


def agrees(predicted, simulated, kps) -> bool:
    """Within one grid step (None: below the smallest Kp, one step under it) or 30 %."""
    if predicted == simulated:
        return True
    step = {None: -1, **{kp: i for i, kp in enumerate(kps)}}
    if abs(step[predicted] - step[simulated]) <= 1:
        return True
    return None not in (predicted, simulated) and abs(predicted - simulated) <= RELATIVE_AGREEMENT * simulated


def comparison(predicted: list[dict], simulated: list[dict], axis_names: list[str], kps) -> list[dict]:
    out = []
    for p in predicted:
        key = {n: p[n] for n in axis_names}
        sim = next(s for s in simulated if s["mode"] == p["mode"] and all(s[n] == v for n, v in key.items()))
        out.append({**key, "mode": p["mode"], "predicted_kp": p["max_stable_kp"], "simulated_kp": sim["max_stable_kp"],
                    "agrees": agrees(p["max_stable_kp"], sim["max_stable_kp"], kps)})  # fmt: skip
    return out


def _print_comparison(rows: list[dict], axis_names: list[str]) -> None:
    from rich.table import Table

    from vhfi.nodes.cli.tables import show_table

    table = Table(title="largest Kp: predicted by the linear model against simulated [1/s^2]")
    for col in (*axis_names, "mode", "predicted", "simulated", "agrees"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(*(str(r[n]) for n in axis_names), r["mode"],
                      *("none" if r[k] is None else f"{r[k]:g}" for k in ("predicted_kp", "simulated_kp")),
                      "yes" if r["agrees"] else "NO")  # fmt: skip
    show_table(table, width=140)
    matched = sum(r["agrees"] for r in rows)
    console.print(f"{matched} of {len(rows)} boundaries agree within one grid step or {RELATIVE_AGREEMENT:.0%}")
