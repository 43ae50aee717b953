"""The robotics core's errors: the root's two branches (from schema/errors.py) and the core's own failures."""

from __future__ import annotations

from vhfi.schema.errors import ConfigError, RejectedData, UnknownKeysError, VhfiError

__all__ = ["VhfiError", "ConfigError", "UnknownKeysError", "RejectedData", "ModelError", "PhysicsError"]


class ModelError(VhfiError):
    """The robot description could not be loaded or does not match expectations."""


class PhysicsError(VhfiError):
    """The simulation diverged (non-finite state)."""
