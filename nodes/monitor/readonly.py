"""A Zenoh session that can only listen: the monitor must never command a robot.

It forwards what a subscriber needs (subscribers, liveliness subscribers,
queries) and refuses everything that writes (publishers, puts, deletes,
queryables, liveliness tokens) with an error, before Zenoh sees it.
"""

from __future__ import annotations

from vhfi.schema.errors import VhfiError


class ReadOnlyViolation(VhfiError):
    """Something tried to write through the monitor's session."""


class _ReadOnlyLiveliness:
    def __init__(self, liveliness):
        self._liveliness = liveliness

    def declare_subscriber(self, key_expr, handler, *, history: bool = False):
        return self._liveliness.declare_subscriber(key_expr, handler, history=history)

    def get(self, key_expr, **kw):
        return self._liveliness.get(key_expr, **kw)

    def declare_token(self, key_expr, *a, **kw):
        raise ReadOnlyViolation(f"the monitor's session is read-only: refused liveliness token {key_expr!r}")


class ReadOnlySession:
    WRITES = ("declare_publisher", "put", "delete", "declare_queryable", "declare_querier")

    def __init__(self, session):
        self._session = session

    def declare_subscriber(self, key_expr, handler):
        return self._session.declare_subscriber(key_expr, handler)

    def liveliness(self) -> _ReadOnlyLiveliness:
        return _ReadOnlyLiveliness(self._session.liveliness())

    def get(self, key_expr, **kw):
        return self._session.get(key_expr, **kw)

    def close(self) -> None:
        self._session.close()

    def __getattr__(self, name):
        if name in self.WRITES:
            raise ReadOnlyViolation(f"the monitor's session is read-only: refused {name}()")
        raise AttributeError(f"ReadOnlySession has no {name!r}; it offers subscribers and queries only")
