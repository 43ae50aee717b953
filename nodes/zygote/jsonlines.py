"""The zygote's framing, both ways: one JSON object per line."""

from __future__ import annotations

import json


def line_of(message: dict) -> bytes:
    return (json.dumps(message) + "\n").encode()


class JsonLines:
    """Complete lines of a byte stream as JSON objects; a line that is not one comes out as its text."""

    def __init__(self):
        self._buf = b""

    def feed(self, chunk: bytes) -> list[dict | str]:
        self._buf += chunk
        *lines, self._buf = self._buf.split(b"\n")
        return [_parse(line) for line in lines]


def _parse(line: bytes) -> dict | str:
    try:
        message = json.loads(line)
    except ValueError:
        message = None
    return message if isinstance(message, dict) else line[:200].decode(errors="replace")
