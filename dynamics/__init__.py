"""Robotics core: Bolt model, plant, controllers, derivatives and linearizer."""
