"""Where a sweep's runs execute, and how an interrupted sweep resumes.

Runs are independent and deterministic, so they may run anywhere and in any order without changing a bit:

- on this machine's process pool (the default, `--workers`);
- on a Dask cluster (`--cluster tcp://SCHEDULER:8786`), or on a Dask LocalCluster of N worker processes
  started for the sweep (`--cluster local:N`). Dask's scheduler redoes elsewhere the runs of a worker that
  dies; nothing here has to.

A journal (JSON lines beside the sweep's JSON, `<json>.runs.jsonl`) receives each run's record as it
finishes, keyed by the SHA-256 of its RunConfig. A sweep started again with a journal in place takes the
finished runs from it and runs only the others; the journal is removed once the sweep's JSON is written.
Only records travel back from a worker, never trajectories: a map needs no more, and a remote cluster's
links stay light.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import hashlib
import json
import logging
import os
import pathlib
from collections.abc import Callable, Sequence

from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.run_config import RunConfig

LOCAL_CLUSTER = "local:"  # --cluster local:N
CLUSTER_SCHEMES = ("tcp://", "tls://")  # a Dask scheduler's address
CONNECT_TIMEOUT_S = 20.0  # how long to wait for a remote scheduler before saying it cannot be reached
JOURNAL_SUFFIX = ".runs.jsonl"

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class ClusterSpec:
    """A Dask cluster to run on: a scheduler's address, or a LocalCluster of local_workers processes."""

    address: str | None = None
    local_workers: int | None = None

    def describe(self) -> str:
        return self.address if self.address else f"a Dask LocalCluster of {self.local_workers} workers"


def parse_cluster(text: str) -> ClusterSpec:
    """'local:N' (N >= 1) or a scheduler address 'tcp://HOST:PORT' / 'tls://HOST:PORT'."""
    expected = "local:N with N >= 1, or a Dask scheduler address tcp://HOST:PORT (tls://HOST:PORT)"
    if text.startswith(LOCAL_CLUSTER):
        count = text[len(LOCAL_CLUSTER):]
        if not count.isdigit() or int(count) < 1:
            raise ConfigError(f"--cluster {text!r}: expected {expected}", field="--cluster", value=text,
                              expected=expected)  # fmt: skip
        return ClusterSpec(local_workers=int(count))
    scheme = next((s for s in CLUSTER_SCHEMES if text.startswith(s)), None)
    host, _, port = text[len(scheme):].rpartition(":") if scheme else ("", "", "")
    if not (host and port.isdigit()):
        raise ConfigError(f"--cluster {text!r}: expected {expected}", field="--cluster", value=text, expected=expected)
    return ClusterSpec(address=text)


def config_key(cfg: RunConfig) -> str:
    """What decides a run's record: the RunConfig's repr (every field, nested parameters included), the files it
    names (a policy folder, a URDF, a robot file) and vhfi's own source, so that a journal written before an
    edit of any of them is not taken for this sweep's."""
    h = hashlib.sha256(repr(cfg).encode())
    h.update(source_digest().encode())
    for named in (cfg.policy_path, cfg.urdf_path, cfg.robot):
        if named is not None:
            h.update(_files_digest(pathlib.Path(named)).encode())
    return h.hexdigest()


@functools.cache
def source_digest() -> str:
    """SHA-256 of vhfi's Python source, read once per process."""
    package = pathlib.Path(__file__).resolve().parents[2]  # the folder holding boards/, dynamics/, nodes/, schema/
    return _files_digest(*(package / part for part in ("boards", "dynamics", "nodes", "schema")), suffix=".py")


def _files_digest(*paths: pathlib.Path, suffix: str = "") -> str:
    """SHA-256 over the files at paths (a file, or every file under a folder, in sorted order); "" for none."""
    h = hashlib.sha256()
    for path in paths:
        files = sorted(f for f in path.rglob("*") if f.is_file()) if path.is_dir() else [path] if path.is_file() else []
        for f in files:
            if f.suffix == suffix or not suffix:
                h.update(str(f.relative_to(path) if path.is_dir() else f.name).encode())
                h.update(f.read_bytes())
    return h.hexdigest()


def record_of(cfg: RunConfig) -> dict:
    """One run's JSON record (what a worker sends back)."""
    from vhfi.dynamics.inprocess.experiment import run_one

    return run_one(cfg).record


def journal_path(json_path: str | os.PathLike) -> pathlib.Path:
    path = pathlib.Path(json_path)
    return path.with_name(path.name + JOURNAL_SUFFIX)


class Journal:
    """The finished runs of a sweep, one JSON line each ({"key", "record"}), appended as they finish."""

    def __init__(self, path: str | os.PathLike):
        self.path = pathlib.Path(path)

    def finished(self, keys: set[str]) -> dict[str, dict]:
        """The records of these keys already in the journal. A last line cut short (a sweep killed while it
        wrote: no newline ends it) is cut from the file; any other unreadable line is an error naming the line.
        One sweep per journal: two sweeps writing the same --json would interleave."""
        if not self.path.exists():
            return {}
        text = self.path.read_bytes()
        whole = text.rfind(b"\n") + 1  # every entry ends with a newline: what follows the last one was cut short
        if whole < len(text):
            log.warning("%s: its last line is incomplete (an interrupted write); that run is redone", self.path)
            os.truncate(self.path, whole)  # in place: the next entry starts a line of its own
        lines = text[:whole].decode().splitlines()
        out = {}
        for number, line in enumerate(lines, 1):
            try:
                entry = json.loads(line)
                key, record = entry["key"], entry["record"]
            except (json.JSONDecodeError, KeyError, TypeError):
                raise ConfigError(f"{self.path}, line {number}: not a journal entry {{\"key\", \"record\"}}; remove "
                                  "the file to start the sweep afresh", field="journal", value=line[:80],
                                  expected="one JSON object per line")  # fmt: skip
            if key in keys:
                out[key] = record
        return out

    def append(self, key: str, record: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.path.open("a") as f:
            f.write(json.dumps({"key": key, "record": record}) + "\n")
            f.flush()
            os.fsync(f.fileno())  # a run finished is a run kept, whatever happens next

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)


def run_records(configs: Sequence[RunConfig], *, workers: int | None = None, cluster: ClusterSpec | None = None,
                client=None, journal: Journal | None = None,
                on_done: Callable[[dict, bool], None] | None = None) -> list[dict]:  # fmt: skip
    """Every config's record, in the input order.

    workers: this machine's process pool (None: up to 2 cores). cluster: a Dask cluster instead; client: a
    distributed.Client the caller owns (a test's), instead of either. journal: records taken from it and
    added to it. on_done(record, restored) after each run (restored: taken from the journal).
    """
    keys = [config_key(cfg) for cfg in configs]
    records: dict[str, dict] = journal.finished(set(keys)) if journal is not None else {}
    for key in keys:
        if key in records and on_done is not None:
            on_done(records[key], True)
    todo = {}  # one run per distinct config
    for key, cfg in zip(keys, configs):
        if key not in records:
            todo.setdefault(key, cfg)

    def finished(key: str, record: dict) -> None:
        records[key] = record
        if journal is not None:
            journal.append(key, record)
        if on_done is not None:
            on_done(record, False)

    if todo:
        if client is not None:
            _on_dask(client, todo, finished)
        elif cluster is not None:
            _on_cluster(cluster, todo, finished)
        else:
            keys_todo = list(todo)
            on_pool(record_of, [todo[k] for k in keys_todo], workers, lambda i, record: finished(keys_todo[i], record))
    return [records[key] for key in keys]


def on_pool(fn: Callable, items: Sequence, workers: int | None, done: Callable[[int, object], None]) -> None:
    """fn(item) for every item, in parallel processes when workers > 1 (None: up to 2 cores); done(index, result)
    as each finishes, in any order. On an error or an interrupt nothing that has not started will."""
    from vhfi.dynamics.inprocess.experiment import default_workers

    workers = default_workers() if workers is None else workers
    if workers <= 1 or len(items) <= 1:
        for i, item in enumerate(items):
            done(i, fn(item))
        return
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
        try:
            for future in concurrent.futures.as_completed(futures):
                done(futures[future], future.result())
        except BaseException:
            for future in futures:
                future.cancel()  # what has not started never will; what runs ends with the pool
            raise


def _on_cluster(spec: ClusterSpec, todo: dict[str, RunConfig], finished) -> None:
    distributed = _distributed()
    if spec.local_workers is not None:
        # One thread per worker: a run is CPU-bound Python, and each worker a process of its own.
        with distributed.LocalCluster(n_workers=spec.local_workers, threads_per_worker=1, processes=True,
                                      dashboard_address=None, silence_logs=logging.ERROR) as cluster:  # fmt: skip
            with distributed.Client(cluster) as client:
                _on_dask(client, todo, finished)
        return
    try:
        client = distributed.Client(spec.address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as exc:
        raise ConfigError(f"--cluster {spec.address}: no Dask scheduler answered within {CONNECT_TIMEOUT_S:g} s "
                          f"({exc}); start one with `dask scheduler` and workers with `dask worker {spec.address}`, "
                          "each where vhfi is installed", field="--cluster", value=spec.address,
                          expected="a reachable Dask scheduler")  # fmt: skip
    with client:
        _on_dask(client, todo, finished)


def _on_dask(client, todo: dict[str, RunConfig], finished) -> None:
    distributed = _distributed()
    # The config's key names the task: a task resubmitted by another sweep of the same config is the same task.
    futures = {client.submit(record_of, cfg, key=f"vhfi-run-{key}"): key for key, cfg in todo.items()}
    try:
        for future in distributed.as_completed(futures):
            finished(futures[future], future.result())
    except BaseException:
        client.cancel(list(futures))
        raise


def _distributed():
    try:
        import distributed
    except ImportError:  # pragma: no cover - a dependency of vhfi
        raise ConfigError("--cluster needs Dask's distributed package: pip install 'distributed'", field="--cluster",
                          value=None, expected="distributed installed") from None  # fmt: skip
    return distributed
