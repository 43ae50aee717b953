"""The fleet summary's realtime warning: said past DILATION_WARN, never for lockstep."""

from __future__ import annotations

from vhfi.nodes.fleet.summary import DILATION_WARN, dilation_warning


def test_a_realtime_run_slower_than_real_time_is_said_to_be_so():
    assert dilation_warning("realtime", 1.7) == "this run was 1.70× slower than real time on this machine"
    assert dilation_warning("realtime", DILATION_WARN) is None  # at the bound: kept real time, as near as counted
    assert dilation_warning("realtime", 1.0) is None
    assert dilation_warning("realtime", None) is None  # a run that never stepped has no dilation to report
    assert dilation_warning("lockstep", 7.0) is None  # virtual time: slower than real time by design
