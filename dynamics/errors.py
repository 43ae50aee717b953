"""The robotics core's errors: the root's two branches (from schema/errors.py) and the core's own failures."""

from __future__ import annotations

from vhfi.schema.errors import ConfigError, RejectedData, UnknownKeysError, VhfiError

__all__ = ["VhfiError", "ConfigError", "UnknownKeysError", "RejectedData", "ModelError", "PhysicsError",
           "ControllerStepFailed"]


class ModelError(VhfiError):
    """The robot description could not be loaded or does not match expectations."""


class PhysicsError(VhfiError):
    """The simulation diverged (non-finite state)."""


class ControllerStepFailed(RejectedData):
    """A controller could not give τ for this call (an MPC solve that failed); counted, no law is sent, and the
    previous law stays until the boards' law watchdog decides."""

    def __init__(self, message: str) -> None:
        super().__init__(message, reason="controller_step")
