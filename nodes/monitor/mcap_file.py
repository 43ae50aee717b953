"""An unchunked MCAP writer: records written as they come, the summary at close.

Why not mcap's own Writer: its add_message builds a record object, updates
statistics in Python and takes several struct packs and writes per message,
about a third of the monitor's cost at full rate. Here a message is one
struct pack of its 31-byte header and two buffered writes (header, data). Everything else
(header, schemas, channels, metadata, the summary section, the summary
offsets and the footer) follows the MCAP specification, and mcap's readers
(seeking and streaming) read the result: tests/test_monitor.py reads every
file this writes with them.

Layout: magic, Header, then Schema, Channel, Metadata and Message records in
the order they are added (a reader cut anywhere gets every record complete
before the cut), DataEnd, the summary (schemas, channels, Statistics, a
MetadataIndex per metadata record), one SummaryOffset per group, Footer,
magic. The data section's CRC is left at 0 ("not computed"): a CRC over every
message would cost what this module saves. The summary's CRC is computed.
"""

from __future__ import annotations

import collections
import struct
import typing
import zlib

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F

# opcode u8, record length u64, channel id u16, sequence u32, log time u64, publish time u64
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS_BYTES = _MESSAGE_HEAD.size - 9  # the record's content before its data


def _string(text: str) -> bytes:
    raw = text.encode()
    return struct.pack("<I", len(raw)) + raw


def _prefixed(raw: bytes) -> bytes:
    return struct.pack("<I", len(raw)) + raw


def _string_map(entries: typing.Mapping[str, str]) -> bytes:
    return _prefixed(b"".join(_string(k) + _string(v) for k, v in sorted(entries.items())))


def _record(opcode: int, content: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(content)) + content


class McapFile:
    """Write an MCAP file to a binary stream; schema and channel ids count from 1 (schema id 0 means "none")."""

    def __init__(self, stream: typing.BinaryIO, profile: str = "", library: str = "vhfi"):
        self._out = stream
        self._offset = 0  # [B] bytes written, for the summary's offsets
        self._schemas: list[bytes] = []  # their records, repeated in the summary
        self._channels: list[bytes] = []
        self._metadata_index: list[bytes] = []
        self._channel_counts: collections.Counter = collections.Counter()
        self.message_count = 0
        self._first_log_ns: int | None = None
        self._last_log_ns = 0
        self.finished = False
        self._write(MAGIC + _record(OP_HEADER, _string(profile) + _string(library)))

    def _write(self, data: bytes) -> None:
        self._out.write(data)
        self._offset += len(data)

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema_id = len(self._schemas) + 1
        record = _record(OP_SCHEMA, struct.pack("<H", schema_id) + _string(name) + _string(encoding) + _prefixed(data))
        self._schemas.append(record)
        self._write(record)
        return schema_id

    def add_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: typing.Mapping[str, str]) -> int:
        channel_id = len(self._channels) + 1
        record = _record(OP_CHANNEL, struct.pack("<HH", channel_id, schema_id) + _string(topic)
                         + _string(message_encoding) + _string_map(metadata))  # fmt: skip
        self._channels.append(record)
        self._write(record)
        return channel_id

    def add_metadata(self, name: str, entries: typing.Mapping[str, str]) -> None:
        record = _record(OP_METADATA, _string(name) + _string_map(entries))
        self._metadata_index.append(_record(OP_METADATA_INDEX, struct.pack("<QQ", self._offset, len(record))
                                            + _string(name)))  # fmt: skip
        self._write(record)

    def add_message(self, channel_id: int, log_ns: int, publish_ns: int, data: bytes) -> None:
        """One Message record; its sequence is the channel's message count from 1, wrapping at 2**32."""
        self._channel_counts[channel_id] += 1
        self._out.write(_MESSAGE_HEAD.pack(OP_MESSAGE, _MESSAGE_FIELDS_BYTES + len(data), channel_id,
                                           self._channel_counts[channel_id] & 0xFFFFFFFF, log_ns, publish_ns))  # fmt: skip
        self._out.write(data)
        self._offset += _MESSAGE_HEAD.size + len(data)
        self.message_count += 1
        if self._first_log_ns is None or log_ns < self._first_log_ns:
            self._first_log_ns = log_ns
        if log_ns > self._last_log_ns:
            self._last_log_ns = log_ns

    def _statistics(self) -> bytes:
        counts = b"".join(struct.pack("<HQ", cid, n) for cid, n in sorted(self._channel_counts.items()))
        return _record(OP_STATISTICS, struct.pack("<QHIIIIQQ", self.message_count, len(self._schemas),
                                                  len(self._channels), 0, len(self._metadata_index), 0,
                                                  self._first_log_ns or 0, self._last_log_ns)
                       + _prefixed(counts))  # fmt: skip

    def finish(self) -> None:
        """DataEnd, the summary, its offsets, the footer and the closing magic (idempotent)."""
        if self.finished:
            return
        self.finished = True  # a failed finish (a full disk) is not retried over a half-written tail
        self._write(_record(OP_DATA_END, struct.pack("<I", 0)))
        summary_start = self._offset
        groups = [(OP_SCHEMA, self._schemas), (OP_CHANNEL, self._channels), (OP_STATISTICS, [self._statistics()]),
                  (OP_METADATA_INDEX, self._metadata_index)]  # fmt: skip
        summary, offsets = bytearray(), bytearray()
        for opcode, records in groups:
            if records:
                group = b"".join(records)
                offsets += _record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", opcode, summary_start + len(summary),
                                                                  len(group)))  # fmt: skip
                summary += group
        summary_offset_start = summary_start + len(summary)
        footer_head = struct.pack("<BQQQ", OP_FOOTER, 8 + 8 + 4, summary_start, summary_offset_start)
        crc = zlib.crc32(bytes(summary) + bytes(offsets) + footer_head)
        self._write(bytes(summary) + bytes(offsets) + footer_head + struct.pack("<I", crc) + MAGIC)
