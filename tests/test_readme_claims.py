"""What README.md and docs/architecture.md promise about `vhfi experiment id` and the executor, checked as stated."""

from __future__ import annotations

import json
import pathlib
import re

import numpy as np
import pytest

from vhfi.dynamics.controllers.factory import make_controller
from vhfi.dynamics.inprocess.executor import InProcessExecutor
from vhfi.dynamics.parameters import ActuatorParams
from vhfi.dynamics.run_config import RunConfig
from vhfi.nodes.cli.main import main

REPO = pathlib.Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()


def readme_list_after(heading: str) -> list[str]:
    """The backticked names of the bullet list that follows `heading` in README.md."""
    block = README.split(heading, 1)[1].split("\n\n", 1)[0]
    names = [re.findall(r"`([^`]+)`", line) for line in block.splitlines() if line.startswith("- ")]
    return [name for line in names for name in line if re.fullmatch(r"[a-z_0-9]+", name)]


@pytest.fixture(scope="module")
def experiment_id(tmp_path_factory):
    out = tmp_path_factory.mktemp("experiment-id")
    json_path = out / "results.json"
    argv = ["experiment", "id", "--kp", "500", "--modes", "zoh,interp", "--duration", "0.3", "--workers", "1",
            "--out", str(out), "--json", str(json_path)]  # fmt: skip
    assert main(argv) == 0
    return out, json.loads(json_path.read_text())


def test_each_record_holds_the_fields_the_readme_lists(experiment_id):
    _, payload = experiment_id
    fields = readme_list_after("Each run's record in the JSON holds:")
    assert len(fields) >= 8, f"README's field list was not found or shrank: {fields}"
    for record in payload["runs"]:
        missing = [f for f in fields if f not in record]
        assert not missing, f"README lists {missing}, which the record lacks: {sorted(record)}"
        for spread in ("pos_err_mm", "vel_err"):  # "as {p5, p50, p95}"
            assert sorted(record[spread]) == ["p5", "p50", "p95"]


def test_records_are_the_runs_themselves(experiment_id):
    """The JSON's fingerprint is the in-process run of the same config, not a placeholder."""
    _, payload = experiment_id
    for record in payload["runs"]:
        cfg = RunConfig(kp=record["kp"], mode=record["mode"], duration_s=0.3, settle_s=0.075)
        assert record["profile"] == "hardware"  # the README's default profile
        assert record["trajectory_sha256"] == InProcessExecutor(cfg).run().sha256()


def test_the_figures_the_readme_names_are_written(experiment_id):
    out, payload = experiment_id
    for name in ("fig2_position_error_vs_kp.png", "fig3_velocity_error_kp500.png"):
        png = out / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f"{name} is not a PNG"
        assert str(png) in payload["figures"]


def test_help_lists_every_knob_the_readme_names(capsys):
    with pytest.raises(SystemExit):
        main(["experiment", "id", "--help"])
    text = capsys.readouterr().out
    for flag in ("--profile", "--kd-rule", "--latency-ticks", "--decimation", "--velocity-filter",
                 "--velocity-cutoff-hz", "--radius", "--frequency", "--plane", "--board-map"):  # fmt: skip
        assert flag in text, f"`vhfi experiment id --help` does not list {flag}"


def test_controller_sees_only_what_the_boards_published():
    """docs/architecture.md: quantized positions and filtered velocities, never the plant's true state."""
    cfg = RunConfig(kp=1000.0, duration_s=0.1, settle_s=0.0)
    inner = make_controller(cfg)
    seen: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    class Spy:
        rate_hz = inner.rate_hz

        def evaluate(self, t_s, x):
            seen.append((x.copy(), ex.plant.q_link_rad.copy(), ex.plant.v_link_rad_s.copy()))
            return inner.evaluate(t_s, x)

    ex = InProcessExecutor(cfg, controller=Spy())
    ex.run()
    assert len(seen) == 51  # ticks 0, 80, ..., 4000
    quantum_rad = ActuatorParams().encoder_rad_per_count
    n = 6
    for x, q_true, v_true in seen[1:]:
        counts = x[:n] / quantum_rad
        np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)  # whole encoder counts
        assert not np.array_equal(x[:n], q_true)
        assert not np.array_equal(x[n:], v_true)
