"""The fleet summary: the realtime warning said past DILATION_WARN, never for lockstep; the CPU split."""

from __future__ import annotations

import pytest

from vhfi.nodes.fleet.summary import DILATION_WARN, cpu_split_s, dilation_warning


def test_a_realtime_run_slower_than_real_time_is_said_to_be_so():
    assert dilation_warning("realtime", 1.7) == "this run was 1.70× slower than real time on this machine"
    assert dilation_warning("realtime", DILATION_WARN) is None  # at the bound: kept real time, as near as counted
    assert dilation_warning("realtime", 1.0) is None
    assert dilation_warning("realtime", None) is None  # a run that never stepped has no dilation to report
    assert dilation_warning("lockstep", 7.0) is None  # virtual time: slower than real time by design


def test_the_cpu_split_puts_every_node_s_run_cpu_in_one_part():
    results = {
        "plant": {"kind": "plant", "run_cpu_s": 1.5, "loop_cpu_s": 1.375, "loop_thread_cpu_s": 1.25},
        "board0": {"kind": "board", "run_cpu_s": 1.0, "firmware_thread_cpu_s": 0.625, "comm_thread_cpu_s": 0.25},
        "board1": {"kind": "board", "run_cpu_s": 0.75, "firmware_thread_cpu_s": 0.5, "comm_thread_cpu_s": 0.125},
        "imu": {"kind": "imu", "run_cpu_s": 0.5, "firmware_thread_cpu_s": 0.375},
        "controller": {"kind": "controller", "run_cpu_s": 0.875},
        "linearizer": {"kind": "linearizer", "run_cpu_s": 0.25},
        "monitor": {"kind": "monitor", "run_cpu_s": 0.25, "loop_cpu_s": 0.125},  # its busy window
        "board9": {"kind": "board", "run_cpu_s": 0.0625},  # a result without the threads' split: counted apart
    }
    split = cpu_split_s(results)
    assert split == pytest.approx({"hot_loops": 1.25 + 0.625 + 0.5 + 0.375,
                     "command_path": (1.0 - 0.625) + (0.75 - 0.5) + (0.5 - 0.375) + 0.875 + 0.25,
                     "monitor": 0.125, "other": (1.5 - 1.25) + (0.25 - 0.125) + 0.0625})  # fmt: skip
    assert sum(split.values()) == pytest.approx(sum(r["run_cpu_s"] for r in results.values()))
