"""RunConfig is the one source of the run options: every field is a CLI flag of the experiment commands and a
key of a fleet file's [run] table, generated from it, with its defaults and nowhere else."""

from __future__ import annotations

import argparse
import dataclasses
import pathlib

import pytest

from vhfi.dynamics.errors import ConfigError, UnknownKeysError
from vhfi.dynamics.robot import find_bolt_urdf
from vhfi.dynamics.run_config import RunConfig, default_settle_s
from vhfi.dynamics.run_options import run_options
from vhfi.nodes.cli.main import ID_FIXED, MPC_FIXED, STAND_ONLY, build_parser
from vhfi.nodes.cli.run_flags import SWEEP_DEFAULTS, add_run_flags, run_config_from_args
from vhfi.nodes.context import run_config_from_table
from vhfi.nodes.fleet.spec import load_fleet, thaw

REPO = pathlib.Path(__file__).resolve().parents[1]
OPTIONS = run_options(RunConfig)
# The one field a [run] table may not set: the fleet file gives it once, as [fleet] duration_s.
NOT_RUN_KEYS = {"duration_s"}

# A value other than the default for every field, as a fleet file writes it and as a flag spells it.
SAMPLE_TABLE = {
    "robot": str(REPO / "tests" / "robots" / "bolt_twin.toml"),  # Bolt's joints under another name
    "controller": "tests.fakes.torque_only_controllers:LinearTorque",  # a user controller: it takes parameters
    "controller_params": {"gain": 2.0, "label": "a"},
    "kp": 1000.0,
    "kd_rule": "critical",
    "mode": "zoh",
    "profile": "nominal",
    "safety": {"law_timeout_s": 0.02, "safe_mode": "zero"},
    "board_map": "FL_HAA,FL_HFE;FL_KFE,FR_HAA;FR_HFE,FR_KFE",
    "controller_rate_hz": 250.0,
    "latency_ticks": 8,
    "decimation": 2,
    "hop_ticks": 2,
    "velocity_filter": "diff",
    "velocity_cutoff_hz": 250.0,
    "radius_m": 0.03,
    "frequency_hz": 0.5,
    "plane": "yz",
    "settle_s": 0.2,
    "urdf_path": str(find_bolt_urdf(None)),
    "policy_path": str(REPO / "policies" / "circle"),
    "lockstep_law_wait_s": 2.0,
    "time_term": True,
    "push": {"fz_n": 5.0, "start_s": 0.5, "duration_s": 0.02},
    "payload_kg": 0.1,
}
SAMPLE_FLAGS = {**{k: str(v).lower() if isinstance(v, bool) else str(v) for k, v in SAMPLE_TABLE.items()}, "safety": "law_timeout_s=0.02,safe_mode=zero",
                "controller_params": "gain=2.0,label=a", "push": "fz_n=5.0,start_s=0.5,duration_s=0.02"}
# The MPC's own parameters go with its controller only (RunConfig refuses them with another).
SAMPLE_MPC_TABLE = {"controller": "mpc", "mode": "riccati",
                    "mpc": {"horizon_nodes": 10, "frame_weight": 2000.0, "armature": False}}
SAMPLE_MPC_FLAGS = {"controller": "mpc", "mode": "riccati", "mpc": "horizon_nodes=10,frame_weight=2000,armature=false"}
# A floating robot's options go with it (and the attitude with its controller, stand).
SAMPLE_STAND_TABLE = {"robot": "solo12-ground", "controller": "stand", "mode": "interp-no-imu",
                      "attitude": {"axis": "pitch", "amplitude_rad": 0.1}, "imu": {"seed": 4, "dropout_s": 0.01}}
SAMPLE_STAND_FLAGS = {"robot": "solo12-ground", "controller": "stand", "mode": "interp-no-imu",
                      "attitude": "axis=pitch,amplitude_rad=0.1", "imu": "seed=4,dropout_s=0.01"}
DURATION_S = 1.5


def experiment_parser(command: str) -> argparse.ArgumentParser:
    """The real parser of `vhfi experiment <command>`, its generated flags filled in."""
    parser = build_parser()
    parser.parse_args(["experiment", command, *(["--policy", "p"] if command == "rl" else [])])
    sub = next(a for a in parser._subparsers._group_actions if a.dest == "command").choices["experiment"]
    cmd = next(a for a in sub._subparsers._group_actions if a.dest == "experiment").choices[command]
    return cmd


def test_every_field_is_declared_as_an_option_with_a_flag_and_a_run_key():
    assert [o.name for o in OPTIONS] == [f.name for f in dataclasses.fields(RunConfig)]
    # Each command has a flag for every field but those it fixes; the command itself names the controller.
    fixed = {"id": set(ID_FIXED), "sensitivity": set(ID_FIXED),
             "rl": {"controller", "controller_params", "mpc", *STAND_ONLY},
             "run": set(), "mpc": set(MPC_FIXED)}  # fmt: skip
    for command, fixed_here in fixed.items():
        flags = {a.dest: a.option_strings for a in experiment_parser(command)._actions}
        for opt in OPTIONS:
            if opt.name in fixed_here:
                assert opt.name not in flags, f"`vhfi experiment {command}` fixes {opt.name}, yet has {flags[opt.name]}"
            else:
                assert flags.get(opt.name) == [opt.flag], f"`vhfi experiment {command}` has no flag {opt.flag} for {opt.name}"
    assert {o.name for o in OPTIONS if not o.spec.run_key} == NOT_RUN_KEYS
    # Every field a [run] key may set has a sample, so a new field cannot slip past the next test.
    assert set(SAMPLE_TABLE) | set(SAMPLE_MPC_TABLE) | set(SAMPLE_STAND_TABLE) == {o.name for o in OPTIONS} - NOT_RUN_KEYS


def test_each_run_key_and_each_flag_sets_its_field_and_both_agree():
    from_table = RunConfig.from_table(SAMPLE_TABLE, DURATION_S)
    default = RunConfig(duration_s=DURATION_S)
    for name in SAMPLE_TABLE:
        assert getattr(from_table, name) != getattr(default, name), f"[run] {name} did not set the field"
    opts = {o.name: o for o in OPTIONS}
    argv = ["--duration", str(DURATION_S)]
    for name, text in SAMPLE_FLAGS.items():
        argv += [opts[name].flag, text]
    parser = argparse.ArgumentParser()
    add_run_flags(parser)
    args = parser.parse_args(argv)
    # kp and mode are sweeps on the command line: the commands set them one run at a time.
    sweep = {name: getattr(from_table, name) for name in SWEEP_DEFAULTS}
    assert run_config_from_args(args, **sweep) == from_table
    assert from_table.safety.law_timeout_s == 0.02 and from_table.profile.name == "nominal"


@pytest.mark.parametrize("table, flags", [(SAMPLE_MPC_TABLE, SAMPLE_MPC_FLAGS), (SAMPLE_STAND_TABLE, SAMPLE_STAND_FLAGS)],
                         ids=["mpc", "stand"])  # fmt: skip
def test_a_controllers_own_run_keys_and_flags_set_its_fields_and_agree(table, flags):
    from_table = RunConfig.from_table(table, DURATION_S)
    default = RunConfig(duration_s=DURATION_S)
    for name in table:
        assert getattr(from_table, name) != getattr(default, name), f"[run] {name} did not set the field"
    argv = ["--duration", str(DURATION_S)]
    opts = {o.name: o for o in OPTIONS}
    for name, text in flags.items():
        argv += [opts[name].flag, text]
    parser = argparse.ArgumentParser()
    add_run_flags(parser)
    args = parser.parse_args(argv)
    assert run_config_from_args(args, mode=table["mode"]) == from_table


@pytest.mark.parametrize("command, own", [("id", {}), ("rl", {"controller": "rl", "controller_rate_hz": 200.0}),
                                          ("sensitivity", {"duration_s": 2.0})])  # fmt: skip
def test_flag_defaults_are_run_config_defaults(command, own, monkeypatch):
    """A flag left out is RunConfig's default; only a command's own defaults differ, and --help shows them."""
    parser = experiment_parser(command)
    args = parser.parse_args(["--policy", str(REPO / "policies" / "circle")] if command == "rl" else [])
    fixed = {"controller": "rl"} if command == "rl" else {}
    cfg = run_config_from_args(args, **fixed)
    expected = RunConfig(**own, **({"policy_path": str(REPO / "policies" / "circle")} if command == "rl" else {}))
    assert cfg == expected
    helps = {a.dest: a.help for a in parser._actions}
    for opt in OPTIONS:
        if opt.name in SWEEP_DEFAULTS or opt.name not in helps or opt.name == "policy_path":
            continue
        shown = opt.spec.show(own[opt.name]) if opt.name in own else (
            opt.spec.default_text or opt.spec.show(opt.default))  # fmt: skip
        assert helps[opt.name].endswith(f"(default: {shown})"), (opt.name, helps[opt.name])


def test_settle_default_is_one_rule_for_the_library_the_cli_and_the_fleet_file():
    for duration_s in (0.3, 1.0, 2.0, 5.0):
        want = min(0.5, duration_s / 4)
        assert default_settle_s(duration_s) == want
        assert RunConfig(duration_s=duration_s).settle_window_s == want
        assert run_config_from_table({}, duration_s).settle_window_s == want
        parser = argparse.ArgumentParser()
        add_run_flags(parser)
        assert run_config_from_args(parser.parse_args(["--duration", str(duration_s)])).settle_window_s == want
        # The rule follows the duration through replace(), not a value resolved for the old one.
        assert RunConfig(duration_s=5.0).replace(duration_s=duration_s).settle_window_s == want
    assert RunConfig(duration_s=1.0, settle_s=0.1).settle_window_s == 0.1
    assert RunConfig(duration_s=1.0, settle_s=0.1).replace(duration_s=2.0).settle_window_s == 0.1  # given: kept


def test_an_unknown_run_key_names_every_valid_key():
    valid = [o.name for o in OPTIONS if o.spec.run_key]
    with pytest.raises(UnknownKeysError) as info:
        run_config_from_table({"kpp": 1000.0}, 2.0)
    err = info.value
    assert (err.where, err.unknown, err.valid) == ("[run]", ("kpp",), tuple(valid))
    assert str(err).startswith("[run] has unknown keys ['kpp']; valid keys: ")
    assert all(key in str(err) for key in valid)
    with pytest.raises(UnknownKeysError, match=r"\['duration_s'\]"):  # the fleet file sets it in [fleet]
        run_config_from_table({"duration_s": 2.0}, 2.0)
    with pytest.raises(UnknownKeysError, match=r"--safety has unknown keys \['timeout'\]"):
        RunConfig.from_table({"safety": "timeout=1"}, 2.0)
    with pytest.raises(ConfigError, match=r"\[run\] must be a table of run options, got list"):
        run_config_from_table(["kp"], 2.0)


@pytest.mark.parametrize("path", sorted((REPO / "deploy").glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_fleet_file_loads(path, monkeypatch):
    monkeypatch.chdir(REPO)  # bolt-rl.toml's policy_path is relative to where `vhfi fleet up` runs
    spec = load_fleet(str(path))
    cfg = run_config_from_table(thaw(spec.run), spec.duration_s)
    for key, value in thaw(spec.run).items():
        if key == "mpc":
            assert {k: getattr(cfg.mpc, k) for k in value} == value
        elif key not in ("profile", "safety", "board_map", "policy_path"):
            assert getattr(cfg, key) == value, key
