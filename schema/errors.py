"""The project's error root lives at the bottom layer so every layer can derive from it."""

from __future__ import annotations

# Rejection reasons: a DecodeError carries one so receivers can count by cause.
REASON_MALFORMED = "malformed"  # not msgpack, not a map, wrong type, missing/unknown field, bad array bytes
REASON_VERSION = "version"
REASON_UNKNOWN_KIND = "unknown_kind"
REASON_WRONG_KIND = "wrong_kind"
REASON_SHAPE = "shape"
REASON_NON_FINITE = "non_finite"
REASON_BAD_SEQ = "bad_seq"
REASON_INVALID = "invalid_value"  # well-typed but outside the allowed range or vocabulary
DECODE_REASONS: tuple[str, ...] = (
    REASON_MALFORMED,
    REASON_VERSION,
    REASON_UNKNOWN_KIND,
    REASON_WRONG_KIND,
    REASON_SHAPE,
    REASON_NON_FINITE,
    REASON_BAD_SEQ,
    REASON_INVALID,
)


class VhfiError(Exception):
    """Base of every error vhfi raises on purpose."""


class DecodeError(VhfiError, ValueError):
    """A wire message was rejected; the message says which field and what was expected.

    `reason` is one of DECODE_REASONS (receivers count rejections by it) and
    `field` names the offending field when there is one.
    """

    def __init__(self, message: str, *, reason: str = REASON_MALFORMED, field: str | None = None) -> None:
        super().__init__(message)
        self.reason = reason
        self.field = field


class KeyExprError(VhfiError, ValueError):
    """A Zenoh key, or a robot/node name or id used to build one, is invalid."""
