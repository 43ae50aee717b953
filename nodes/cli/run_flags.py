"""The experiment commands' run flags, generated from RunConfig's fields (dynamics/run_options.py).

A flag left out means RunConfig's own default: argparse holds None, and the config is built without that
keyword, so a default is written once, on the field. A command may set its own defaults (`experiment rl`
runs at 200 Hz) or fix a field (the controller of `experiment rl` is "rl").
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Mapping
from typing import Any

from vhfi.dynamics.run_config import RunConfig
from vhfi.dynamics.run_options import RunOption, run_options

# Sweeps: an experiment runs one RunConfig per (Kp, mode) pair, so these two flags take comma lists and their
# defaults are the sweep's, not one run's; the commands parse them (experiment.parse_floats, parse_modes) and
# set the fields one run at a time (inprocess.experiment.sweep_configs). Every other flag is one field's value.
SWEEP_DEFAULTS = {"kp": "100,200,500,1000,2000,5000", "mode": "zoh,interp"}
SWEEP_HELP = {"kp": "comma-separated Kp values [1/s^2]", "mode": "comma-separated linearizer modes: interp, zoh, diag, local, riccati (mpc only), "
                                 "interp-no-imu (a floating robot only)"}


def add_run_flags(parser: argparse.ArgumentParser, *, exclude: Iterable[str] = (), required: Iterable[str] = (),
                  defaults: Mapping[str, Any] | None = None) -> None:  # fmt: skip
    """One flag per RunConfig field (dest: the field's name), except those the command fixes (exclude)."""
    excluded, needed, defaults = set(exclude), set(required), dict(defaults or {})
    for opt in run_options(RunConfig):
        if opt.name in excluded:
            continue
        metavar = opt.flag[2:].upper().replace("-", "_")
        if opt.name in SWEEP_DEFAULTS:
            default = defaults.pop(opt.name, SWEEP_DEFAULTS[opt.name])
            parser.add_argument(opt.flag, dest=opt.name, default=default, metavar=metavar,
                                help=f"{SWEEP_HELP[opt.name]} (default: {default})")  # fmt: skip
            continue
        own = defaults.pop(opt.name, None)
        parser.add_argument(opt.flag, dest=opt.name, type=_argparse_type(opt), default=own, metavar=metavar,
                            required=opt.name in needed, help=opt.help_text(own))  # fmt: skip
    if defaults:
        raise TypeError(f"defaults for no run flag: {sorted(defaults)}")


def run_config_from_args(args: argparse.Namespace, **fixed: Any) -> RunConfig:
    """The RunConfig of the flags given (sweep fields at RunConfig's default: sweep_configs sets them)."""
    kwargs = {}
    for opt in run_options(RunConfig):
        value = getattr(args, opt.name, None)
        if opt.name in SWEEP_DEFAULTS or opt.name in fixed or value is None:
            continue
        kwargs[opt.name] = opt.from_cli(value) if isinstance(value, str) else value
    return RunConfig(**kwargs, **fixed)


def _argparse_type(opt: RunOption):
    """Scalars convert in argparse (a bad number is a usage error); nested fields parse in RunConfig's terms."""
    if opt.spec.parse is not None:
        return str
    return opt.cli_type
