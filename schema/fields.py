"""Dataclass field marker for payload fields the wire carries only when they differ from their default."""

from __future__ import annotations

import dataclasses
from typing import Any

_OMIT_META = "vhfi_omit_default"


def omitted_at_default(default: Any, metadata: dict[str, Any] | None = None) -> Any:
    """A field encoded only when not equal to `default` (and decoded to it when absent); metadata: other markers.

    Why: a field added later this way leaves every existing message's bytes (and
    the golden vectors) unchanged, and older senders' messages still decode.
    """
    return dataclasses.field(default=default, metadata={**(metadata or {}), _OMIT_META: True})


def is_at_default(value: Any, default: Any) -> bool:
    """Whether an omitted-at-default field holds its default (an array is never at a default of None)."""
    if value is default:
        return True
    return not hasattr(value, "shape") and value == default


def is_omitted_at_default(f: dataclasses.Field[Any]) -> bool:
    return bool(f.metadata.get(_OMIT_META, False))
