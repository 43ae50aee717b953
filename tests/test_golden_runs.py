"""Bolt's default run, as a user starts it, gives the pinned trajectory bits in both executors.

The golden value is the SHA-256 of the 1 kHz true-state log of ID, Kp 1000, interp, 2 s, RunConfig
defaults. A change that moves it must say why in its commit (and change DEFAULT_RUN_SHA256 with it).
"""

from __future__ import annotations

import json
import os
import pathlib
import platform
import subprocess
import sys
import tomllib

import pytest

from .fleet_helpers import run_shipped_fleet
from .test_executor import DEFAULT_RUN_SHA256

REPO = pathlib.Path(__file__).resolve().parents[1]


def test_the_cli_experiment_gives_the_golden_trajectory(tmp_path):
    out = tmp_path / "results.json"
    cmd = [sys.executable, "-m", "vhfi.nodes.cli", "experiment", "id", "--kp", "1000", "--modes", "interp",
           "--duration", "2", "--out", str(tmp_path / "figs"), "--json", str(out)]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=REPO)
    assert res.returncode == 0, res.stderr[-2000:]
    runs = json.loads(out.read_text())["runs"]
    assert [(r["kp"], r["mode"]) for r in runs] == [(1000.0, "interp")], runs
    assert runs[0]["trajectory_sha256"] == DEFAULT_RUN_SHA256


@pytest.mark.skipif(platform.machine() != "x86_64", reason="OPENBLAS_CORETYPE names x86-64 kernels")
def test_the_golden_trajectory_does_not_depend_on_the_blas_kernel():
    """The pin holds on any CPU: OpenBLAS picks its kernel by the CPU, and each sums in its own order, so a
    product of the trajectory's path through numpy's BLAS gave each machine its own bits. Prescott (SSE3) is
    the oldest kernel, and runs on every x86-64; it would change the bits of any such product."""
    code = ("from vhfi.dynamics.run_config import RunConfig\n"
            "from vhfi.dynamics.inprocess.executor import InProcessExecutor\n"
            "print(InProcessExecutor(RunConfig(kp=1000.0, mode='interp', duration_s=2.0)).run().sha256())")  # fmt: skip
    default_core = _openblas_core({})
    core = _openblas_core({"OPENBLAS_CORETYPE": "Prescott"})
    if default_core is None or core == default_core:
        pytest.skip(f"numpy's OpenBLAS took {core} with and without the override: no other kernel to compare")
    res = _python(code, {"OPENBLAS_CORETYPE": "Prescott"})
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.split()[-1] == DEFAULT_RUN_SHA256, f"{core} (this machine's default: {default_core})"


def _python(code: str, env: dict) -> subprocess.CompletedProcess:
    base = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}  # the machine's own pick, unless env says
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, cwd=REPO,
                          env={**base, "OPENBLAS_VERBOSE": "2", **env})  # fmt: skip


def _openblas_core(env: dict) -> str | None:
    """The kernel OpenBLAS takes under env, as it reports it ("Core: Haswell"); None if it reports none (a numpy
    built on another BLAS, or on an OpenBLAS without run-time dispatch)."""
    res = _python("import numpy", env)
    assert res.returncode == 0, res.stderr[-2000:]
    cores = [line.split(":", 1)[1].strip() for line in (res.stdout + res.stderr).splitlines() if line.startswith("Core:")]
    return cores[0] if len(cores) == 1 else None


def test_the_lockstep_fleet_of_deploy_bolt_id_gives_the_golden_trajectory(tmp_path):
    summary, shipped = run_shipped_fleet(tmp_path, "bolt-id")
    assert tomllib.loads(shipped)["fleet"]["clock"] == "lockstep"
    assert summary["completed"], summary["events"]
    assert summary["trajectory_sha256"] == DEFAULT_RUN_SHA256
    # Start-up, as the summary reports it: every node's spawn-to-ready, within the spawn-to-go of the fleet.
    ready = summary["ready_s"]
    assert set(ready) == {n["id"] for n in tomllib.loads(shipped)["node"]}, ready
    assert all(0 < r <= summary["startup_s"] for r in ready.values()), (ready, summary["startup_s"])
    # As a user starts it, every node is forked from the zygote (the exec path: test_fleet's RL run).
    status = json.loads((tmp_path / "run" / "status.json").read_text())
    assert {n["started_by"] for n in status["nodes"].values()} == {"zygote"}, status["nodes"]
    assert 0 < summary["zygote_warm_s"] < summary["startup_s"]
    assert summary["realtime_warning"] is None  # lockstep: virtual time, nothing to warn of
