"""The robotics core's errors: one base class, messages that say what to fix."""

from __future__ import annotations

from vhfi.schema.errors import VhfiError

__all__ = ["VhfiError", "ConfigError", "ModelError", "PhysicsError"]


class ConfigError(VhfiError, ValueError):
    """A configuration value is invalid; the message names it and what is expected."""


class ModelError(VhfiError):
    """The robot description could not be loaded or does not match expectations."""


class PhysicsError(VhfiError):
    """The simulation diverged (non-finite state)."""
