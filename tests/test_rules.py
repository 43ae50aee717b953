"""One family of value rules (schema/rules.py) behind every layer's validators, so the layers agree."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vhfi.boards.config import FirmwareConfig
from vhfi.dynamics.parameters import SafetyParams
from vhfi.dynamics.run_config import RunConfig
from vhfi.nodes.fleet.spec import FleetSpecError, loads_fleet
from vhfi.schema.checks import check_float, check_int
from vhfi.schema.errors import ConfigError, DecodeError
from vhfi.schema.rules import is_finite_positive, is_int, is_positive_int, is_real


def test_the_rules_take_numpy_numbers_and_refuse_bools_and_non_finite_values():
    assert is_int(3) and is_int(np.int64(3)) and not is_int(True) and not is_int(np.bool_(True)) and not is_int(3.0)
    assert is_real(2.5) and is_real(np.float32(2.5)) and not is_real(False) and not is_real("2.5")
    assert is_finite_positive(1e-9) and not is_finite_positive(0.0) and not is_finite_positive(math.inf)
    assert not is_finite_positive(math.nan) and not is_finite_positive(True)
    assert is_positive_int(1) and not is_positive_int(0) and not is_positive_int(True)


# True where a number belongs, in each layer's own terms: each refuses it with its own error.
FLEET = """
[fleet]
name = "rules"
robot = "bolt"
duration_s = {duration}

[[node]]
id = "plant"
kind = "plant"

[[node]]
id = "board0"
kind = "board"
args = {{ board_id = 0 }}
"""


def test_every_layer_refuses_a_bool_where_a_number_belongs():
    joint_index = ((0, 3), (1, 2), (4, 5))
    with pytest.raises(ConfigError, match="decimation"):
        FirmwareConfig(joint_index, decimation=True)
    with pytest.raises(ConfigError, match="torque_limit_nm"):
        FirmwareConfig(joint_index, torque_limit_nm=True)
    with pytest.raises(ConfigError, match="law_timeout_s"):
        SafetyParams(law_timeout_s=True)
    with pytest.raises(ConfigError, match="kp"):
        RunConfig(kp=True)
    with pytest.raises(ConfigError, match="latency"):
        RunConfig(latency_ticks=True)
    with pytest.raises(FleetSpecError, match="duration_s"):
        loads_fleet(FLEET.format(duration="true"))
    with pytest.raises(DecodeError, match="expected an int"):
        check_int(True, "seq")
    with pytest.raises(DecodeError, match="expected a float"):
        check_float(True, "kp")
    # The positive controls: the same places take a number.
    assert FirmwareConfig(joint_index, decimation=2).decimation == 2
    assert loads_fleet(FLEET.format(duration="1.5")).duration_s == 1.5
