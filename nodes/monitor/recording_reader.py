"""Read a monitor recording front to back, finalized or cut short (a killed monitor, a full disk).

A finalized MCAP file ends with a summary and a footer; a cut one does not,
and the usual reader (which starts from the footer) refuses it. This reads the
records in file order instead (mcap's StreamReader) and stops cleanly at the
cut: every message whose record is complete before the cut is returned, a
record cut in the middle is not.
"""

from __future__ import annotations

import dataclasses
import struct
from collections.abc import Iterator
from typing import BinaryIO, NamedTuple

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Header, Message, Metadata
from mcap.stream_reader import StreamReader

RECORD_SIZE_LIMIT_BYTES = 64 * 2**20  # a message or metadata record is kilobytes; a larger length is corrupt


class RecordedMessage(NamedTuple):
    topic: str  # the Zenoh key
    kind: str  # the message kind (channel metadata)
    log_time_ns: int  # when the monitor received it
    publish_time_ns: int  # the sender's wall_ns
    data: bytes  # the message as JSON


@dataclasses.dataclass
class ReadStatus:
    """What reading found, filled in as the messages are read."""

    complete: bool = False  # False: cut short; True: the footer and closing magic were read (finalized)
    messages: int = 0
    metadata: dict[str, dict[str, str]] = dataclasses.field(default_factory=dict)


def iter_recorded_messages(fh: BinaryIO, status: ReadStatus) -> Iterator[RecordedMessage]:
    """The messages in file order; McapError if the file is not MCAP or a record is malformed."""
    channels: dict[int, Channel] = {}
    seen_header = False
    try:
        for record in StreamReader(fh, record_size_limit=RECORD_SIZE_LIMIT_BYTES).records:
            if isinstance(record, Header):
                seen_header = True
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    raise McapError(f"message on channel {record.channel_id}, which no channel record declared")
                status.messages += 1
                yield RecordedMessage(channel.topic, channel.metadata.get("kind", ""), record.log_time,
                                      record.publish_time, record.data)  # fmt: skip
            elif isinstance(record, Metadata):
                status.metadata[record.name] = dict(record.metadata)
        status.complete = True  # the reader stops only after the footer and the closing magic
    except (EndOfFile, struct.error):  # a short read: the file ends here
        if not seen_header:
            raise McapError("the file ends before its MCAP header") from None
