"""The project's error root and its two branches, at the bottom layer so every layer can derive from them.

    VhfiError                 every error vhfi raises on purpose
    ├── ConfigError           a configuration value is wrong: fix the file, the flag or the call
    │   └── UnknownKeysError  a table holds keys nothing reads
    ├── RejectedData          runtime data refused: counted by reason, never applied
    │   └── DecodeError       a wire message failed the strict decode
    └── the rest              operational failures (a fleet that cannot run, a router that cannot listen, ...)

Errors carry what went wrong as attributes (field, value, expected, reason), and str() is composed from them,
so a handler can count or report by field without parsing the message.
"""

from __future__ import annotations

from collections.abc import Iterable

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

NO_VALUE = object()  # `value` when an error has none to show (a missing field)


def field_problem(field: str | None, value: object = NO_VALUE, expected: str | None = None) -> str:
    """'kp: got -1.0, expected a finite number > 0 [1/s^2]', from whichever parts are given."""
    parts = [] if value is NO_VALUE else [f"got {value!r}"]
    if expected is not None:
        parts.append(f"expected {expected}")
    text = ", ".join(parts) or "invalid"
    return f"{field}: {text}" if field else text


def _keep_fields(err: Exception, message: str | None, field: str | None, value: object, expected: str | None) -> str:
    """Store field, value and expected on err; its message: the one given, else composed from them."""
    err.field, err.value, err.expected = field, (None if value is NO_VALUE else value), expected
    return message if message is not None else field_problem(field, value, expected)


def _rebuild(cls: type, args: tuple, fields: dict) -> "VhfiError":
    err = cls.__new__(cls)
    Exception.__init__(err, *args)
    err.__dict__.update(fields)
    return err


class VhfiError(Exception):
    """Base of every error vhfi raises on purpose."""

    def __reduce__(self):
        # Picklable with its fields whatever its __init__ takes: errors cross process boundaries (sweeps, Dask).
        return (_rebuild, (type(self), self.args, dict(self.__dict__)))


class ConfigError(VhfiError, ValueError):
    """A configuration value is invalid.

    Structured: ConfigError(field="kp", value=-1.0, expected="a finite number > 0 [1/s^2]"), and str() says
    "kp: got -1.0, expected a finite number > 0 [1/s^2]". A message may be given instead of, or beside, the
    fields (older call sites pass only a message; their fields are then None).
    """

    def __init__(self, message: str | None = None, *, field: str | None = None, value: object = NO_VALUE,
                 expected: str | None = None) -> None:  # fmt: skip
        super().__init__(_keep_fields(self, message, field, value, expected))


class UnknownKeysError(ConfigError):
    """A table (a fleet file's [run], [run.safety], a --safety flag) holds keys that nothing reads."""

    def __init__(self, where: str, unknown: Iterable[str], valid: Iterable[str]) -> None:
        self.where = where
        self.unknown = tuple(sorted(unknown))
        self.valid = tuple(valid)
        super().__init__(f"{where} has unknown keys {list(self.unknown)}; valid keys: {', '.join(self.valid)}",
                         field=where, value=self.unknown, expected=f"keys among {', '.join(self.valid)}")  # fmt: skip


class RejectedData(VhfiError, ValueError):
    """Runtime data was refused (a wire message, a controller's output): counted under `reason`, never applied.

    `field` names the offending part when there is one. Unlike a ConfigError, nothing is wrong with the setup:
    the next message may be fine.
    """

    def __init__(self, message: str, *, reason: str, field: str | None = None) -> None:
        super().__init__(message)
        self.reason = reason
        self.field = field


class DecodeError(RejectedData):
    """A wire message was rejected; the message says which field and what was expected.

    `reason` is one of DECODE_REASONS (receivers count rejections by it) and
    `field` names the offending field when there is one.
    """

    def __init__(self, message: str, *, reason: str = REASON_MALFORMED, field: str | None = None) -> None:
        super().__init__(message, reason=reason, field=field)


class KeyExprError(VhfiError, ValueError):
    """A Zenoh key, or a robot/node name or id used to build one, is invalid.

    Fields as in ConfigError (`field`, `value`, `expected`); schema/keys.py passes the message alone today.
    """

    def __init__(self, message: str | None = None, *, field: str | None = None, value: object = NO_VALUE,
                 expected: str | None = None) -> None:  # fmt: skip
        super().__init__(_keep_fields(self, message, field, value, expected))
