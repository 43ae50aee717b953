"""Full-rate MCAP recording: one channel per Zenoh key, JSON messages with a JSON Schema per kind.

log_time is when the monitor received the sample; publish_time is the
sender's wall_ns (the source timestamp). Sequence gaps are counted per
stream: a stream is what one sender numbers consecutively (seqgaps.py).

The file survives a kill: messages are written unchunked, each a complete
record as it arrives, and handed to the OS at least every FLUSH_PERIOD_S, so a
monitor killed mid-run (SIGKILL, a crash) leaves a file whose messages up to
the cut a stream reader reads (recording_reader.py). What a kill loses is what
the process still held: up to FLUSH_PERIOD_S of written messages (plus one
Monitor.pump budget when no message comes), the arrivals not yet handled, and
the summary and index that close() writes. There is no fsync: a machine crash
may lose what the OS had not yet written.
"""

from __future__ import annotations

import collections
import json
import pathlib
import time

from vhfi.schema.codec import KINDS

from vhfi.nodes.monitor.mcap_file import McapFile
from vhfi.nodes.monitor.jsonwire import WireRejected, json_schema
from vhfi.nodes.monitor.typedwire import JsonRecord, to_json_record
from vhfi.nodes.monitor.seqgaps import SeqTracker

FLUSH_PERIOD_S = 0.2  # [s] how long written messages may wait in the process's buffer for the OS

# Kinds whose seq a sender advances by one per message: each key a stream of
# its own, or, for the linearizer (laws and arm commands share one counter),
# each sender. Health and Telemetry borrow their sender's counter: untracked.
PER_KEY_STREAMS = ("board_state", "imu_state", "linearization")
PER_SENDER_STREAMS = ("feedback_law", "arm_command")


def stream_of(key: str, kind: str, sender: str) -> str | None:
    if kind in PER_KEY_STREAMS:
        return key
    if kind in PER_SENDER_STREAMS:
        return f"sender:{sender}"
    return None


class McapRecorder:
    """Write decoded messages to an MCAP file, readable up to a cut; close() finalizes it (summary, index)."""

    def __init__(self, path: str | pathlib.Path, metadata: dict | None = None, clock=time.monotonic):
        self.path = pathlib.Path(path)
        self._clock = clock  # [s] monotonic; a parameter so that tests drive the flush period
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "wb")
        # Unchunked: a chunk reaches the file only when complete, so a kill would lose the whole open chunk.
        self._writer = McapFile(self._fh, profile="", library="vhfi")
        self._flushed_at = self._clock()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.seq = SeqTracker()
        self.rejected: collections.Counter = collections.Counter()
        self.written = 0
        self.closed = False
        if metadata:
            self.add_metadata("vhfi.run", metadata)

    def add_metadata(self, name: str, data: dict) -> None:
        self._writer.add_metadata(name, {k: v if isinstance(v, str) else json.dumps(v) for k, v in data.items()})

    def _channel(self, key: str, kind: str) -> int:
        cid = self._channels.get(key)
        if cid is None:
            sid = self._schemas.get(kind)
            if sid is None:
                sid = self._schemas[kind] = self._writer.add_schema(
                    name=f"vhfi.{kind}", encoding="jsonschema", data=json_schema(KINDS[kind]))
            cid = self._channels[key] = self._writer.add_channel(
                topic=key, message_encoding="json", schema_id=sid, metadata={"kind": kind})
        return cid

    def record(self, key: str, payload: bytes, recv_ns: int) -> JsonRecord | None:
        """Convert and write; a payload that is not a well-formed message is counted per key, not written."""
        try:
            msg = to_json_record(payload)
        except WireRejected as exc:
            self.rejected[f"{key}:{exc.reason}"] += 1
            return None
        cid = self._channel(key, msg.kind)
        self._writer.add_message(cid, recv_ns, msg.wall_ns, msg.data)
        stream = stream_of(key, msg.kind, msg.sender)
        if stream is not None:
            self.seq.see(stream, msg.seq)
        self.written += 1
        self.flush_if_due()
        return msg

    def flush_if_due(self) -> None:
        """Hand what was written to the OS if FLUSH_PERIOD_S has passed; call it also when no message comes."""
        if not self.closed and self._clock() - self._flushed_at >= FLUSH_PERIOD_S:
            self.flush()

    def flush(self) -> None:
        self._fh.flush()
        self._flushed_at = self._clock()

    def close(self) -> dict:
        """Finalize (idempotent); returns the recording's report."""
        if not self.closed:
            self.add_metadata("vhfi.recording", {"seq": self.seq.report(), "rejected": dict(self.rejected)})
            self._writer.finish()
            self._fh.close()
            self.closed = True
        return {"path": str(self.path), "messages": self.written, "channels": len(self._channels),
                "seq": self.seq.report(), "missing_total": self.seq.missing_total(),
                "rejected": dict(self.rejected)}  # fmt: skip
