"""Reinforcement learning of a torque policy for the circle task: environment, PPO, training command."""
