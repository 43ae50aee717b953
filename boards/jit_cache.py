"""Numba's on-disk cache, kept honest: it knows a function's own file only, not the files it compiles in.

A cached loop inlines the functions and the constants of other modules (the firmware tick, the status row's
field indices, the atomics). Numba keys its cache on the defining file's stamp alone, so an edit to one of
those would leave the old machine code in use. Here every cached dispatcher is flushed once when any of the
source files it may compile in has changed since its cache was written.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pathlib

BOARDS_FOLDER = pathlib.Path(__file__).resolve().parent

# "module.function" of every dispatcher this process flushed: it compiles on its first call (a fresh install,
# or a source changed). The zygote reads it to say that the first run compiles.
FLUSHED: list[str] = []


def sources_digest(folders) -> str:
    """SHA-256 of every .py file in folders (names and contents), in a fixed order."""
    return _digest(tuple(pathlib.Path(f).resolve() for f in folders))


@functools.cache  # the sources of a running process do not change under it
def _digest(folders: tuple[pathlib.Path, ...]) -> str:
    h = hashlib.sha256()
    for folder in folders:
        for path in sorted(pathlib.Path(folder).glob("*.py")):
            h.update(path.name.encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def flush_stale_caches(namespace: dict, folders) -> list[str]:
    """Flush the cache of every cached dispatcher defined in the module whose globals are namespace, unless it
    was written from the .py files now in folders (every folder whose code they compile in); returns the names
    flushed. Call it at the end of the module."""
    from numba.core.caching import FunctionCache

    digest = sources_digest(folders)
    flushed = []
    for dispatcher in list(namespace.values()):
        cache = getattr(dispatcher, "_cache", None)
        if not isinstance(cache, FunctionCache) or dispatcher.py_func.__module__ != namespace["__name__"]:
            continue  # not a dispatcher of this module made with cache=True
        stamp = pathlib.Path(cache.cache_path) / f"{dispatcher.py_func.__module__}.{dispatcher.__name__}.sources"
        try:
            if stamp.read_text() == digest:
                continue
        except OSError:
            pass
        cache.flush()
        flushed.append(dispatcher.__name__)
        FLUSHED.append(f"{dispatcher.py_func.__module__}.{dispatcher.__name__}")
        try:
            tmp = stamp.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_text(digest)
            os.replace(tmp, stamp)  # several board processes start at once: last writer wins, same content
        except OSError:
            pass  # a read-only cache folder: numba then compiles in memory anyway
    return flushed
