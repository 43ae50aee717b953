"""`vhfi bench`: speed figures of the in-process executor and the linearization.

Ratios taken in one run are what to compare; absolute numbers move with the
machine's load. docs/benchmarks.md records them with the machine they came from.
"""

from __future__ import annotations

import json
import os
import pathlib
import platform
import time

import mujoco
import numba
import numpy as np
from rich.console import Console
from rich.table import Table

from vhfi.boards.bank import BoardBank
from vhfi.boards.tick import boards_tick
from vhfi.dynamics.controllers.base import finite_difference_jacobian
from vhfi.dynamics.controllers.factory import make_controller
from vhfi.dynamics.inprocess.executor import InProcessExecutor
from vhfi.boards.config import TICK_HZ
from vhfi.dynamics.plant import Plant
from vhfi.dynamics.robot import N_JOINTS, Q_HOME_RAD
from vhfi.dynamics.run_config import RunConfig

from vhfi.nodes.cli.tables import show_table

console = Console(stderr=True)


@numba.njit
def _firmware_only(n_ticks, enc, tau, local, mem):
    for k in range(n_ticks):
        boards_tick(local, k, enc, tau, mem)


def _percentiles_us(samples_s: list[float]) -> dict[str, float]:
    arr = np.asarray(samples_s) * 1e6
    return {"p50": float(np.percentile(arr, 50)), "p99": float(np.percentile(arr, 99))}


def bench_fused(duration_s: float, kp: float, robot: str = "bolt") -> dict:
    cfg = RunConfig(robot=robot, kp=kp, mode="interp", duration_s=duration_s)
    InProcessExecutor(cfg.replace(duration_s=0.01, settle_s=0.0)).run()  # compile outside the timing
    executor = InProcessExecutor(cfg)
    start = time.perf_counter()
    traj = executor.run()
    wall = time.perf_counter() - start
    simulated = float(traj.t_s[-1])
    return {"fused_rtf": simulated / wall, "fused_tick_us": wall / (simulated * TICK_HZ) * 1e6,
            "aborted": traj.aborted}  # fmt: skip


def bench_tick_parts(n_ticks: int) -> dict:
    cfg = RunConfig()
    plant = Plant(cfg.profile)
    start = time.perf_counter()
    mujoco.mj_step(plant.model, plant.data, nstep=n_ticks)
    mj_step_us = (time.perf_counter() - start) / n_ticks * 1e6

    bank = BoardBank(cfg.firmware_config())
    enc = Q_HOME_RAD.copy()
    tau = np.zeros(N_JOINTS)
    _firmware_only(10, enc, tau, bank.local_ids, bank.mem)
    start = time.perf_counter()
    _firmware_only(n_ticks, enc, tau, bank.local_ids, bank.mem)
    firmware_us = (time.perf_counter() - start) / n_ticks * 1e6

    start = time.perf_counter()
    for k in range(n_ticks // 10):
        bank.tick(k, enc, tau)
    python_call_us = (time.perf_counter() - start) / (n_ticks // 10) * 1e6

    ctrl = make_controller(cfg)
    x = np.concatenate([Q_HOME_RAD, np.zeros(N_JOINTS)])
    samples = []
    for i in range(500):
        t0 = time.perf_counter()
        ctrl.evaluate(i * 0.002, x)
        samples.append(time.perf_counter() - t0)
    per_eval_us = float(np.median(samples)) * 1e6
    period = TICK_HZ / ctrl.rate_hz
    return {
        "mj_step": mj_step_us,
        "firmware_3_boards_compiled": firmware_us,
        "firmware_3_boards_python_call": python_call_us,
        "controller_amortized": per_eval_us / period,
    }


def bench_linearize(n: int, seed: int = 0, robot: str = "bolt") -> dict:
    cfg = RunConfig(robot=robot)
    ctrl = make_controller(cfg)
    rng = np.random.default_rng(seed)
    home, n_joints = np.array(cfg.robot_file.home_rad), cfg.n_joints
    states = [np.concatenate([home + rng.uniform(-0.2, 0.2, n_joints), rng.uniform(-1, 1, n_joints)])
              for _ in range(n)]  # fmt: skip
    analytic, fd = [], []
    for i, x in enumerate(states):
        t0 = time.perf_counter()
        ctrl.evaluate(i * 0.002, x)
        analytic.append(time.perf_counter() - t0)
    for i, x in enumerate(states[: max(10, n // 10)]):
        t0 = time.perf_counter()
        ctrl.evaluate(i * 0.002, x)
        finite_difference_jacobian(ctrl, i * 0.002, x)
        fd.append(time.perf_counter() - t0)
    a, f = _percentiles_us(analytic), _percentiles_us(fd)
    return {"id_linearize_us_p50": a["p50"], "id_linearize_us_p99": a["p99"], "fd_linearize_us_p50": f["p50"],
            "fd_over_analytic": f["p50"] / a["p50"]}  # fmt: skip


SHIPPED_POLICY = pathlib.Path(__file__).resolve().parents[2] / "policies" / "circle"


def bench_mpc(n: int, rate_hz: float = 100.0) -> dict:
    """The MPC on Bolt (dynamics/mpc_params.py defaults) driven along its own predicted trajectory, one call per
    period: the solve (warm start, references, one FDDP iteration), the riccati law (A, b) from the solve, and
    interp's A by re-solves, on a tenth of the calls."""
    from vhfi.dynamics.controllers.mpc import SOURCE_RICCATI

    cfg = RunConfig(controller="mpc", mode="riccati", controller_rate_hz=rate_hz)
    mpc = make_controller(cfg)
    assert mpc.jacobian_source == SOURCE_RICCATI
    resolve = make_controller(cfg.replace(mode="interp"))
    x = np.concatenate([cfg.robot_file.home_rad, np.zeros(cfg.n_joints)])
    law, probes = [], []
    for i in range(n):
        t_s = i / rate_hz
        mpc.evaluate(t_s, x)
        t0 = time.perf_counter()
        mpc.riccati_law()
        law.append(time.perf_counter() - t0)
        if i % 10 == 0:
            t0 = time.perf_counter()
            resolve.evaluate(t_s, x)
            probes.append(time.perf_counter() - t0)
        x = mpc._last.xs[min(len(mpc._last.xs) - 1, int(round(1 / (rate_hz * cfg.mpc.node_dt_s))))]
    stats = mpc.result()
    return {"mpc_solve_us_p50": stats["mpc_solve_us_p50"], "mpc_solve_us_p99": stats["mpc_solve_us_p99"],
            "mpc_riccati_law_us_p50": _percentiles_us(law)["p50"],
            "mpc_interp_resolve_us_p50": _percentiles_us(probes)["p50"], "mpc_rate_hz": rate_hz,
            "mpc_horizon_nodes": cfg.mpc.horizon_nodes}  # fmt: skip


def bench_rl(n: int, policy=SHIPPED_POLICY, seed: int = 0) -> dict:
    """The shipped policy: forward pass, closed-form τ + A, and torch.func.jacrev on the same network;
    and jacrev on a 256-128 MLP, the issue's scale reference."""
    import torch

    from vhfi.dynamics.controllers.policy import N_OBS, PolicyController, TorchPolicyController, load_policy
    from vhfi.dynamics.reference import CircleReference

    torch.set_num_threads(1)
    weights, _ = load_policy(policy)
    reference = CircleReference.through_home_foot()
    closed = PolicyController(weights, reference)
    last = len(weights.weights) - 1
    scale = [1.0] * last + [weights.tau_scale_nm]  # τ = s·(W x + b): fold s into the output layer
    net = torch.nn.Sequential(*[m for i, (W, b) in enumerate(zip(weights.weights, weights.biases))
                                for m in _linear(scale[i] * W, scale[i] * b, tanh=i < last)])  # fmt: skip
    generic = TorchPolicyController(net, reference)
    rng = np.random.default_rng(seed)
    states = [np.concatenate([Q_HOME_RAD + rng.uniform(-0.2, 0.2, N_JOINTS), rng.uniform(-1, 1, N_JOINTS)])
              for _ in range(n)]  # fmt: skip

    def timed(fn, xs) -> dict:
        fn(0.0, xs[0])
        out = []
        for i, x in enumerate(xs):
            t0 = time.perf_counter()
            fn(i * 0.005, x)
            out.append(time.perf_counter() - t0)
        return _percentiles_us(out)

    big = torch.nn.Sequential(torch.nn.Linear(N_OBS, 256), torch.nn.Tanh(), torch.nn.Linear(256, 128), torch.nn.Tanh(),
                              torch.nn.Linear(128, N_JOINTS)).double()  # fmt: skip
    big_generic = TorchPolicyController(big, reference)
    return {
        "rl_policy_layers": [list(W.shape) for W in weights.weights],
        "rl_forward_us_p50": timed(closed.torque, states)["p50"],
        "rl_jacobian_us_p50": timed(closed.evaluate, states)["p50"],
        "rl_jacrev_us_p50": timed(generic.evaluate, states[: max(20, n // 10)])["p50"],
        "mlp_256_128_jacrev_us_p50": timed(big_generic.evaluate, states[: max(20, n // 10)])["p50"],
    }


def _linear(W, b, tanh: bool) -> list:
    import torch

    layer = torch.nn.Linear(W.shape[1], W.shape[0]).double()
    with torch.no_grad():
        layer.weight.copy_(torch.as_tensor(W))
        layer.bias.copy_(torch.as_tensor(b))
    return [layer, torch.nn.Tanh()] if tanh else [layer]


def command_path_stall(full: dict, hot: dict) -> dict:
    """docs/fleet.md's two-core check, from a lockstep fleet's summary and that of its 40 kHz loops alone.

    The command path adds ΔC of CPU to the run (controller, linearizer, the boards' law traffic and the
    controller's subscription to their states); the stall σ is how much of it the run's wall time grew by,
    σ = (wall − T_hot) / ΔC: 1 when none of it overlaps the 40 kHz chain, 0 when spare cores absorb it all.
    """
    t_hot_s, wall_s = hot.get("run_wall_s"), full.get("run_wall_s")
    out = {"fleet_hot_loops_wall_s": t_hot_s, "fleet_hot_loops_rtf": hot.get("rtf"), "fleet_command_path_cpu_s": None,
           "fleet_command_path_stall": None}  # fmt: skip
    if not (hot.get("completed", True) and full.get("completed", True)) or t_hot_s is None or wall_s is None:
        return out  # a run that did not finish has no wall time to compare
    out["fleet_command_path_cpu_s"] = extra_cpu_s = (full["cpu_split_s"]["command_path"]
                                                     - hot["cpu_split_s"]["command_path"])  # fmt: skip
    if extra_cpu_s > 0:
        out["fleet_command_path_stall"] = (wall_s - t_hot_s) / extra_cpu_s
    return out


def bench_fleet(duration_s: float) -> dict:
    """The fleet from deploy/bolt-id.toml, lockstep then realtime, in temporary run folders; its 40 kHz loops alone
    (deploy/bolt-hot-loops.toml) for the two-core check; and a lockstep run with a recording monitor."""
    import tempfile

    from vhfi.nodes.fleet.launcher import fleet_up

    fleet_file = pathlib.Path(__file__).resolve().parents[2] / "deploy" / "bolt-id.toml"
    hot_loops_file = fleet_file.with_name("bolt-hot-loops.toml")  # the same plant and boards, no command path
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        lock = fleet_up(str(fleet_file), clock="lockstep", duration_s=duration_s, run_dir=f"{tmp}/lockstep", quiet=True)
        hot = fleet_up(str(hot_loops_file), clock="lockstep", duration_s=duration_s, run_dir=f"{tmp}/hot", quiet=True)
        real = fleet_up(str(fleet_file), clock="realtime", duration_s=duration_s, run_dir=f"{tmp}/realtime", quiet=True)
        # A third run with a recording monitor node, so that the monitor perturbs neither figure above.
        watched = fleet_up(str(fleet_file), clock="lockstep", duration_s=duration_s, run_dir=f"{tmp}/monitored",
                           quiet=True, record=f"{tmp}/monitored.mcap")  # fmt: skip
        monitor = json.loads((pathlib.Path(tmp) / "monitored" / "results" / "monitor.json").read_text())
    # Spawn of the first node to the go, with the numba caches warm (the lockstep run comes after the
    # in-process figures, which compile the shared tick; a first run after install compiles more).
    out["fleet_startup_s"] = lock["startup_s"]
    out["fleet_ready_s"] = lock["ready_s"]
    out["fleet_rtf_lockstep"] = lock["rtf"]
    # The scaling model's C (docs/fleet.md, "How it scales with cores"): the lockstep fleet's CPU, every node.
    out["fleet_cpu_s_lockstep"] = sum(v for v in lock["cpu_s"].values() if v is not None)
    out["fleet_run_wall_s_lockstep"] = lock["run_wall_s"]
    out["fleet_usable_cores"] = len(os.sched_getaffinity(0))
    out["fleet_cpu_split_s_lockstep"] = lock["cpu_split_s"]
    out.update(command_path_stall(lock, hot))
    out["fleet_lockstep_completed"] = lock["completed"]
    out["fleet_rtf_realtime"] = real["rtf"]
    out["fleet_realtime_latency_us"] = real["latency_us"]
    out["fleet_realtime_overruns"] = real["overruns"]
    out["fleet_realtime_time_dilation"] = real["time_dilation"]
    out["fleet_realtime_warning"] = real["realtime_warning"]
    out["fleet_realtime_boards"] = {k: (v["mode"], v["safe_reason"]) for k, v in real["boards"].items()}
    # Whole-process CPU of the recording monitor (Zenoh's threads included) over the run, in % of one core.
    out["monitor_cpu_pct"] = monitor["cpu_pct"]
    out["monitor_messages_per_s"] = monitor["messages_per_s"]
    out["monitor_cpu_us_per_message"] = monitor["cpu_us_per_message"]
    out["monitor_missing_by_seq"] = monitor["recording"]["missing_total"]
    out["fleet_rtf_lockstep_monitored"] = watched["rtf"]
    return out


SOLO12_FLEET = pathlib.Path(__file__).resolve().parents[2] / "deploy" / "solo12-id.toml"


def bench_solo12(args) -> dict:
    """Solo-12 beside Bolt (issue 14): 12 joints on 6 boards, the ID controller's 12 x 24 A."""
    out = bench_fused(args.duration, kp=500.0, robot="solo12")
    lin = bench_linearize(args.samples, robot="solo12")
    out.update(lin)
    if not args.skip_fleet:
        import tempfile

        from vhfi.nodes.fleet.launcher import fleet_up

        with tempfile.TemporaryDirectory() as tmp:
            lock = fleet_up(str(SOLO12_FLEET), clock="lockstep", duration_s=args.fleet_duration, run_dir=tmp,
                            quiet=True)  # fmt: skip
        out["fleet_rtf_lockstep"] = lock["rtf"]
        out["fleet_startup_s"] = lock["startup_s"]
        out["fleet_lockstep_completed"] = lock["completed"]
    return out


def bench_standing(duration_s: float, samples: int = 10) -> dict:
    """Solo-12 on the ground (issue 17): the fused 40 kHz loop alone (plant with contacts, 6 boards, the IMU member),
    a whole run with the standing controller at 500 Hz, and that controller's linearization (τ, and A by the
    API's finite differences, 61 evaluations)."""
    cfg = RunConfig(robot="solo12-ground", controller="stand", mode="interp", duration_s=duration_s)
    executor = InProcessExecutor(cfg.replace(duration_s=0.01, settle_s=0.0))
    executor.loop.run(0, 400)  # compile outside the timing; the robot, unarmed, is still on its feet after 10 ms
    executor.assemble_published_state()
    times = []
    for i in range(samples):
        t0 = time.perf_counter()
        executor.controller.evaluate(i * 0.002, executor.x_published)
        times.append(time.perf_counter() - t0)
    n_ticks = int(round(duration_s * TICK_HZ))
    start = time.perf_counter()
    executor.loop.run(400, n_ticks)  # unarmed boards: it sinks onto its feet, contacts throughout
    loop_s = time.perf_counter() - start
    run_cfg = cfg.replace(duration_s=0.2, settle_s=0.05)
    start = time.perf_counter()
    traj = InProcessExecutor(run_cfg).run()
    run_s = time.perf_counter() - start
    return {"standing_fused_loop_rtf": duration_s / loop_s, "standing_fused_tick_us": loop_s / n_ticks * 1e6,
            "standing_run_rtf": float(traj.t_s[-1]) / run_s, "standing_run_aborted": traj.aborted,
            "standing_linearize_ms_p50": float(np.median(times)) * 1e3}  # fmt: skip


def machine() -> dict:
    return {"host": platform.node(), "cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
            "python": platform.python_version(), "mujoco": mujoco.__version__, "numba": numba.__version__}  # fmt: skip


def cmd_bench(args) -> int:
    console.print("benchmarking (about a minute)...")
    fused = bench_fused(args.duration, kp=500.0)
    parts = bench_tick_parts(args.ticks)
    lin = bench_linearize(args.samples)
    parts["other (encoders, segment loop, logging)"] = max(
        0.0, fused["fused_tick_us"] - parts["mj_step"] - parts["firmware_3_boards_compiled"] - parts["controller_amortized"]
    )
    result = {**fused, "tick_us": parts, **lin, "machine": machine()}
    if (SHIPPED_POLICY / "policy.json").is_file():
        result.update(bench_rl(args.samples))
    result.update(bench_mpc(max(50, args.samples // 10)))
    result["solo12"] = solo = bench_solo12(args)
    result.update(bench_standing(args.duration))
    if not args.skip_fleet:
        from vhfi.nodes.monitor.cost import monitor_cost_us
        from vhfi.nodes.transport.ping import round_trip_us

        console.print("fleet runs and the Zenoh round trip (about two minutes)...")
        result.update(bench_fleet(args.fleet_duration))
        result["zenoh_round_trip_us"] = round_trip_us()
        # The monitor on a steady 2000 msg/s stream, against Zenoh's receive alone (nodes/monitor/cost.py).
        cost = monitor_cost_us()
        result["monitor_floor_us_per_message"] = cost["floor"]["us_per_message"]
        result["monitor_stream_us_per_message"] = cost["monitor"]["us_per_message"]
        result["monitor_own_us_per_message"] = cost["own_us_per_message"]
    table = Table(title="vhfi bench")
    table.add_column("figure")
    table.add_column("value", justify="right")
    table.add_row("fused_rtf (3 boards + ID controller, 40 kHz)", f"{fused['fused_rtf']:.2f}")
    table.add_row("fused tick [µs]", f"{fused['fused_tick_us']:.2f}")
    for name, value in parts.items():
        table.add_row(f"  {name} [µs/tick]", f"{value:.2f}")
    table.add_row("id_linearize_us_p50", f"{lin['id_linearize_us_p50']:.1f}")
    table.add_row("fd_linearize_us_p50", f"{lin['fd_linearize_us_p50']:.1f}")
    table.add_row("fd / analytic", f"{lin['fd_over_analytic']:.1f}x")
    if "rl_jacobian_us_p50" in result:
        table.add_row("rl_forward_us_p50 (shipped policy)", f"{result['rl_forward_us_p50']:.1f}")
        table.add_row("rl_jacobian_us_p50 (closed form, τ and A)", f"{result['rl_jacobian_us_p50']:.1f}")
        table.add_row("rl_jacrev_us_p50 (torch.func, same policy)", f"{result['rl_jacrev_us_p50']:.1f}")
        table.add_row("mlp_256_128_jacrev_us_p50", f"{result['mlp_256_128_jacrev_us_p50']:.1f}")
    table.add_row(f"mpc_solve_us p50 / p99 (FDDP, horizon {result['mpc_horizon_nodes']}, 1 iteration)",
                  f"{result['mpc_solve_us_p50']:.0f} / {result['mpc_solve_us_p99']:.0f}")
    table.add_row("mpc_riccati_law_us_p50 (A = -K0, b = u0 + K0 x0)", f"{result['mpc_riccati_law_us_p50']:.1f}")
    table.add_row("mpc_interp_resolve_us_p50 (call + A by re-solves)", f"{result['mpc_interp_resolve_us_p50']:.0f}")
    table.add_row("solo12: fused_rtf (6 boards + ID controller)", f"{solo['fused_rtf']:.2f}")
    table.add_row("solo12: fused tick [µs]", f"{solo['fused_tick_us']:.2f}")
    table.add_row("solo12: id_linearize_us_p50 (12 x 24 A)", f"{solo['id_linearize_us_p50']:.1f}")
    table.add_row("solo12: fd_linearize_us_p50 (fd / analytic)",
                  f"{solo['fd_linearize_us_p50']:.1f} ({solo['fd_over_analytic']:.1f}x)")
    if "fleet_rtf_lockstep" in solo:
        table.add_row("solo12: fleet_rtf_lockstep (6 board processes)", f"{solo['fleet_rtf_lockstep']:.3f}")
    table.add_row("solo12-ground: fused loop RTF / tick [µs] (contacts, 6 boards, IMU)",
                  f"{result['standing_fused_loop_rtf']:.2f} / {result['standing_fused_tick_us']:.1f}")
    table.add_row("solo12-ground: run RTF (stand controller at 500 Hz, A by finite differences)",
                  f"{result['standing_run_rtf']:.3f}")
    table.add_row("solo12-ground: linearization [ms] (τ and the 12 x 30 A, 61 evaluations)",
                  f"{result['standing_linearize_ms_p50']:.1f}")
    if "fleet_rtf_lockstep" in result:
        if result.get("fleet_startup_s") is not None:
            table.add_row("fleet_startup_s (spawn to go, warm cache)", f"{result['fleet_startup_s']:.2f}")
        table.add_row("fleet_rtf_lockstep", f"{result['fleet_rtf_lockstep']:.3f}")
        hot_rtf, t_hot, added, stall = (result[k] for k in ("fleet_hot_loops_rtf", "fleet_hot_loops_wall_s",
                                                            "fleet_command_path_cpu_s", "fleet_command_path_stall"))  # fmt: skip
        table.add_row("its 40 kHz loops alone (deploy/bolt-hot-loops.toml): RTF, wall [s]",
                      "n/a" if hot_rtf is None or t_hot is None else f"{hot_rtf:.3f}, {t_hot:.2f}")
        table.add_row("lockstep command path: CPU added [s]; stall (share of it on the wall)",
                      ("n/a" if added is None else f"{added:.2f}") + "; " + ("n/a" if stall is None else f"{stall:.2f}"))
        table.add_row("fleet_rtf_realtime (time dilation)",
                      f"{result['fleet_rtf_realtime']:.3f} ({result['fleet_realtime_time_dilation']:.2f})")
        table.add_row("monitor_cpu_pct (recording, lockstep fleet)",
                      f"{result['monitor_cpu_pct']:.1f} % at {result['monitor_messages_per_s']:.0f} msg/s "
                      f"({result['monitor_cpu_us_per_message']:.0f} µs/msg)")
        table.add_row("monitor at 2000 msg/s: Zenoh's receive alone / whole monitor [µs/msg]",
                      " / ".join("n/a" if result[k] is None else f"{result[k]:.0f}"
                                 for k in ("monitor_floor_us_per_message", "monitor_stream_us_per_message")))
        lat = result["fleet_realtime_latency_us"] or {}
        if lat:
            table.add_row("realtime latency p50/p99/p99.9 [µs]", f"{lat['p50']:.0f} / {lat['p99']:.0f} / {lat['p999']:.0f}")
        table.add_row("realtime overruns", str(result["fleet_realtime_overruns"]))
        rt = result["zenoh_round_trip_us"]
        table.add_row("zenoh round trip p50/p99 [µs]", f"{rt['p50']:.0f} / {rt['p99']:.0f}")
    show_table(table)
    if args.json:
        path = pathlib.Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=2))
        console.print(f"wrote {path}")
    return 0
