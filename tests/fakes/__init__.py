"""Test doubles importable by name ("tests.fakes.module:Class"), also from fleet node processes."""
