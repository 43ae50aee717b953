"""Latency of a controller's linearization (τ and A) against the finite-difference reference."""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.robot import Q_HOME_RAD
from vhfi.dynamics.controllers.base import TorqueController, finite_difference_jacobian


def random_states_near_home(n: int, seed: int | np.random.Generator | None = 0,
                            q_home_rad: np.ndarray = Q_HOME_RAD) -> np.ndarray:  # fmt: skip
    """(n, 2 n_joints) states x = (q, v): q = q_home_rad (Bolt's by default) ± 0.3 rad, v uniform in ±2 rad/s."""
    rng = np.random.default_rng(seed)
    n_joints = len(q_home_rad)
    q = q_home_rad + rng.uniform(-0.3, 0.3, size=(n, n_joints))
    v = rng.uniform(-2.0, 2.0, size=(n, n_joints))
    return np.hstack((q, v))


def measure_linearize_us(controller: TorqueController, n: int = 2000, seed: int = 0) -> dict[str, float]:
    """p50 and p99 wall time [µs] of controller.evaluate (τ and A) over n random states."""
    return _measure_us(controller.evaluate, controller, n, seed)


def measure_fd_jacobian_us(controller: TorqueController, n: int = 2000, seed: int = 0) -> dict[str, float]:
    """p50 and p99 wall time [µs] of finite_difference_jacobian (the slow reference) over n random states."""
    return _measure_us(lambda t_s, x: finite_difference_jacobian(controller, t_s, x), controller, n, seed)


def _measure_us(fn: Callable, controller: TorqueController, n: int, seed: int) -> dict[str, float]:
    if not (isinstance(n, int) and n > 0):
        raise ConfigError(f"n must be a positive integer number of samples, got {n!r}")
    robot = getattr(controller, "robot", None)  # a controller built for a robot file says which (ID does)
    states = random_states_near_home(n, seed, Q_HOME_RAD if robot is None else np.array(robot.home_rad))
    times_s = np.random.default_rng(seed).uniform(0.0, 1.0, size=n)
    for i in range(min(n, 50)):  # warm caches and the allocator before timing
        fn(float(times_s[i]), states[i])
    elapsed_ns = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        t_s, x = float(times_s[i]), states[i]
        start = clock()
        fn(t_s, x)
        elapsed_ns[i] = clock() - start
    return {"p50": float(np.percentile(elapsed_ns, 50)) / 1e3, "p99": float(np.percentile(elapsed_ns, 99)) / 1e3}


def main() -> None:
    """Print (never assert) the latencies; the benchmark (`vhfi bench`) records them."""
    from vhfi.dynamics.controllers.inverse_dynamics import InverseDynamicsController

    controller = InverseDynamicsController(kp=500.0)  # [1/s^2]
    analytic = measure_linearize_us(controller)
    fd = measure_fd_jacobian_us(controller, n=500)
    print(f"{controller!r}")
    print(f"evaluate (tau, A)     p50 {analytic['p50']:7.1f} us   p99 {analytic['p99']:7.1f} us")
    print(f"finite differences    p50 {fd['p50']:7.1f} us   p99 {fd['p99']:7.1f} us")
    print(f"speed-up at p50       {fd['p50'] / analytic['p50']:.1f}x")


if __name__ == "__main__":
    main()
