"""The in-process executor: plant and boards fused in one compiled loop, and the experiments run on it."""
