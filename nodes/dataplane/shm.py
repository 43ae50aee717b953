"""Named shared-memory regions as sets of numpy views, backed by files in /dev/shm.

Plain files, not multiprocessing.shared_memory: its resource tracker unlinks
segments when any attaching process exits, which would tear the plant's
memory out from under the boards.
"""

from __future__ import annotations

import dataclasses
import mmap
import os
import pathlib
import time

import numpy as np

from vhfi.schema.errors import VhfiError

SHM_ROOT = pathlib.Path("/dev/shm") if pathlib.Path("/dev/shm").is_dir() else pathlib.Path("/tmp")
ALIGN = 64  # one cache line per array, so writers of different arrays never share a line


class ShmError(VhfiError):
    """A shared-memory region is missing, mis-sized, or could not be created."""


@dataclasses.dataclass(frozen=True)
class Field:
    name: str
    dtype: str
    shape: tuple[int, ...]

    @property
    def nbytes(self) -> int:
        return int(np.dtype(self.dtype).itemsize * np.prod(self.shape, dtype=np.int64))


def _offsets(fields: list[Field]) -> tuple[dict[str, int], int]:
    offsets, pos = {}, 0
    for f in fields:
        offsets[f.name] = pos
        pos += -(-f.nbytes // ALIGN) * ALIGN
    return offsets, max(pos, ALIGN)


class ShmRegion:
    """A region created by its owner (which unlinks it) and attached by peers."""

    def __init__(self, path: pathlib.Path, fields: list[Field], owner: bool):
        self.path = pathlib.Path(path)
        self.owner = owner
        offsets, size = _offsets(fields)
        if owner:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_suffix(".tmp")
            with open(tmp, "wb") as fh:
                fh.truncate(size)
            os.replace(tmp, self.path)  # peers never see a half-sized file
        elif not self.path.exists():
            raise ShmError(f"shared-memory region {self.path} does not exist")
        fd = os.open(self.path, os.O_RDWR)
        try:
            actual = os.fstat(fd).st_size
            if actual != size:
                raise ShmError(f"region {self.path} has {actual} bytes, expected {size}: layouts differ")
            self._mmap = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        self.views: dict[str, np.ndarray] = {
            f.name: np.frombuffer(self._mmap, dtype=f.dtype, count=int(np.prod(f.shape)), offset=offsets[f.name]).reshape(f.shape)
            for f in fields
        }

    @classmethod
    def attach(cls, path: pathlib.Path, fields: list[Field], timeout_s: float = 10.0, stop=None) -> "ShmRegion":
        """Wait for the owner to create the region, then map it."""
        deadline = time.monotonic() + timeout_s
        while not pathlib.Path(path).exists():
            if time.monotonic() > deadline or (stop is not None and stop()):
                raise ShmError(f"shared-memory region {path} did not appear within {timeout_s} s")
            time.sleep(0.01)
        return cls(path, fields, owner=False)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.views[name]

    def close(self) -> None:
        self.views.clear()
        try:
            self._mmap.close()
        except BufferError:
            pass  # a view still exported; the OS frees the mapping at exit
        if self.owner:
            self.path.unlink(missing_ok=True)
