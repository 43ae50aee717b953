"""Dataclass field marker for payload fields the wire carries only when they differ from their default."""

from __future__ import annotations

import dataclasses
from typing import Any

_OMIT_META = "vhfi_omit_default"


def omitted_at_default(default: Any) -> Any:
    """A field encoded only when not equal to `default` (and decoded to it when absent).

    Why: a field added later this way leaves every existing message's bytes (and
    the golden vectors) unchanged, and older senders' messages still decode.
    """
    return dataclasses.field(default=default, metadata={_OMIT_META: True})


def is_omitted_at_default(f: dataclasses.Field[Any]) -> bool:
    return bool(f.metadata.get(_OMIT_META, False))
