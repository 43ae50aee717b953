"""The CLI's tables print their units: "[mm]" or "[s]" in a header is text, not one of rich's style tags (a
bracket that opens on a lowercase letter is one, to rich)."""

from __future__ import annotations

from vhfi.nodes.cli.experiment import print_table


def test_the_experiment_table_prints_its_units(capsys):
    record = {"kp": 1000.0, "mode": "interp", "pos_err_mm": {"p50": 1.5, "p5": 1.0, "p95": 2.0},
              "vel_err": {"p5": 0.01, "p50": 0.02, "p95": 0.03}, "vibration": 0.5, "aborted": False}  # fmt: skip
    print_table([record], "a sweep")
    out = capsys.readouterr().out
    assert all(unit in out for unit in ("pos p50 [mm]", "vel p5–p95 [m/s]", "vib [rad/s]")), out
