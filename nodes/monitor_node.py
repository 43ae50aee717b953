"""The monitor as a fleet node (`vhfi fleet up ... --record FILE.mcap`): records, draws nothing."""

from __future__ import annotations

import logging

from vhfi.nodes.context import NodeContext
from vhfi.nodes.monitor.monitor import Monitor, open_monitor_session

log = logging.getLogger("vhfi.monitor")


def main(ctx: NodeContext) -> int:
    ctx.install_signal_handlers()
    session = open_monitor_session(ctx.zenoh_connect)
    try:
        mon = Monitor(session, robot=ctx.robot, record=ctx.args["record"], dashboard=False)
        ctx.mark_ready()  # subscribed: everything from the go on is recorded
        while not ctx.stop_event.is_set():
            mon.pump(0.25)
        report = mon.close()
        report.update(mon.busy_report())
        ctx.write_result(report)
        rec = report.get("recording", {})
        log.info("recorded %s messages on %s channels to %s; %s missing by seq", rec.get("messages"),
                 rec.get("channels"), rec.get("path"), rec.get("missing_total"))  # fmt: skip
    finally:
        session.close()
    return 0
