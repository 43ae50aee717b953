"""Header fields every message carries (version, sender, seq, tick, wall_ns) and the Message base."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from vhfi.schema.checks import INT64_MAX, check_int, check_str
from vhfi.schema.errors import REASON_BAD_SEQ, REASON_VERSION, DecodeError

SCHEMA_VERSION = 1
SEQ_LIMIT = 2**63  # seq is a non-negative int64: 0 <= seq < SEQ_LIMIT
HEADER_FIELDS = ("version", "sender", "seq", "tick", "wall_ns")


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Message:
    """Base of every wire message: an immutable value validated on construction.

    Fields:
        version: schema version; only SCHEMA_VERSION is accepted.
        sender: name of the sending node; seq ordering is tracked per sender.
        seq: per-sender sequence number, strictly increasing, 0 <= seq < 2**63.
        tick: the 40 kHz plant tick the content refers to.
        wall_ns: time.time_ns() at send, for latency measurement only.
    """

    KIND: ClassVar[str] = ""

    version: int = SCHEMA_VERSION
    sender: str
    seq: int
    tick: int
    wall_ns: int = dataclasses.field(default_factory=time.time_ns)

    def __post_init__(self) -> None:
        # Version first: a future schema may change everything after it.
        version = check_int(self.version, "version", reason=REASON_VERSION, type_reason=REASON_VERSION)
        if version != SCHEMA_VERSION:
            raise DecodeError(
                f"field 'version': got {version}, expected {SCHEMA_VERSION} (SCHEMA_VERSION)",
                reason=REASON_VERSION,
                field="version",
            )
        self._set("version", version)
        self._set("sender", check_str(self.sender, "sender"))
        seq = check_int(self.seq, "seq", hi=SEQ_LIMIT - 1, reason=REASON_BAD_SEQ, type_reason=REASON_BAD_SEQ)
        self._set("seq", seq)
        self._set("tick", check_int(self.tick, "tick", hi=INT64_MAX))
        self._set("wall_ns", check_int(self.wall_ns, "wall_ns", hi=INT64_MAX))

    def _set(self, name: str, value: Any) -> None:
        # The dataclass is frozen; normalization in __post_init__ is the one sanctioned write.
        object.__setattr__(self, name, value)

    def check_n_joints(self, n_joints: int, floating: bool = False) -> None:
        """Raise DecodeError (reason "shape") if the content does not fit a robot with n_joints joints."""

    def __eq__(self, other: object) -> bool:
        # Field-wise, with arrays compared by shape and value (dataclass eq would call bool() on arrays).
        if type(other) is not type(self):
            return NotImplemented
        for f in dataclasses.fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                both = isinstance(a, np.ndarray) and isinstance(b, np.ndarray)
                if not (both and a.shape == b.shape and np.array_equal(a, b)):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]  # arrays make messages unhashable

    def __reduce__(self) -> tuple[Any, ...]:
        # Rebuild through the constructor so copies and pickles stay validated and read-only.
        kwargs = {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}
        return (_rebuild, (type(self), kwargs))


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return np.array(value)
    if isinstance(value, Mapping):
        return dict(value)  # MappingProxyType does not pickle
    return value


def _rebuild(cls: type[Message], kwargs: dict[str, Any]) -> Message:
    return cls(**kwargs)
