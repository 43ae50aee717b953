"""Receiver-side gate: strict decode, board filter, expected senders, per-sender seq order; every rejection counted."""

from __future__ import annotations

import logging
import time
from collections import OrderedDict
from collections.abc import Callable, Collection
from typing import Generic, TypeVar

from vhfi.schema.codec import decode
from vhfi.schema.errors import DECODE_REASONS, REASON_MALFORMED, ConfigError, DecodeError
from vhfi.schema.header import Message
from vhfi.schema.messages import MESSAGE_TYPES, validate_n_joints

REASON_STALE_SEQ = "stale_seq"  # seq not strictly above the last accepted seq of that sender
REASON_WRONG_BOARD = "wrong_board"  # addressed to another board
REASON_UNEXPECTED_SENDER = "unexpected_sender"  # a sender this receiver takes no commands from
INBOX_REASONS: tuple[str, ...] = (*DECODE_REASONS, REASON_STALE_SEQ, REASON_WRONG_BOARD, REASON_UNEXPECTED_SENDER)

M = TypeVar("M", bound=Message)

_log = logging.getLogger(__name__)


class Inbox(Generic[M]):
    """Accepts raw payloads of one message kind and returns only those that are safe to apply.

    A payload is rejected when it fails strict decoding, is addressed to
    another board (if board_id is set), comes from a sender outside
    `senders` (if set), or does not carry a seq strictly above the last
    accepted seq of its sender. accept() never raises on bad
    input: it counts the rejection by reason, logs it (at most once per
    reason per log_interval_s) and returns None.

    A restarted sender must continue its seq above the old one (seeding seq
    from time.time_ns() does this) or use a new sender name; forget() resets
    one sender explicitly.
    """

    def __init__(
        self,
        expected_kind: type[M],
        *,
        board_id: int | None = None,
        n_joints: int | None = None,
        floating: bool = False,
        name: str | None = None,
        logger: logging.Logger | None = None,
        log_interval_s: float = 1.0,
        max_senders: int = 1024,
        senders: Collection[str] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if expected_kind not in MESSAGE_TYPES:
            names = [c.__name__ for c in MESSAGE_TYPES]
            raise TypeError(f"expected_kind: got {expected_kind!r}, expected one of {names}")
        if board_id is not None:
            if "board_id" not in expected_kind.__dataclass_fields__:
                raise ConfigError(f"board_id: {expected_kind.__name__} has no board_id field to filter on",
                                  field="board_id", value=board_id, expected="None")
            if isinstance(board_id, bool) or not isinstance(board_id, int) or board_id < 0:
                raise ConfigError(field="board_id", value=board_id, expected="an int >= 0 or None")
        if n_joints is not None:
            validate_n_joints(n_joints)
        if max_senders < 1:
            raise ConfigError(field="max_senders", value=max_senders, expected="an int >= 1")
        if senders is not None and (isinstance(senders, str) or not all(isinstance(s, str) for s in senders)):
            raise ConfigError(field="senders", value=senders, expected="a collection of sender names, or None")
        self.expected_kind = expected_kind
        self.senders = frozenset(senders) if senders is not None else None
        self.board_id = board_id
        self.n_joints = n_joints
        self.floating = floating  # with n_joints: shapes with the IMU's columns (decode)
        self.name = name or (expected_kind.KIND if board_id is None else f"{expected_kind.KIND}@board{board_id}")
        self._logger = logger or _log
        self._log_interval_s = log_interval_s
        self._clock = clock
        self._max_senders = max_senders
        self._last_seq: OrderedDict[str, int] = OrderedDict()
        self._rejected = dict.fromkeys(INBOX_REASONS, 0)
        self._accepted = 0
        self._last_logged: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self.last_error: str | None = None

    @property
    def accepted(self) -> int:
        return self._accepted

    @property
    def rejected(self) -> dict[str, int]:
        """Rejections so far by reason (every reason in INBOX_REASONS is present); a copy."""
        return dict(self._rejected)

    @property
    def rejected_total(self) -> int:
        return sum(self._rejected.values())

    def last_seq(self, sender: str) -> int | None:
        return self._last_seq.get(sender)

    def forget(self, sender: str) -> None:
        """Drop a sender's seq history, e.g. after it announced a restart."""
        self._last_seq.pop(sender, None)

    def accept(self, payload: bytes) -> M | None:
        """The decoded message if it passes every check, else None (counted and logged)."""
        try:
            msg = decode(payload, self.expected_kind, n_joints=self.n_joints, floating=self.floating)
        except DecodeError as exc:
            return self._reject(exc.reason if exc.reason in self._rejected else REASON_MALFORMED, str(exc))
        except Exception as exc:  # a decoder bug must not take the receiver down
            return self._reject(REASON_MALFORMED, f"{type(exc).__name__}: {exc}")
        if self.board_id is not None and getattr(msg, "board_id") != self.board_id:
            return self._reject(
                REASON_WRONG_BOARD,
                f"{msg.KIND}: field 'board_id': got {getattr(msg, 'board_id')}, expected {self.board_id} "
                f"(from {msg.sender!r} seq {msg.seq})",
            )
        if self.senders is not None and msg.sender not in self.senders:
            return self._reject(
                REASON_UNEXPECTED_SENDER,
                f"{msg.KIND}: field 'sender': got {msg.sender!r}, expected one of {sorted(self.senders)} (seq {msg.seq})",
            )
        last = self._last_seq.get(msg.sender)
        if last is not None and msg.seq <= last:
            return self._reject(
                REASON_STALE_SEQ,
                f"{msg.KIND}: field 'seq': got {msg.seq} from {msg.sender!r}, expected > {last} (last accepted)",
            )
        self._last_seq[msg.sender] = msg.seq
        self._last_seq.move_to_end(msg.sender)
        if len(self._last_seq) > self._max_senders:
            self._last_seq.popitem(last=False)  # least recently heard sender
        self._accepted += 1
        return msg  # type: ignore[return-value]  # decode checked the kind

    def _reject(self, reason: str, text: str) -> None:
        self._rejected[reason] += 1
        self.last_error = text
        now = self._clock()
        last = self._last_logged.get(reason)
        if last is not None and now - last < self._log_interval_s:
            self._suppressed[reason] = self._suppressed.get(reason, 0) + 1
            return None
        suppressed = self._suppressed.pop(reason, 0)
        self._last_logged[reason] = now
        note = f" ({suppressed} more {reason!r} rejections not logged)" if suppressed else ""
        self._logger.warning("inbox %s rejected (%s): %s%s", self.name, reason, text, note)
        return None
