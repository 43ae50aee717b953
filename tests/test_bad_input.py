"""Bad input at every boundary gets a clear error naming what was wrong; no deep tracebacks."""

from __future__ import annotations

import numpy as np
import pytest

from vhfi.boards.config import FirmwareConfig, FirmwareConfigError
from vhfi.dynamics.errors import ConfigError, ModelError
from vhfi.dynamics.linearizer import LinearizationRejected, Linearizer, output_problem
from vhfi.dynamics.robot import BoardMap, find_bolt_urdf
from vhfi.dynamics.run_config import RunConfig
from vhfi.nodes.cli.main import main

BOLT_MAP = ((0, 3), (1, 2), (4, 5))


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["--kp", "nan"], "--kp must hold finite numbers"),
        (["--kp", "500,abc"], "--kp must be a comma-separated list"),
        (["--kp", "-5"], "kp must be a finite number > 0"),
        (["--modes", "zoh,fast"], "unknown mode 'fast'; valid modes: interp, zoh, diag"),
        (["--decimation", "7"], "decimation D=7 does not divide the 40000 Hz tick"),
        (["--board-map", "FL_HAA,FR_XXX;FL_HFE,FL_KFE;FR_HFE,FR_KFE"], "unknown joint 'FR_XXX'; valid joints: FL_HAA"),
        (["--board-map", "FL_HAA,FR_HAA;FL_HFE,FL_KFE"], "board map must cover each joint exactly once"),
        (["--urdf", "/nonexistent/bolt.urdf"], "URDF not found at /nonexistent/bolt.urdf"),
        (["--kd-rule", "fast"], "unknown kd_rule 'fast'; valid: paper, critical"),
        (["--profile", "real"], "unknown plant profile 'real'; valid profiles: hardware, nominal"),
        (["--velocity-filter", "kalman"], "velocity_filter 'kalman' unknown; valid: lpf, diff"),
        (["--latency-ticks", "0"], "host-link latency L must be an integer >= 1"),
    ],
)
def test_cli_rejects_bad_experiment_options(argv, expected, capsys, tmp_path):
    code = main(["experiment", "id", "--duration", "0.1", "--out", str(tmp_path), *argv])
    err = capsys.readouterr().err
    assert code == 2
    assert expected in err
    assert "Traceback" not in err


def test_unknown_board_is_named():
    from vhfi.boards.bank import BoardBank

    bank = BoardBank(FirmwareConfig(joint_index=BOLT_MAP))
    with pytest.raises(FirmwareConfigError, match=r"unknown board 3; valid boards: 0\.\.2"):
        bank.request_arm(3)
    with pytest.raises(ConfigError, match=r"unknown board 5; valid boards: 0\.\.2"):
        BoardMap().joint_indices(5)


def test_non_finite_gain_is_rejected():
    with pytest.raises(ConfigError, match="kp must be a finite number > 0"):
        RunConfig(kp=float("inf"))


def test_feedback_rate_must_divide_40khz():
    with pytest.raises(FirmwareConfigError, match="D=3 does not divide"):
        FirmwareConfig(joint_index=BOLT_MAP, decimation=3)
    assert FirmwareConfig(joint_index=BOLT_MAP, decimation=4).feedback_hz == 10_000


def test_missing_urdf_is_a_model_error():
    with pytest.raises(ModelError, match="URDF not found"):
        find_bolt_urdf("/no/such/file.urdf")


def test_linearizer_rejects_non_finite_and_misshapen_output():
    # The format is the wire's check (output_problem before the wire, or in place of it); the linearizer counts it.
    lin = Linearizer(BOLT_MAP, "interp", 40)
    x, tau, A = np.zeros(12), np.zeros(6), np.zeros((6, 12))
    assert "NaN or inf" in output_problem(x, tau, np.full((6, 12), np.nan), 6)
    assert "expected x (12,)" in output_problem(np.zeros(11), tau, A, 6)
    assert output_problem(x, tau, A, 6) is None
    with pytest.raises(LinearizationRejected, match="above the sanity bound"):
        lin.build(x, tau, np.full((6, 12), 2e6), 0)
    assert lin.rejected == 1
    assert len(lin.build(x, tau, A, 0)) == 3
