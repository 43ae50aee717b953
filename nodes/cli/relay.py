"""`vhfi relay`: a TCP relay that delays every byte, a slow link without tc netem."""

from __future__ import annotations

import asyncio
import json
import signal

from vhfi.nodes.transport.delay_relay import DelayRelay, RelayError, parse_addr


def cmd_relay(args) -> int:
    listen = parse_addr(args.listen, "--listen")
    relay = DelayRelay(parse_addr(args.to, "--to"), args.delay_ms / 1e3)

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await relay.serve(listen, stop, args.duration)

    try:
        asyncio.run(main())
    except OSError as exc:
        raise RelayError(f"cannot listen on {args.listen}: {exc.strerror or exc}") from None
    report = relay.report()
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)
    print(json.dumps(report))
    return 0
