"""The value rules every validator shares: what counts as an integer, a real number, finite, positive.

One family of predicates for every layer. Each layer raises its own error from them: DecodeError on the
wire (schema/checks.py), ConfigError for a setting (boards/config.py, dynamics/parameters.py,
dynamics/run_config.py), FleetSpecError in a fleet file (nodes/fleet/toml_fields.py). A bool is never a
number here: True where a count or a gain belongs is a bug, not a 1.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def is_int(value: Any) -> bool:
    """An int or numpy integer, not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def is_real(value: Any) -> bool:
    """An int or float (numpy's too), not a bool; finite or not."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def is_finite(value: Any) -> bool:
    return is_real(value) and math.isfinite(value)


def is_positive_int(value: Any) -> bool:
    return is_int(value) and value > 0


def is_int_at_least(value: Any, minimum: int) -> bool:
    return is_int(value) and value >= minimum


def is_finite_positive(value: Any) -> bool:
    return is_finite(value) and value > 0


def is_finite_non_negative(value: Any) -> bool:
    return is_finite(value) and value >= 0
