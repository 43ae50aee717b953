"""deploy/bolt-hot-loops.toml: the plant and the boards alone, T_hot of docs/fleet.md's two-core model."""

from __future__ import annotations

import pathlib
import tomllib

import pytest

from vhfi.nodes.cli.bench import command_path_stall

from .fleet_helpers import run_shipped_fleet

DEPLOY = pathlib.Path(__file__).resolve().parents[1] / "deploy"


def test_the_hot_loops_fleet_is_bolt_id_without_its_command_path():
    """The two-core check compares the two files' runs: they must differ by the command path alone."""
    hot, full = (tomllib.loads((DEPLOY / name).read_text()) for name in ("bolt-hot-loops.toml", "bolt-id.toml"))
    assert {**hot["fleet"], "name": full["fleet"]["name"]} == full["fleet"]
    assert {k: v for k, v in hot["run"].items() if k != "lockstep_law_wait_s"} == full["run"]
    assert hot["node"] == [n for n in full["node"] if n["kind"] not in ("controller", "linearizer")]


def test_the_hot_loops_fleet_runs_the_plant_and_unarmed_boards_alone(tmp_path):
    summary, _ = run_shipped_fleet(tmp_path, "bolt-hot-loops", [("duration_s = 2.0", "duration_s = 0.25")])
    assert summary["completed"], summary["events"]
    assert set(summary["cpu_s"]) == {"plant", "board0", "board1", "board2"}
    for name, board in summary["boards"].items():
        # Nobody commands them: each gave up its first law wait, once, and ticked on unarmed to the end.
        assert (board["mode"], board["laws_applied"], board["exit_reason"]) == ("idle", 0, "finished"), name
        assert board["health"]["law_waits_given_up"] == 1, (name, board["health"])
    split = summary["cpu_split_s"]
    # The boards still publish their BoardState (their communication threads: command path), with nobody to hear it.
    assert split["hot_loops"] > 0 and split["command_path"] > 0, split


def test_the_stall_is_the_share_of_the_command_path_s_cpu_the_run_grew_by():
    hot = {"run_wall_s": 1.0, "rtf": 2.0, "cpu_split_s": {"command_path": 0.5}}
    full = {"run_wall_s": 3.0, "cpu_split_s": {"command_path": 3.0}}
    got = command_path_stall(full, hot)
    assert got == {"fleet_hot_loops_wall_s": 1.0, "fleet_hot_loops_rtf": 2.0, "fleet_command_path_cpu_s": 2.5,
                   "fleet_command_path_stall": pytest.approx(0.8)}  # fmt: skip
    assert command_path_stall({**full, "cpu_split_s": {"command_path": 0.5}}, hot)["fleet_command_path_stall"] is None
    # A run that did not finish gives no figure, rather than one from a partial wall time.
    unfinished = command_path_stall(full, {**hot, "completed": False})
    assert unfinished["fleet_command_path_cpu_s"] is None and unfinished["fleet_command_path_stall"] is None
    assert command_path_stall({**full, "run_wall_s": None}, hot)["fleet_command_path_stall"] is None
