"""`vhfi relay --listen ADDR:PORT --to ADDR:PORT --delay-ms D`: a TCP relay that holds every byte back by D ms.

For rehearsing a slow link where `tc netem` is not available (this project's CI kernel has no netem
module). Put it between two hosts' routers: the relayed bytes are the TLS stream itself, so the hosts'
mutual authentication and access control are unchanged. Each direction keeps its order; the delay is
added to whatever the link already costs. It reports the delay it actually added, per chunk.
"""

from __future__ import annotations

import asyncio
import time

import numpy as np

from vhfi.schema.errors import VhfiError

CHUNK_BYTES = 65536


class RelayError(VhfiError):
    """Bad relay arguments; the message says what was expected."""


def parse_addr(value: str, what: str) -> tuple[str, int]:
    host, sep, port = value.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise RelayError(f"{what}: got {value!r}, expected HOST:PORT such as 10.77.0.1:7448")
    return host.strip("[]"), int(port)


class DelayRelay:
    def __init__(self, to: tuple[str, int], delay_s: float):
        if not delay_s >= 0:
            raise RelayError(f"delay: got {delay_s!r} s, expected >= 0")
        self.to = to
        self.delay_s = delay_s
        self.held_s: list[float] = []  # per chunk: arrival to send [s]
        self.connections = 0

    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        queue: asyncio.Queue = asyncio.Queue()

        async def send_later() -> None:
            while True:
                due, t_in, data = await queue.get()
                if data is None:
                    break
                wait = due - time.monotonic()
                if wait > 0:
                    await asyncio.sleep(wait)
                writer.write(data)
                await writer.drain()
                self.held_s.append(time.monotonic() - t_in)
            writer.close()

        sender = asyncio.create_task(send_later())
        try:
            while data := await reader.read(CHUNK_BYTES):
                now = time.monotonic()
                queue.put_nowait((now + self.delay_s, now, data))
        except (ConnectionError, OSError):
            pass
        finally:
            queue.put_nowait((0.0, 0.0, None))
            try:
                await sender
            except (ConnectionError, OSError):
                pass

    async def _handle(self, client_r, client_w) -> None:
        try:
            server_r, server_w = await asyncio.open_connection(*self.to)
        except OSError:
            client_w.close()
            return
        self.connections += 1
        await asyncio.gather(self._pump(client_r, server_w), self._pump(server_r, client_w))

    async def serve(self, listen: tuple[str, int], stop: asyncio.Event, duration_s: float | None) -> None:
        server = await asyncio.start_server(self._handle, *listen)
        async with server:
            try:
                await asyncio.wait_for(stop.wait(), timeout=duration_s)
            except TimeoutError:
                pass

    def report(self) -> dict:
        held_ms = np.asarray(self.held_s) * 1e3
        pct = np.percentile(held_ms, [50, 99]).tolist() if held_ms.size else [None, None]
        return {"delay_ms": self.delay_s * 1e3, "chunks": int(held_ms.size), "connections": self.connections,
                "added_ms_p50": pct[0], "added_ms_p99": pct[1]}  # fmt: skip
