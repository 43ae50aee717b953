"""A user's controller, named "package.module:Class" in RunConfig.controller.

The class is imported when the RunConfig is built (a bad name fails there, not at
the first tick) and constructed as ``Class(cfg)`` by make_controller, in-process
and in the fleet's controller node alike. The instance has ``name``, ``rate_hz``
equal to cfg.controller_rate_hz, and either ``evaluate(t_s, x) -> (τ, A)`` (its
own Jacobian) or only ``torque(t_s, x) -> τ``, whose A the linearizer derives
(controllers/jacobian.py: torch.func for a torch module, finite differences
otherwise). What it returns is the linearizer's to validate, like any controller's.
"""

from __future__ import annotations

import importlib
import re

import numpy as np

from vhfi.dynamics.controllers.base import TorqueController
from vhfi.dynamics.controllers.jacobian import with_jacobian
from vhfi.dynamics.errors import ConfigError

# package.module:Class, each part a Python identifier.
_REFERENCE = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*")
API = "name (str), rate_hz (float), and evaluate(t_s, x) -> (tau (n,), A (n, 2n)) or torque(t_s, x) -> tau (n,)"


def is_user_controller(name: str) -> bool:
    """True for a "package.module:Class" name (the built-in ones have no colon)."""
    return isinstance(name, str) and ":" in name


def load_controller_class(reference: str) -> type:
    """Import the class a "package.module:Class" name points to; ConfigError says what is wrong."""
    if not (isinstance(reference, str) and _REFERENCE.fullmatch(reference)):
        raise ConfigError(f"controller {reference!r}: a user controller is named 'package.module:Class'")
    module_name, class_name = reference.split(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # noqa: BLE001 - any failure to import is the user's to fix, named here
        raise ConfigError(f"controller {reference!r}: cannot import module {module_name!r}: "
                          f"{type(exc).__name__}: {exc} (is its folder on PYTHONPATH?)") from exc  # fmt: skip
    cls = getattr(module, class_name, None)
    if not isinstance(cls, type):
        raise ConfigError(f"controller {reference!r}: module {module_name!r} has no class {class_name!r}")
    if not any(callable(getattr(cls, m, None)) for m in ("evaluate", "torque", "forward")):
        raise ConfigError(f"controller {reference!r}: class {class_name} has no evaluate or torque method; "
                          f"a controller needs {API}")  # fmt: skip
    return cls


def make_user_controller(cfg) -> TorqueController:
    """``Class(cfg)`` for cfg.controller = "package.module:Class", checked against the TorqueController API."""
    cls = load_controller_class(cfg.controller)
    try:
        controller = cls(cfg)
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 - a constructor's failure, named with the class
        raise ConfigError(f"controller {cfg.controller!r}: {cls.__name__}(cfg) failed: {type(exc).__name__}: {exc}") from exc
    if not isinstance(getattr(controller, "name", None), str) or not hasattr(controller, "rate_hz"):
        raise ConfigError(f"controller {cfg.controller!r}: {cls.__name__}(cfg) does not fit the controller API; "
                          f"it needs {API}")  # fmt: skip
    if controller.rate_hz != cfg.controller_rate_hz:
        # The fleet schedules evaluations from the RunConfig, the in-process executor from the controller.
        raise ConfigError(f"controller {cfg.controller!r}: rate_hz is {controller.rate_hz!r} but the run's "
                          f"controller_rate_hz is {cfg.controller_rate_hz!r}; they must be equal")  # fmt: skip
    layout = cfg.firmware_config().layout
    try:
        wrapped = with_jacobian(controller, layout)
    except ConfigError as exc:
        raise ConfigError(f"controller {cfg.controller!r}: {exc}; it needs {API}") from None
    _try_once(cfg.controller, wrapped, np.array(cfg.robot_file.home_rad), layout)
    return wrapped


def _try_once(name: str, controller: TorqueController, q_home_rad: np.ndarray, layout) -> None:
    """One evaluation at the robot's home posture, at rest (level, on a floating robot), before any tick: a
    controller that raises, or gives a wrong shape or NaN there, is a ConfigError now rather than a rejected law
    at run time."""
    n, n_state = len(q_home_rad), layout.n_state
    x = np.zeros(n_state)
    x[layout.q] = q_home_rad
    try:
        tau, A = controller.evaluate(0.0, x.copy())
    except Exception as exc:  # noqa: BLE001 - any failure of the user's code, named with it
        raise ConfigError(f"controller {name!r}: evaluate(0, home posture) raised {type(exc).__name__}: {exc}") from exc
    tau, A = np.asarray(tau), np.asarray(A)
    if tau.shape != (n,) or A.shape != (n, n_state):
        raise ConfigError(f"controller {name!r}: at the home posture it gave tau of shape {tau.shape} and A of shape "
                          f"{A.shape}; expected ({n},) and ({n}, {n_state})")  # fmt: skip
    if not (np.all(np.isfinite(tau)) and np.all(np.isfinite(A))):
        raise ConfigError(f"controller {name!r}: at the home posture its tau or A holds NaN or inf")
